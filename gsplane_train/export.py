"""Mesh extraction (TSDF fusion of rendered depth) and export: mesh.ply, planes.json, 3DGS .ply.

TSDF: every view's expected depth (normalised by alpha; surfels: the median depth; kept where alpha > 0.3) and colour are
fused into an open3d ``UniformTSDFVolume`` (its ``ScalableTSDFVolume`` extracted nothing in one
test here) over the bounding box of the Gaussians, then marching cubes; connected components
smaller than ``min_component`` of the largest are dropped.

planes.json: one plane per plane of the model, from its optimised basis points F1..F3 (normal
and offset derived from them and oriented as the input plane was), the planar Gaussian centres
as member points, labels and ``supportive`` carried over from the priors.

Gaussians: the standard 3DGS ``.ply`` (x y z, nx ny nz = 0, f_dc_0..2, opacity as a logit,
scale_0..2 as logs, rot_0..3 as w x y z) that 3DGS viewers read (SH degree 0).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from planemesh.io import atomic_write
from planemesh.planes import Plane, PlaneSet
from planemesh.topology import compact_vertices

from .errors import MissingDependencyError

__all__ = ["extract_mesh", "export_planes", "write_gaussians_ply", "read_gaussians_ply"]

log = logging.getLogger(__name__)


def _open3d():
    try:
        import open3d as o3d
    except (ImportError, OSError):  # OSError: libusb-1.0 missing
        raise MissingDependencyError(
            'mesh extraction needs open3d (and the system library libusb-1.0-0): pip install "gsplane[train]"'
        ) from None
    return o3d


@torch.no_grad()
def extract_mesh(
    trainer,
    *,
    voxel: float = 0.0,
    trunc_voxels: float = 4.0,
    min_component: float = 0.05,
    max_resolution: int = 384,
    min_alpha: float = 0.3,
) -> tuple[np.ndarray, np.ndarray]:
    """The trained model's mesh: its rendered depths of all views fused by open3d's voxel-projection TSDF.

    (The synthetic rooms' reconstructions use ``planemesh.synth.tsdf.fuse_depths``, which splats along
    pixel rays: fine for their ray-cast depth at 320 px, while rendered depth at the trainer's reduced
    resolution needs every voxel of the band projected into the images.)  A pixel is fused where its
    alpha exceeds ``min_alpha``: a cpu-small model leaves 15% of a room's pixels below 0.5 (walls the
    background colour half explains), and 0.3 fuses most of them without the silhouettes' mixed depths
    (BENCHMARKS.md, *Training*: the extraction sweep).
    Returns ``vertices [V, 3]``, ``faces [F, 3]``.
    """
    o3d = _open3d()
    means = trainer.model.means().detach().cpu().numpy().astype(np.float64)
    lo = np.percentile(means, 1, axis=0)
    hi = np.percentile(means, 99, axis=0)
    pad = 0.05 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    length = float((hi - lo).max())
    vox = voxel or length / 256
    res = int(min(max_resolution, max(16, np.ceil(length / vox))))
    vox = length / res
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length, res, trunc_voxels * vox, o3d.pipelines.integration.TSDFVolumeColorType.RGB8, lo.reshape(3, 1)
    )
    for k in range(len(trainer.views)):
        out, _ = trainer.render_view(k)
        cam = trainer.views[k].camera
        alpha = out.alpha.cpu().numpy()
        depth = np.where(alpha > min_alpha, trainer.surface_depth(out).cpu().numpy(), 0.0).astype(np.float32)
        color = (out.rgb.clamp(0, 1).cpu().numpy() * 255).astype(np.uint8)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(color)), o3d.geometry.Image(np.ascontiguousarray(depth)),
            depth_scale=1.0, depth_trunc=4.0 * length, convert_rgb_to_intensity=False,
        )  # fmt: skip
        intr = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx - 0.5, cam.cy - 0.5)
        ext = np.eye(4)
        ext[:3, :3] = cam.R.cpu().numpy()
        ext[:3, 3] = cam.t.cpu().numpy()
        vol.integrate(rgbd, intr, ext)
    mesh = vol.extract_triangle_mesh()
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int64)
    if len(f) == 0:
        return v, f
    cluster, n_tri, _ = mesh.cluster_connected_triangles()
    cluster, n_tri = np.asarray(cluster), np.asarray(n_tri)
    keep = n_tri[cluster] >= min_component * n_tri.max()
    v, f, _ = compact_vertices(v, f[keep])
    return v, f


def export_planes(model, priors: PlaneSet | None, *, voxel_size: float | None = None) -> PlaneSet:
    """The model's optimised planes: basis points, normal/offset oriented like the priors, planar centres."""
    eqs = model.plane_equations()
    F = model.basis.detach().double().cpu().numpy()
    means = model.means().detach().double().cpu().numpy()
    pid = model.plane_id.cpu().numpy()
    src = list(priors) if priors is not None else []
    out = []
    for k in range(len(F)):
        mem = means[pid == k]
        if len(mem) < 3 and not src:
            continue
        n, d = eqs[k, :3], float(eqs[k, 3])
        label, supportive = None, False
        if k < len(src):
            if float(n @ src[k].normal) < 0:
                n, d = -n, -d
            label, supportive = src[k].label, src[k].supportive
        out.append(
            Plane(
                id=len(out),
                normal=n,
                offset=d,
                basis=F[k],
                points=mem if len(mem) else None,
                label=label,
                supportive=supportive,
            )
        )
    return PlaneSet(out, voxel_size=voxel_size)


_PLY_FIELDS = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
               "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]  # fmt: skip


def write_gaussians_ply(model, path) -> None:
    """The Gaussians as a binary little-endian 3DGS ``.ply`` (written atomically); surfels with their world
    rotations and a third log-scale of a hundredth of their smaller axis (flat discs to a 3DGS viewer)."""
    with torch.no_grad():
        q = model.world_quats()
        log_s = model.log_scales.double()
        if model.surfel:
            log_s = torch.cat([log_s[:, :2], log_s[:, :2].amin(1, keepdim=True) - np.log(100.0)], dim=1)
        cols = [
            model.means().double(),
            torch.zeros(len(model), 3, dtype=torch.float64),
            model.f_dc.double(),
            model.opacity_logits.double()[:, None],
            log_s,
            (q / q.norm(dim=1, keepdim=True).clamp_min(1e-12)).double(),
        ]
    data = torch.cat([c.cpu() for c in cols], dim=1).numpy().astype("<f4")
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {len(data)}\n"
    header += "".join(f"property float {name}\n" for name in _PLY_FIELDS) + "end_header\n"
    atomic_write(path, lambda fh: (fh.write(header.encode("ascii")), fh.write(data.tobytes())))


def read_gaussians_ply(path) -> dict:
    """Read a file written by :func:`write_gaussians_ply` into ``{field: [N] float32}``."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    head = raw[:end].decode("ascii").splitlines()
    n = int(next(ln.split()[2] for ln in head if ln.startswith("element vertex")))
    names = [ln.split()[2] for ln in head if ln.startswith("property float")]
    arr = np.frombuffer(raw[end:], dtype="<f4", count=n * len(names)).reshape(n, len(names))
    return {name: arr[:, i] for i, name in enumerate(names)}
