"""The furnished rooms of the benchmark: a room box holding tables with objects on them, shelves
with books, cabinets, a bin and a ball, deterministic by seed, and the table of their planes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .solids import Box, Cylinder, Solid, Sphere, solid_from_dict

__all__ = [
    "Scene",
    "SCENE_SIZES",
    "NOISE_PRESETS",
    "noise_preset",
    "scene_preset",
    "random_room",
    "plane_table",
    "ROOM_FACE_LABELS",
]

# preset sizes: (room extent range in m, TSDF voxel in m, number of views)
SCENE_SIZES = {
    "tiny": ((2.6, 3.2), 0.03, 24),
    "small": ((3.0, 4.0), 0.02, 40),
    "medium": ((4.0, 5.5), 0.012, 80),
    "large": ((5.0, 7.0), 0.008, 140),
    "xl": ((6.0, 8.0), 0.0065, 200),
    # the hard reconstruction: a room at a 1 cm voxel with the "hard" noise below (~1.2M vertices)
    "hard": ((3.5, 4.5), 0.01, 60),
}

# depth noise of the reconstructions (synth.tsdf.tsdf_mesh), see noise_preset: "default" for every
# size but "hard"; "hard": white noise of a voxel per view, a smooth per-view bias of 1.05 voxels
# standard deviation (2.6 voxels at its peaks), a 0.3% depth scale error per view, and a smooth
# deformation of the world of 1.5 voxels that every view sees (drift that survives fusion)
NOISE_PRESETS = {
    "default": {"white": 0.002, "quad": 0.0, "bias": 0.002},
    "hard": {
        "white": "1 voxel",
        "quad": 0.0,
        "bias": "1.05 voxels",
        "warp": "1.5 voxels",
        "scale": 0.003,
    },
}


def noise_preset(name: str, voxel: float) -> dict:
    """The depth noise ``name`` of :data:`NOISE_PRESETS` in metres for a TSDF ``voxel`` (lengths given in
    voxels are multiplied by it)."""
    if name not in NOISE_PRESETS:
        raise ValueError(f"noise: expected one of {', '.join(NOISE_PRESETS)}, got {name!r}")
    out = {}
    for key, value in NOISE_PRESETS[name].items():
        out[key] = float(value.split()[0]) * voxel if isinstance(value, str) else value
    return out


def scene_preset(size: str) -> dict:
    """:func:`~planemesh.synth.build.build_scene`'s arguments for a preset size: ``voxel``, ``n_views``,
    ``width``, ``height`` and ``noise``.  A 1 cm voxel needs finer depth than 320 px (a pixel's footprint
    across the room must stay under a voxel), so "hard" renders 640 px; "tiny" renders 160 px."""
    if size not in SCENE_SIZES:
        raise ValueError(f"size: expected one of {', '.join(SCENE_SIZES)}, got {size!r}")
    _, voxel, views = SCENE_SIZES[size]
    width = {"tiny": 160, "hard": 640}.get(size, 320)
    noise = noise_preset("hard" if size == "hard" else "default", voxel)
    return {"voxel": voxel, "n_views": views, "width": width, "height": width * 3 // 4, "noise": noise}


ROOM_FACE_LABELS = {
    "x0": "wall_x0",
    "x1": "wall_x1",
    "y0": "wall_y0",
    "y1": "wall_y1",
    "bottom": "floor",
    "top": "ceiling",
}


@dataclass(frozen=True)
class Scene:
    """A room (interior box ``room_lo``..``room_hi``) and the solids in it."""

    room_lo: tuple
    room_hi: tuple
    solids: tuple
    seed: int = 0
    name: str = "room"

    @property
    def room(self) -> Box:
        """The room's interior as a box (its faces look inward)."""
        return Box("room", lo=tuple(self.room_lo), hi=tuple(self.room_hi))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "seed": self.seed,
            "room_lo": list(self.room_lo),
            "room_hi": list(self.room_hi),
            "solids": [s.to_dict() for s in self.solids],
        }

    @classmethod
    def from_dict(cls, doc: dict) -> Scene:
        solids = tuple(solid_from_dict(s) for s in doc["solids"])
        return cls(tuple(doc["room_lo"]), tuple(doc["room_hi"]), solids, doc.get("seed", 0), doc.get("name", "room"))


def plane_table(scene: Scene) -> list[dict]:
    """Every planar face: room surfaces (normals into the room), box faces, cylinder caps.

    Each entry: ``solid`` (index, -1 for the room), ``face`` (name), ``label``, ``normal``, ``offset``
    and ``supportive`` (floors and the faces named in a solid's ``supports``).
    """
    out = []
    for name, n, offset, _ in scene.room.plane_faces(inward=True):
        out.append(
            {
                "solid": -1,
                "face": name,
                "label": ROOM_FACE_LABELS[name],
                "normal": n,
                "offset": offset,
                "supportive": name == "bottom",
            }
        )
    for i, s in enumerate(scene.solids):
        for name, n, offset, supportive in s.plane_faces():
            out.append(
                {
                    "solid": i,
                    "face": name,
                    "label": f"{s.label}_{name}",
                    "normal": n,
                    "offset": offset,
                    "supportive": supportive,
                }
            )
    return out


def _box(label, lo, hi, color, supports=()):
    return Box(label, tuple(color), lo=tuple(map(float, lo)), hi=tuple(map(float, hi)), supports=tuple(supports))


class _Layout:
    """Random placement of footprints on the floor of a ``w`` x ``d`` room, none overlapping."""

    def __init__(self, rng, w: float, d: float):
        self.rng, self.w, self.d = rng, w, d
        self.taken = []  # footprints (x0, y0, x1, y1) on the floor
        self.solids: list[Solid] = []

    def color(self):
        return tuple(int(c) for c in self.rng.integers(60, 230, 3))

    def place(self, fw, fd, *, wall=False, margin=0.15):
        rng, w, d = self.rng, self.w, self.d
        for _ in range(200):
            if wall:
                side = rng.integers(4)
                if side in (0, 1):
                    x0 = rng.uniform(margin, w - fw - margin)
                    y0 = 0.0 if side == 0 else d - fd
                else:
                    fw, fd = fd, fw
                    y0 = rng.uniform(margin, d - fd - margin)
                    x0 = 0.0 if side == 2 else w - fw
            else:
                x0, y0 = rng.uniform(0.5, w - fw - 0.5), rng.uniform(0.5, d - fd - 0.5)
            box = (x0, y0, x0 + fw, y0 + fd)
            if all(
                box[2] + margin < b[0] or b[2] + margin < box[0] or box[3] + margin < b[1] or b[3] + margin < box[1]
                for b in self.taken
            ):
                self.taken.append(box)
                return box
        return None


def _table(lay: _Layout, i: int) -> None:
    rng, solids, color = lay.rng, lay.solids, lay.color
    fw, fd = rng.uniform(0.9, 1.6), rng.uniform(0.6, 0.9)
    fp = lay.place(fw, fd)
    if fp is None:
        return
    top = rng.uniform(0.7, 0.78)
    x0, y0, x1, y1 = fp
    solids.append(_box(f"table{i}", (x0, y0, top - 0.04), (x1, y1, top), color(), supports=("top",)))
    leg = 0.05
    for lx in (x0 + 0.03, x1 - 0.03 - leg):
        for ly in (y0 + 0.03, y1 - 0.03 - leg):
            solids.append(_box(f"table{i}_leg", (lx, ly, 0.0), (lx + leg, ly + leg, top - 0.04), color()))
    # objects on the table: a box, a cup (cylinder), maybe a ball
    bx, by = rng.uniform(x0 + 0.1, x1 - 0.35), rng.uniform(y0 + 0.1, y1 - 0.3)
    solids.append(_box(f"table{i}_box", (bx, by, top), (bx + 0.22, by + 0.16, top + rng.uniform(0.08, 0.2)), color()))
    cx, cy = rng.uniform(x0 + 0.12, x1 - 0.12), rng.uniform(y0 + 0.12, y1 - 0.12)
    if not (bx - 0.08 < cx < bx + 0.3 and by - 0.08 < cy < by + 0.24):
        solids.append(Cylinder(f"table{i}_cup", color(), centre=(cx, cy), z=(top, top + 0.11), radius=0.04))
    if rng.random() < 0.6:
        sx, sy = rng.uniform(x0 + 0.1, x1 - 0.1), rng.uniform(y0 + 0.1, y1 - 0.1)
        if min(abs(sx - cx), abs(sy - cy)) > 0.1 and not (bx - 0.1 < sx < bx + 0.32 and by - 0.1 < sy < by + 0.26):
            solids.append(Sphere(f"table{i}_ball", color(), centre=(sx, sy, top + 0.06), radius=0.06))


def _shelf(lay: _Layout, i: int) -> None:
    """Shelves against a wall: two sides, four boards, a book on each of the lower three."""
    rng, solids, color = lay.rng, lay.solids, lay.color
    fp = lay.place(rng.uniform(0.8, 1.2), 0.35, wall=True)
    if fp is None:
        return
    x0, y0, x1, y1 = fp
    hh = rng.uniform(1.4, 1.9)
    c = color()
    t = 0.03
    along_x = x1 - x0 >= y1 - y0
    if along_x:
        solids.append(_box(f"shelf{i}_side", (x0, y0, 0), (x0 + t, y1, hh), c))
        solids.append(_box(f"shelf{i}_side", (x1 - t, y0, 0), (x1, y1, hh), c))
        for k, z in enumerate(np.linspace(0.05, hh - t, 4)):
            solids.append(_box(f"shelf{i}_board{k}", (x0 + t, y0, z), (x1 - t, y1, z + t), c, supports=("top",)))
    else:
        solids.append(_box(f"shelf{i}_side", (x0, y0, 0), (x1, y0 + t, hh), c))
        solids.append(_box(f"shelf{i}_side", (x0, y1 - t, 0), (x1, y1, hh), c))
        for k, z in enumerate(np.linspace(0.05, hh - t, 4)):
            solids.append(_box(f"shelf{i}_board{k}", (x0, y0 + t, z), (x1, y1 - t, z + t), c, supports=("top",)))
    for k, z in enumerate(np.linspace(0.05, hh - t, 4)[:-1]):
        if along_x:
            bx = rng.uniform(x0 + 0.05, x1 - 0.25)
            solids.append(
                _box(f"shelf{i}_book{k}", (bx, y0 + 0.05, z + t), (bx + 0.18, y1 - 0.05, z + t + 0.22), color())
            )
        else:
            by = rng.uniform(y0 + 0.05, y1 - 0.25)
            solids.append(
                _box(f"shelf{i}_book{k}", (x0 + 0.05, by, z + t), (x1 - 0.05, by + 0.18, z + t + 0.22), color())
            )


def random_room(seed: int = 0, size: str = "small") -> Scene:
    """A furnished room: tables with objects, shelves, cabinets and curved objects."""
    if size not in SCENE_SIZES:
        raise ValueError(f"size: expected one of {', '.join(SCENE_SIZES)}, got {size!r}")
    rng = np.random.default_rng(seed)
    (lo_ext, hi_ext), _, _ = SCENE_SIZES[size]
    w, d = rng.uniform(lo_ext, hi_ext, 2)
    h = rng.uniform(2.4, 2.9)
    lay = _Layout(rng, w, d)
    for i in range(1 + int(w * d > 14) + int(w * d > 30)):
        _table(lay, i)
    for i in range(1 + int(w * d > 20)):
        _shelf(lay, i)
    # cabinets against a wall
    for i in range(1 + int(w * d > 12)):
        fp = lay.place(rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.6), wall=True)
        if fp is None:
            continue
        x0, y0, x1, y1 = fp
        lay.solids.append(
            _box(f"cabinet{i}", (x0, y0, 0), (x1, y1, rng.uniform(0.7, 1.1)), lay.color(), supports=("top",))
        )
    # curved objects on the floor: a bin (cylinder) and a ball
    fp = lay.place(0.4, 0.4)
    if fp is not None:
        centre = ((fp[0] + fp[2]) / 2, (fp[1] + fp[3]) / 2)
        lay.solids.append(Cylinder("bin", lay.color(), centre=centre, z=(0.0, 0.45), radius=0.18))
    fp = lay.place(0.5, 0.5)
    if fp is not None:
        centre = ((fp[0] + fp[2]) / 2, (fp[1] + fp[3]) / 2, 0.25)
        lay.solids.append(Sphere("ball", lay.color(), centre=centre, radius=0.25))
    return Scene((0.0, 0.0, 0.0), (float(w), float(d), float(h)), tuple(lay.solids), seed=seed, name=f"{size}_{seed}")
