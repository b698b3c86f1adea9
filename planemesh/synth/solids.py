"""Primitive solids of the synthetic world: boxes, vertical cylinders, spheres.

Each solid knows its exact signed distance (:meth:`Solid.sdf`), its first hits along rays
(:meth:`Solid.ray_hits`), its planar faces (:meth:`Solid.plane_faces`) and a fine tessellation of
its surface (:meth:`Solid.surface`).  Both scene generators use them: the furnished rooms of
:mod:`~planemesh.synth.room` (ray-cast depth, TSDF fusion) and the marching-cubes test scenes of
:mod:`~planemesh.synth.sdf_scenes`.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Solid", "Box", "Cylinder", "Sphere", "BOX_FACES", "sdf_box", "grid_faces", "solid_from_dict"]

# the faces of an axis-aligned box: (name, axis, sign of the outward normal)
BOX_FACES = [("x0", 0, -1), ("x1", 0, 1), ("y0", 1, -1), ("y1", 1, 1), ("bottom", 2, -1), ("top", 2, 1)]
_FACE_NAMES = np.array([["x0", "x1"], ["y0", "y1"], ["bottom", "top"]])


def sdf_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact signed distance of points ``(..., 3)`` to the box ``lo..hi`` (negative inside)."""
    c = (lo + hi) / 2
    h = (hi - lo) / 2
    q = np.abs(p - c) - h
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def grid_faces(nu: int, nv: int, offset: int = 0) -> np.ndarray:
    """Two triangles per cell of a ``(nu + 1) x (nv + 1)`` vertex grid numbered row by row from ``offset``."""
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1) + offset
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _rect(origin, eu, ev, res):
    lu, lv = np.linalg.norm(eu), np.linalg.norm(ev)
    nu, nv = max(1, int(math.ceil(lu / res))), max(1, int(math.ceil(lv / res)))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    v = origin + s.reshape(-1, 1) * eu + t.reshape(-1, 1) * ev
    return v, nu, nv


