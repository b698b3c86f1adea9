"""The noise of a mesh, read from the data: the depth quantisation of a sensor frame.

A depth sensor's frame, meshed in its camera coordinates (the sensor at the origin looking along +z, as the
organized meshes of PCL and ROS are), has its depths in quantisation steps that grow with the depth: for a
Kinect-type sensor about ``2.85e-3 z²`` (7 cm at 5 m), and phone LiDAR, RealSense and ToF cameras show the same
kind of range-dependent noise.  At range, a flat wall becomes a staircase of terraces whose face normals point
along the terrace edges.

:func:`depth_quantisation` fits the law ``step = a z^p`` to the data: in bins of depth, the gaps between the
distinct depth values that occur; it returns nothing for a mesh that is not such a frame (points behind the
camera, depths that are not quantised: a fused or generated mesh), so nothing changes there.
:func:`vertex_tolerance` turns it into a per-vertex distance tolerance: half a step (a terrace point is at most
that far from the surface along its ray) on top of the base tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DepthQuantisation", "depth_quantisation", "vertex_tolerance"]


@dataclass(frozen=True)
class DepthQuantisation:
    """``step(z) = a z^power`` (mesh units), fitted on ``bins`` depth bins spanning ``z_range``; ``rms_log`` is
    the fit's RMS residual in natural log units (0.1: steps within about 10% of the law)."""

    a: float
    power: float
    bins: int
    z_range: tuple[float, float]
    rms_log: float

    def step(self, z: np.ndarray) -> np.ndarray:
        return self.a * np.maximum(np.asarray(z, dtype=np.float64), 0.0) ** self.power

    def as_dict(self) -> dict:
        return {"a": self.a, "power": self.power, "bins": self.bins, "z_range": list(self.z_range),
                "rms_log": self.rms_log}  # fmt: skip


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
    return DepthQuantisation(float(np.exp(coef[0])), power, len(zs), (float(min(zs)), float(max(zs))), rms)


def vertex_tolerance(vertices: np.ndarray, base: float, model: DepthQuantisation | None) -> np.ndarray:
    """Per-vertex distance tolerance: ``base`` plus half the quantisation step at the vertex's depth (``base``
    everywhere without a model)."""
    n = len(vertices)
    if model is None:
        return np.full(n, float(base))
    return float(base) + 0.5 * model.step(np.asarray(vertices)[:, 2])
