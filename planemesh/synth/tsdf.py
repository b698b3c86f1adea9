"""TSDF fusion of depth maps and marching cubes: the synthetic rooms' reconstruction-like meshes.

:func:`fuse_depths` integrates depth maps from posed pinhole cameras into a truncated signed distance
volume (projective distance along each pixel's ray, truncation ``trunc_voxels`` voxels, plain
averaging); :func:`extract_surface` meshes it by marching cubes, only where every corner of a cube
was observed.  :func:`tsdf_mesh` does both for a synthetic room, from its ray-cast depth corrupted
like MVS or rendered-GS depth (:func:`noisy_depth`).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import MissingDependencyError
from ..topology import compact_vertices
from .room import Scene, plane_table
from .views import render_view

__all__ = ["noisy_depth", "fuse_depths", "extract_surface", "tsdf_mesh"]


def noisy_depth(depth, cam, rng, white, quad, bias):
    """Depth with white noise (``white + quad * z²``) and a smooth per-view bias of amplitude ``bias``."""
    z = depth.copy()
    sigma = white + quad * z * z
    z = z + rng.normal(0, 1, z.shape) * sigma
    if bias > 0:
        u, v = np.meshgrid(np.linspace(0, 1, cam.width), np.linspace(0, 1, cam.height))
        field_ = np.zeros_like(z)
        for _ in range(3):
            fu, fv = rng.uniform(0.5, 2.0, 2)
            field_ += np.sin(2 * np.pi * (fu * u + fv * v) + rng.uniform(0, 2 * np.pi))
        z = z + bias * field_ / math.sqrt(3 / 2)
    return z


def _warp_field(amplitude: float, rng):
    """A smooth scalar field over world points: three plane waves of wavelengths 1.5-4 m."""
    dirs = rng.normal(size=(3, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    k = dirs * (2 * np.pi / rng.uniform(1.5, 4.0, 3))[:, None]
    phase = rng.uniform(0, 2 * np.pi, 3)

    def field(p: np.ndarray) -> np.ndarray:
        return amplitude * np.sin(p @ k.T + phase).sum(axis=1) / math.sqrt(3 / 2)

    return field


def fuse_depths(
    depths, cameras, *, lo: np.ndarray, hi: np.ndarray, voxel: float, trunc_voxels: float = 4.0, min_weight: int = 1
):
    """TSDF of depth maps (camera z, metres; non-finite or under 0.1 m: none) over the box ``lo..hi``.

    Returns ``(tsdf (X, Y, Z) float32 in [-1, 1] (1 where unobserved), observed (X, Y, Z) bool)``;
    voxel ``(i, j, k)`` sits at ``lo + (i, j, k) * voxel``; a voxel is observed with at least
    ``min_weight`` samples (more than one keeps the slivers a single noisy view leaves in free space,
    at depth edges, out of the surface).
    """
    shape = tuple(int(x) for x in np.ceil((hi - lo) / voxel) + 1)
    n_vox = int(np.prod(shape))
    tsdf_sum = np.zeros(n_vox, dtype=np.float32)
    w_sum = np.zeros(n_vox, dtype=np.float32)
    pending_idx: list = []
    pending_val: list = []
    n_pending = 0

    def flush():
        # one pass over the volume for many views' updates (bincount's cost grows with the volume)
        nonlocal n_pending
        if not pending_idx:
            return
        idx = np.concatenate(pending_idx)
        tsdf_sum[:] += np.bincount(idx, weights=np.concatenate(pending_val), minlength=n_vox).astype(np.float32)
        w_sum[:] += np.bincount(idx, minlength=n_vox).astype(np.float32)
        pending_idx.clear()
        pending_val.clear()
        n_pending = 0

    trunc = trunc_voxels * voxel
    steps = np.arange(-int(math.ceil(trunc / voxel)), int(math.ceil(trunc / voxel)) + 1) * voxel
    for k, (z, cam) in enumerate(zip(depths, cameras)):
        dirs, zc = cam.world_rays()
        rng_ray = np.asarray(z).ravel() / zc  # range along the ray
        ok = np.isfinite(rng_ray) & (rng_ray > 0.1)
        dirs, rng_ray = dirs[ok], rng_ray[ok]
        o = cam.centre
        for s in steps:
            p = o + (rng_ray + s)[:, None] * dirs
            ijk = np.round((p - lo) / voxel).astype(np.int64)
            inb = np.all((ijk >= 0) & (ijk < shape), axis=1)
            ijk, rr, dd = ijk[inb], rng_ray[inb], dirs[inb]
            centre = lo + ijk * voxel
            sdf = rr - np.einsum("ij,ij->i", centre - o, dd)  # projective distance along the ray
            keep = sdf > -trunc
            pending_idx.append(np.ravel_multi_index(ijk[keep].T, shape))
            pending_val.append((np.clip(sdf[keep], -trunc, trunc) / trunc).astype(np.float32))
            n_pending += int(keep.sum())
        if n_pending > 20_000_000 or k == len(cameras) - 1:
            flush()
    seen = w_sum >= max(min_weight, 1) if min_weight > 1 else w_sum > 0
    tsdf = np.ones(n_vox, dtype=np.float32)
    tsdf[seen] = tsdf_sum[seen] / w_sum[seen]
    return tsdf.reshape(shape), seen.reshape(shape)


def extract_surface(tsdf: np.ndarray, observed: np.ndarray, *, lo: np.ndarray, voxel: float):
    """Marching cubes of the zero level, only in cubes whose 8 corners were all observed (the edge of
    the observed band, behind a surface or at the rim of what the cameras saw, makes no surface).
    Returns ``(vertices, faces)`` in the volume's world frame."""
    try:
        from skimage.measure import marching_cubes
    except ImportError:
        raise MissingDependencyError("TSDF meshing needs scikit-image: pip install 'gsplane[synthetic]'") from None
    shape = tsdf.shape
    mask = observed.copy()
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                if dx or dy or dz:
                    shifted = np.zeros_like(observed)
                    shifted[: shape[0] - dx, : shape[1] - dy, : shape[2] - dz] = observed[dx:, dy:, dz:]
                    mask &= shifted
    verts, faces, _, _ = marching_cubes(tsdf, level=0.0, spacing=(voxel,) * 3, mask=mask, allow_degenerate=False)
    return verts + lo, faces.astype(np.int64)