def _nondegenerate(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    tri = v[f]
    return np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-14


@dataclass(frozen=True)
class Solid(abc.ABC):
    """Base of the primitive solids: a label and an RGB colour."""

    label: str
    color: tuple = (180, 180, 180)

    kind = "solid"

    @abc.abstractmethod
    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of points ``(..., 3)`` (negative inside)."""

    @abc.abstractmethod
    def ray_hits(self, origin, dirs, inv, t):
        """First hits nearer than the current ``t`` along unit ``dirs`` from ``origin``: ``(ray ids,
        distances, normals, face names)``; ``inv`` is ``1 / dirs`` (zeros guarded), face names are
        those of :meth:`plane_faces` ("" on curved parts)."""

    def plane_faces(self, *, inward: bool = False) -> list[tuple[str, np.ndarray, float, bool]]:
        """Planar faces ``(name, unit normal, offset, supportive)``, normals outward (``inward``: into it)."""
        return []

    @abc.abstractmethod
    def surface(self, res: float, *, inward: bool = False):
        """Tessellated surface pieces ``(vertices, local faces, face name or None, outward normal at points)``."""

    def to_dict(self) -> dict:
        """The solid as ``scene.json`` records it (every field of every kind, unused ones empty)."""
        record = {"kind": self.kind, "label": self.label, "lo": (), "hi": (), "centre": (), "z": (), "radius": 0.0}
        record.update({k: getattr(self, k) for k in ("lo", "hi", "centre", "z", "radius") if hasattr(self, k)})
        record["color"] = self.color
        record["supports"] = getattr(self, "supports", ())
        return record


@dataclass(frozen=True)
class Box(Solid):
    """An axis-aligned box ``lo..hi``; ``supports`` names the faces objects stand on ("top")."""

    lo: tuple = ()
    hi: tuple = ()
    supports: tuple = ()

    kind = "box"

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return sdf_box(p, np.asarray(self.lo, float), np.asarray(self.hi, float))

    def ray_hits(self, origin, dirs, inv, t):
        r = len(dirs)
        slo, shi = np.asarray(self.lo), np.asarray(self.hi)
        a1, a2 = (slo - origin) * inv, (shi - origin) * inv
        tn = np.minimum(a1, a2)
        ax = np.argmax(tn, axis=1)
        tnear = tn[np.arange(r), ax]
        tf = np.maximum(a1, a2).min(axis=1)
        idx = np.flatnonzero((tnear <= tf) & (tnear > 1e-9) & (tnear < t))
        sg = -np.sign(dirs[idx, ax[idx]])
        normal = np.zeros((idx.size, 3))
        normal[np.arange(idx.size), ax[idx]] = sg
        return idx, tnear[idx], normal, _FACE_NAMES[ax[idx], (sg > 0).astype(int)]

    def plane_faces(self, *, inward: bool = False):
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        out = []
        for name, axis, sgn in BOX_FACES:
            n = np.zeros(3)
            n[axis] = -sgn if inward else sgn
            pos = hi[axis] if sgn > 0 else lo[axis]
            out.append((name, n, -n[axis] * pos, name in self.supports))
        return out

    def surface(self, res: float, *, inward: bool = False):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        pieces = []
        for name, axis, sgn in BOX_FACES:
            u_ax, v_ax = [a for a in range(3) if a != axis]
            origin = np.array(lo, float)
            origin[axis] = hi[axis] if sgn > 0 else lo[axis]
            eu = np.zeros(3)
            eu[u_ax] = hi[u_ax] - lo[u_ax]
            ev = np.zeros(3)
            ev[v_ax] = hi[v_ax] - lo[v_ax]
            v, nu, nv = _rect(origin, eu, ev, res)
            n = np.zeros(3)
            n[axis] = -sgn if inward else sgn
            pieces.append((v, grid_faces(nu, nv), name, lambda c, n=n: np.broadcast_to(n, c.shape)))
        return pieces


@dataclass(frozen=True)
class Cylinder(Solid):
    """A vertical cylinder: axis through ``centre`` (x, y), from ``z[0]`` to ``z[1]``, of ``radius``."""

    centre: tuple = ()
    z: tuple = ()
    radius: float = 0.0

    kind = "cylinder"

    def sdf(self, p: np.ndarray) -> np.ndarray:
        r = np.linalg.norm(p[..., :2] - np.asarray(self.centre), axis=-1) - self.radius
        zc = (self.z[0] + self.z[1]) / 2
        hz = (self.z[1] - self.z[0]) / 2
        dz = np.abs(p[..., 2] - zc) - hz
        q = np.stack([r, dz], axis=-1)
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)

    def ray_hits(self, origin, dirs, inv, t):
        c = np.asarray(self.centre)
        ox, oy = origin[0] - c[0], origin[1] - c[1]
        a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
        b = 2 * (ox * dirs[:, 0] + oy * dirs[:, 1])
        cc = ox * ox + oy * oy - self.radius**2
        disc = b * b - 4 * a * cc
        ok = (disc >= 0) & (a > 1e-12)
        ts = np.where(ok, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-12)), np.inf)
        zs = origin[2] + ts * dirs[:, 2]
        side = ok & (ts > 1e-9) & (zs >= self.z[0]) & (zs <= self.z[1])
        tcap = (self.z[1] - origin[2]) / np.where(np.abs(dirs[:, 2]) < 1e-12, 1e-12, dirs[:, 2])
        pc = origin[:2] + tcap[:, None] * dirs[:, :2]
        cap = (tcap > 1e-9) & (np.linalg.norm(pc - c, axis=1) <= self.radius) & (dirs[:, 2] < 0)
        tt = np.minimum(np.where(side, ts, np.inf), np.where(cap, tcap, np.inf))
        idx = np.flatnonzero(np.isfinite(tt) & (tt < t))
        is_cap = cap[idx] & (tcap[idx] <= np.where(side[idx], ts[idx], np.inf))
        p = origin + tt[idx, None] * dirs[idx]
        nrm = np.zeros((idx.size, 3))
        nrm[:, :2] = p[:, :2] - c
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
        nrm[is_cap] = [0, 0, 1]
        return idx, tt[idx], nrm, np.where(is_cap, "top", "")

    def plane_faces(self, *, inward: bool = False):
        return [("top", np.array([0.0, 0, 1]), -self.z[1], False)]

    def surface(self, res: float, *, inward: bool = False):
        c = np.asarray(self.centre)
        na = max(12, int(math.ceil(2 * math.pi * self.radius / res)))
        nz = max(1, int(math.ceil((self.z[1] - self.z[0]) / res)))
        th = np.linspace(0, 2 * math.pi, na + 1)
        tt, zz = np.meshgrid(th, np.linspace(self.z[0], self.z[1], nz + 1), indexing="ij")
        r = self.radius
        v = np.stack([c[0] + r * np.cos(tt).ravel(), c[1] + r * np.sin(tt).ravel(), zz.ravel()], 1)
        side = (v, grid_faces(na, nz), None, lambda q, c=c: np.c_[q[:, :2] - c, np.zeros(len(q))])
        # top cap: fan over rings
        nr = max(1, int(math.ceil(r / res)))
        rr, tt = np.meshgrid(np.linspace(0, r, nr + 1), th, indexing="ij")
        v = np.stack(
            [c[0] + (rr * np.cos(tt)).ravel(), c[1] + (rr * np.sin(tt)).ravel(), np.full(rr.size, self.z[1])], 1
        )
        f = grid_faces(nr, na)
        top = (v, f[_nondegenerate(v, f)], "top", lambda q: np.broadcast_to([0.0, 0, 1], q.shape))
        return [side, top]


@dataclass(frozen=True)
class Sphere(Solid):
    """A sphere of ``radius`` around ``centre`` (x, y, z)."""

    centre: tuple = ()
    radius: float = 0.0

    kind = "sphere"

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - np.asarray(self.centre), axis=-1) - self.radius

    def ray_hits(self, origin, dirs, inv, t):
        c = np.asarray(self.centre)
        oc = origin - c
        b = dirs @ oc
        cc = oc @ oc - self.radius**2
        disc = b * b - cc
        tt = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
        idx = np.flatnonzero((tt > 1e-9) & (tt < t))
        p = origin + tt[idx, None] * dirs[idx]
        return idx, tt[idx], (p - c) / self.radius, np.full(idx.size, "")

    def surface(self, res: float, *, inward: bool = False):
        c = np.asarray(self.centre)
        nth = max(8, int(math.ceil(math.pi * self.radius / res)))
        nph = 2 * nth
        th, ph = np.meshgrid(np.linspace(0, math.pi, nth + 1), np.linspace(0, 2 * math.pi, nph + 1), indexing="ij")
        v = c + self.radius * np.stack(
            [(np.sin(th) * np.cos(ph)).ravel(), (np.sin(th) * np.sin(ph)).ravel(), np.cos(th).ravel()], 1
        )
        f = grid_faces(nth, nph)
        return [(v, f[_nondegenerate(v, f)], None, lambda q, c=c: q - c)]


_KINDS = {"box": Box, "cylinder": Cylinder, "sphere": Sphere}


def solid_from_dict(record: dict) -> Solid:
    """The solid a ``scene.json`` record describes (:meth:`Solid.to_dict`)."""
    cls = _KINDS.get(record.get("kind"))
    if cls is None:
        raise ValueError(f"kind: expected one of {', '.join(_KINDS)}, got {record.get('kind')!r}")
    names = {f for f in cls.__dataclass_fields__}
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in record.items() if k in names})
