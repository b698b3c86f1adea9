"""The noise of a mesh, read from the data: the depth quantisation and depth noise of a sensor frame.

A depth sensor's frame, meshed in its camera coordinates (the sensor at the origin looking along +z, as the
organized meshes of PCL and ROS are), has its depths in quantisation steps that grow with the depth: for a
Kinect-type sensor about ``2.85e-3 z²`` (7 cm at 5 m), and phone LiDAR, RealSense and ToF cameras show the same
kind of range-dependent noise.  At range, a flat wall becomes a staircase of terraces whose face normals point
along the terrace edges.

:func:`depth_quantisation` fits the law ``step = a z^p`` to the data: in bins of depth, the gaps between the
distinct depth values that occur; it returns nothing for a mesh that is not such a frame (points behind the
camera, depths that are not quantised: a fused or generated mesh), so nothing changes there.  On a frame it
also reads the depth noise in steps from local residuals (:func:`depth_noise`: the depth flickers between
levels).  :func:`vertex_tolerance` turns the model into a per-vertex distance tolerance on top of a base one
(2.5 sigma of the noise, at least half a step), and :func:`noise_scale` into units for refine's distances.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "DepthQuantisation", "angular_pitch", "depth_quantisation", "noise_scale", "normals_lost", "vertex_tolerance",
]  # fmt: skip


@dataclass(frozen=True)
class DepthQuantisation:
    """``step(z) = a z^power`` (mesh units), fitted on ``bins`` depth bins spanning ``z_range``; ``rms_log`` is
    the fit's RMS residual in natural log units (0.1: steps within about 10% of the law); ``noise_steps`` the depth
    noise read from local residuals, in steps (:func:`depth_noise`; None: the quantisation's alone)."""

    a: float
    power: float
    bins: int
    z_range: tuple[float, float]
    rms_log: float
    noise_steps: float | None = None

    def step(self, z: np.ndarray) -> np.ndarray:
        return self.a * np.maximum(np.asarray(z, dtype=np.float64), 0.0) ** self.power

    def noise(self, z: np.ndarray) -> np.ndarray:
        """The depth noise (a standard deviation along the ray) at depth ``z``: ``noise_steps`` steps where it
        was measured, never under the quantisation's own (a uniform error over a step: ``step / sqrt(12)``)."""
        steps = 1.0 / np.sqrt(12.0) if self.noise_steps is None else max(self.noise_steps, 1.0 / np.sqrt(12.0))
        return steps * self.step(z)

    def as_dict(self) -> dict:
        return {"a": self.a, "power": self.power, "bins": self.bins, "z_range": list(self.z_range),
                "rms_log": self.rms_log, "noise_steps": self.noise_steps}  # fmt: skip


def depth_quantisation(vertices: np.ndarray, *, min_levels: int = 3, min_bins: int = 3) -> DepthQuantisation | None:
    """The depth quantisation law of a sensor frame in camera coordinates, or None.

    Depth is the vertices' z.  The frame must have every z positive, and its depths must be quantised: in each
    bin of depth (20 bins, equal in log z, over the 1st-99th percentile), the distinct z values (to 1e-6 of the
    depth) are few next to the vertices (at most a tenth of them) and their median gap is the bin's step.  ``a``
    and ``power`` are fitted by least squares on log step against log z over the bins with ``min_levels``
    distinct values or more; a fit over fewer than ``min_bins`` bins, a power outside [0.5, 3], or steps more
    than 40% off the law (RMS of log residuals over 0.35) is no quantisation.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or len(v) < 1000 or not np.all(np.isfinite(v)):
        return None
    z = v[:, 2]
    if z.min() <= 0:
        return None
    lo, hi = np.percentile(z, [1, 99])
    if not hi > lo * 1.2:
        return None
    edges = np.exp(np.linspace(np.log(lo), np.log(hi), 21))
    zs, steps = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = z[(z >= a) & (z < b)]
        if len(sel) < 50:
            continue
        levels = np.unique(np.round(sel / (1e-6 * b)))
        if len(levels) < min_levels or len(levels) > 0.1 * len(sel):
            continue
        gaps = np.diff(levels) * 1e-6 * b
        zs.append(float(np.sqrt(a * b)))
        steps.append(float(np.median(gaps)))
    if len(zs) < min_bins:
        return None
    lz, ls = np.log(zs), np.log(steps)
    A = np.c_[np.ones_like(lz), lz]
    coef, *_ = np.linalg.lstsq(A, ls, rcond=None)
    rms = float(np.sqrt(np.mean((A @ coef - ls) ** 2)))
    power = float(coef[1])
    if not 0.5 <= power <= 3.0 or rms > 0.35:
        return None
    model = DepthQuantisation(float(np.exp(coef[0])), power, len(zs), (float(min(zs)), float(max(zs))), rms)
    steps = depth_noise(v, model, edges)
    return model if steps is None else replace(model, noise_steps=steps)


def _local_sigma(design, w, cut, iterations: int = 4) -> np.ndarray:
    """(S,) robust scale (1.4826 MAD) of the residuals of each neighbourhood's inverse-depth plane: ``design``
    (S, k, 3), ``w`` (S, k), Tukey-reweighted at ``cut`` (S,)."""
    wt = np.ones(w.shape)
    coef = np.zeros((len(w), 3))
    for _ in range(iterations):
        ata = np.einsum("ski,skj,sk->sij", design, design, wt) + 1e-12 * np.eye(3)
        atb = np.einsum("ski,sk,sk->si", design, w, wt)
        coef = np.linalg.solve(ata, atb[:, :, None])[:, :, 0]
        r = (w - np.einsum("ski,si->sk", design, coef)) / cut[:, None]
        wt = np.where(np.abs(r) < 1.0, (1.0 - r * r) ** 2, 0.0)
    r = w - np.einsum("ski,si->sk", design, coef)
    return 1.4826 * np.median(np.abs(r), axis=1)


def depth_noise(vertices, model: DepthQuantisation, edges, *, samples: int = 3000, sizes=(32, 128, 512), seed: int = 0):
    """The depth noise in quantisation steps (a standard deviation along the ray), read from local residuals, or
    None.

    Neighbourhoods are the ``sizes`` nearest vertices in the image (``x/z``, ``y/z``: the frame is organized)
    around ``samples`` vertices; each gets a robust plane in inverse depth (:mod:`planemesh.terraces` says
    why), Tukey-weighted at three steps.  In each depth bin of ``edges`` the median residual scale (the
    median over the sizes: a sensor's error is correlated over neighbouring pixels, so a small neighbourhood
    sees less of it, and a big one takes in more edges) is the noise there; the answer is the median over the
    bins with 20 samples or more of that noise in steps, within [1/sqrt(12), 3].  A sensor's noise is often
    more than a step at range (its depth flickers between levels), where the quantisation law alone would allow
    half a step.
    """
    from scipy.spatial import cKDTree

    z = vertices[:, 2]
    img = vertices[:, :2] / z[:, None]
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(z), size=min(samples, len(z)), replace=False)
    design_all = np.c_[img, np.ones(len(z))]
    tree = cKDTree(img)
    k_max = min(max(sizes), len(z))
    _, nb = tree.query(img[pick], k=k_max)
    zp = z[pick]
    cut = 3.0 * model.step(zp) / zp**2  # three steps, in w
    sig = []
    for k in sizes:
        ids = nb[:, : min(k, k_max)]
        sig.append(_local_sigma(design_all[ids], 1.0 / z[ids], cut) * zp**2)  # back to a distance along the ray
    zs, ss = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (zp >= a) & (zp < b)
        if sel.sum() >= 20:
            zs.append(np.sqrt(a * b))
            ss.append(float(np.median([np.median(s[sel]) for s in sig])))
    ratio = np.asarray(ss) / model.step(np.asarray(zs))
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    if ratio.size < 3:
        return None
    # one number, the noise in steps, robust to the bins where edges dominate (a law with its own power
    # follows them: near bins full of silhouettes gave a power of -4)
    return float(np.clip(np.median(ratio), 1.0 / np.sqrt(12.0), 3.0))


def vertex_tolerance(vertices: np.ndarray, base: float, model: DepthQuantisation | None) -> np.ndarray:
    """Per-vertex distance tolerance: ``base`` plus the depth noise at the vertex's depth, 2.5 sigma and at
    least half a step (``base`` everywhere without a model)."""
    n = len(vertices)
    if model is None:
        return np.full(n, float(base))
    z = np.asarray(vertices)[:, 2]
    return float(base) + np.maximum(2.5 * model.noise(z), 0.5 * model.step(z))


def noise_scale(points: np.ndarray, base: float, model: DepthQuantisation | None) -> np.ndarray:
    """(P,) how much noisier the surface is at each point than ``base``: ``max(1, (vertex_tolerance - base) /
    base)``, 1 everywhere without a model.  Refine measures distances to a plane's surface in these units, so
    one τ per plane is tight on a near table and wide on a far wall."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if model is None or not base > 0:
        return np.ones(len(p))
    return np.maximum(1.0, (vertex_tolerance(p, base, model) - base) / base)


def normals_lost(points: np.ndarray, model: DepthQuantisation | None, pitch: float, over: float = 1.0) -> np.ndarray:
    """(P,) the points whose depth noise exceeds ``over`` times the frame's spacing at their depth (``pitch * z``,
    :func:`angular_pitch`): there a face's tilt is the noise's, and a normal smoothed over a few rings of
    faces points along terrace edges, not across the surface.  None of them without a model."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if model is None or not pitch > 0:
        return np.zeros(len(p), dtype=bool)
    z = np.maximum(p[:, 2], 0.0)
    return model.noise(z) > over * pitch * z


def angular_pitch(vertices: np.ndarray, edges: np.ndarray) -> float:
    """The frame's spacing as an angle seen from the camera: the median over edges of their length across the
    ray (the part along it is depth noise) over their distance from the camera.  ``pitch * z`` is the spacing
    of the vertices at depth ``z``; a median edge length, on a terraced frame, is mostly terrace risers."""
    if len(edges) == 0:
        return 0.0
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    mid = 0.5 * (a + b)
    r = np.linalg.norm(mid, axis=1)
    ok = r > 0
    e, ray = (b - a)[ok], mid[ok] / r[ok, None]
    across = np.linalg.norm(e - np.einsum("ij,ij->i", e, ray)[:, None] * ray, axis=1)
    return float(np.median(across / r[ok])) if ok.any() else 0.0