def tsdf_mesh(
    scene: Scene,
    cameras: list,
    *,
    voxel: float,
    white: float = 0.002,
    quad: float = 0.0,
    bias: float = 0.002,
    trunc_voxels: float = 4.0,
    seed: int = 0,
    depths: list | None = None,
    warp: float = 0.0,
    scale: float = 0.0,
    min_weight: int = 1,
):
    """TSDF fusion of noisy ray-cast depth (projective distance) and marching cubes.

    Noise: ``white`` (+ ``quad`` x depth²) per pixel, a smooth per-view bias of amplitude ``bias``,
    a per-view depth scale error of mean ``scale``, and ``warp``: the amplitude of a smooth deformation
    of the world (wavelengths 1.5-4 m) that every view sees alike, so fusion does not average it out.
    Returns ``(vertices, faces)``; faces look into free space.
    """
    rng = np.random.default_rng(seed + 7)
    pad = (trunc_voxels + 2) * voxel  # the truncation band behind the walls fits in the grid
    lo = np.asarray(scene.room_lo, float) - pad
    hi = np.asarray(scene.room_hi, float) + pad
    planes = plane_table(scene)
    field = _warp_field(warp, np.random.default_rng(seed + 11)) if warp > 0 else None
    scale_rng = np.random.default_rng(seed + 13)
    noisy = []
    for k, cam in enumerate(cameras):
        depth = depths[k] if depths is not None else render_view(scene, cam, planes)[0]
        z = noisy_depth(depth, cam, rng, white, quad, bias)
        if scale > 0:
            # a depth scale error of this view (mean ``scale``): surfaces sit off their planes systematically
            z = z * (1.0 + scale_rng.normal(scale, 0.5 * scale))
        if field is not None:
            # the same smooth deformation of the world in every view: it survives fusion as drift
            dirs, zc = cam.world_rays()
            p = cam.centre + (depth.ravel() / zc)[:, None] * dirs
            z = z + (field(p) * zc).reshape(z.shape)
        noisy.append(z)
    vol, seen = fuse_depths(noisy, cameras, lo=lo, hi=hi, voxel=voxel, trunc_voxels=trunc_voxels, min_weight=min_weight)
    verts, faces = extract_surface(vol, seen, lo=lo, voxel=voxel)
    # keep the surface inside the room (a voxel of slack for noise)
    inside = np.all(
        (verts > np.asarray(scene.room_lo) - 1.5 * voxel) & (verts < np.asarray(scene.room_hi) + 1.5 * voxel), axis=1
    )
    verts, faces, _ = compact_vertices(verts, faces[inside[faces].all(axis=1)])
    # orient into free space (tsdf > 0)
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1), 1e-300)[:, None]
    probe = np.round((tri.mean(axis=1) + 0.75 * voxel * fn - lo) / voxel).astype(np.int64)
    probe = np.clip(probe, 0, np.array(vol.shape) - 1)
    front = vol[probe[:, 0], probe[:, 1], probe[:, 2]]
    if np.median(front) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces
