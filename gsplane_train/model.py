"""Gaussians with the structured planar representation (Sec. 3.1, Eq. 1).

Every Gaussian has log-scales, a rotation quaternion, an opacity logit and an RGB DC colour.  Its
centre is either free (``xyz``) or planar: ``w1 F1 + w2 F2 + w3 F3`` with ``w3 = 1 - w1 - w2``
(affine weights, so a centre may lie outside the triangle F1 F2 F3), where ``F`` are its plane's
three learnable basis points.  Planar centres are therefore on their plane by construction, up
to float32 rounding, whatever the optimiser does to ``w`` or ``F``.

One set of tensors holds all Gaussians; ``plane_id`` (-1 = free) says which parametrisation
gives the centre, so densification and pruning index every tensor the same way, and the
Dynamic Gaussian Re-classifier turns a planar Gaussian free by writing its current centre
into ``xyz`` and setting ``plane_id`` to -1.

Surfels (``surfel=True``, the 2DGS basis, :mod:`gsplane_train.surfels`): two scale axes (``scales()``'s third
column is 0), and a planar surfel's normal *is* its plane's normal: its rotation is the minimal rotation taking
+z onto the plane's normal (from the current basis points, so it follows them) times a rotation about that
normal by one free in-plane angle, stored as the quaternion's ``(w, z)`` components (``x`` and ``y`` are unused
for a planar surfel).  DGR writes the surfel's world rotation into ``quats`` when it frees it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .render import SH_C0, quat_to_rotmat

__all__ = ["GaussianModel", "affine_weights", "quat_multiply"]

# per-Gaussian parameters, in this order everywhere
PARAMS = ("xyz", "w", "log_scales", "quats", "opacity_logits", "f_dc")


def affine_weights(points: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """``(w1, w2)`` ``[N, 2]`` with ``p ≈ w1 F1 + w2 F2 + (1 - w1 - w2) F3`` (least squares: the projection).

    Parameters
    ----------
    points
        ``[N, 3]``.
    basis
        ``[N, 3, 3]`` rows F1, F2, F3 of each point's plane.
    """
    A = torch.stack([basis[:, 0] - basis[:, 2], basis[:, 1] - basis[:, 2]], dim=2)  # [N, 3, 2]
    rhs = points - basis[:, 2]
    ata = A.transpose(1, 2) @ A
    atb = (A.transpose(1, 2) @ rhs[..., None])[..., 0]
    return torch.linalg.solve(ata, atb)


class GaussianModel(nn.Module):
    """Free and planar Gaussians.

    Parameters
    ----------
    xyz
        ``[N, 3]`` initial centres.
    colors
        ``[N, 3]`` initial RGB in [0, 1].
    plane_id
        ``[N]`` plane per Gaussian, -1 = free.
    basis
        ``[K, 3, 3]`` basis points F1..F3 of each plane (rows).
    scale
        ``[N]`` initial isotropic standard deviation (e.g. the distance to the 3rd neighbour).
    normals
        ``[K, 3]`` plane normals: planar Gaussians start flat, their short axis on the normal.
    opacity
        initial opacity.
    surfel
        2D Gaussian surfels (two scale axes; planar ones take their plane's normal) instead of 3D Gaussians.
    point_normals
        ``[N, 3]`` initial normals of the free surfels (e.g. from the points' neighbourhoods; default +z).
    """

    def __init__(
        self, xyz, colors, plane_id, basis, scale, *, normals=None, opacity: float = 0.1, surfel: bool = False,
        point_normals=None,
    ):  # fmt: skip
        super().__init__()
        self.surfel = bool(surfel)
        xyz = torch.as_tensor(np.asarray(xyz), dtype=torch.float32)
        n = len(xyz)
        plane_id = torch.as_tensor(np.asarray(plane_id), dtype=torch.long)
        basis = torch.as_tensor(np.asarray(basis, dtype=np.float32).reshape(-1, 3, 3))
        self.register_buffer("plane_id", plane_id.clone())
        self.basis = nn.Parameter(basis.clone())
        planar = plane_id >= 0
        w = torch.zeros(n, 2)
        if planar.any():
            w[planar] = affine_weights(xyz[planar], basis[plane_id[planar]])
        scale = torch.as_tensor(np.asarray(scale), dtype=torch.float32).clamp_min(1e-4)
        log_s = torch.log(scale)[:, None].repeat(1, 3)
        quats = torch.zeros(n, 4)
        quats[:, 0] = 1.0
        if surfel and point_normals is not None:
            quats[~planar] = _quat_z_to(torch.as_tensor(np.asarray(point_normals), dtype=torch.float32)[~planar])
        if normals is not None and planar.any() and not surfel:  # a planar surfel's frame is its plane's
            nrm = torch.as_tensor(np.asarray(normals), dtype=torch.float32)[plane_id[planar]]
            quats[planar] = _quat_z_to(nrm)  # local z axis along the normal
            log_s[planar, 2] = torch.log(scale[planar] * 0.1)
        col = torch.as_tensor(np.asarray(colors), dtype=torch.float32).clamp(0.02, 0.98)
        self.xyz = nn.Parameter(xyz.clone())
        self.w = nn.Parameter(w)
        self.log_scales = nn.Parameter(log_s)
        self.quats = nn.Parameter(quats)
        self.opacity_logits = nn.Parameter(torch.full((n,), math.log(opacity / (1 - opacity))))
        self.f_dc = nn.Parameter((col - 0.5) / SH_C0)

    # ------------------------------------------------------------------ views of the parameters
    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def planar_mask(self) -> torch.Tensor:
        return self.plane_id >= 0

    @property
    def n_planar(self) -> int:
        return int(self.planar_mask.sum())

    def means(self) -> torch.Tensor:
        """``[N, 3]`` centres: free ones from ``xyz``, planar ones from their plane's basis (Eq. 1)."""
        planar = self.planar_mask
        if not planar.any():
            return self.xyz
        pid = self.plane_id.clamp_min(0)
        F = self.basis[pid]
        w1, w2 = self.w[:, 0:1], self.w[:, 1:2]
        on_plane = w1 * F[:, 0] + w2 * F[:, 1] + (1.0 - w1 - w2) * F[:, 2]
        return torch.where(planar[:, None], on_plane, self.xyz)

    def scales(self) -> torch.Tensor:
        """``[N, 3]`` standard deviations (a surfel's third is 0)."""
        s = torch.exp(self.log_scales)
        if self.surfel:
            return torch.cat([s[:, :2], torch.zeros_like(s[:, 2:])], dim=1)
        return s

    def plane_normals(self) -> torch.Tensor:
        """``[K, 3]`` unit normals of the current basis points (the orientation of :meth:`plane_equations`)."""
        F = self.basis
        n = torch.linalg.cross(F[:, 1] - F[:, 0], F[:, 2] - F[:, 0], dim=1)
        return n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)

    def world_quats(self) -> torch.Tensor:
        """``[N, 4]`` rotations in the world (w, x, y, z): ``quats``, except for planar surfels, whose rotation is
        built from their plane's normal and their in-plane angle (the module's docstring)."""
        planar = self.planar_mask
        if not self.surfel or not planar.any():
            return self.quats
        n = self.plane_normals()[self.plane_id.clamp_min(0)]
        n = n * torch.where(n[:, 2:3] < 0, -1.0, 1.0)  # the disc's frame; its facing is the renderer's
        frame = torch.stack([1.0 + n[:, 2], -n[:, 1], n[:, 0], torch.zeros_like(n[:, 0])], dim=1)
        frame = frame / frame.norm(dim=1, keepdim=True)
        angle = self.quats[:, [0, 3]]
        angle = angle / angle.norm(dim=1, keepdim=True).clamp_min(1e-12)
        spin = torch.stack([angle[:, 0], torch.zeros_like(angle[:, 0]), torch.zeros_like(angle[:, 0]), angle[:, 1]], 1)
        return torch.where(planar[:, None], quat_multiply(frame, spin), self.quats)

    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.opacity_logits)

    def colors(self) -> torch.Tensor:
        return (0.5 + SH_C0 * self.f_dc).clamp_min(0.0)

    def plane_equations(self) -> np.ndarray:
        """``[K, 4]`` float64 planes ``[n, d]`` of the current basis points (normal by F1, F2, F3's order)."""
        F = self.basis.detach().double().cpu().numpy()
        n = np.cross(F[:, 1] - F[:, 0], F[:, 2] - F[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return np.c_[n, -(n * F[:, 0]).sum(axis=1)]

    def covariances(self) -> torch.Tensor:
        rot = quat_to_rotmat(self.world_quats())
        m = rot * self.scales()[:, None, :]
        return m @ m.transpose(1, 2)

    # ------------------------------------------------------------------ structural edits
    def edit(self, keep: torch.Tensor, new: dict | None = None, new_plane_id: torch.Tensor | None = None):
        """Keep the Gaussians ``keep`` (bool ``[N]``), append ``new`` (a dict of PARAMS tensors).

        Returns the index map used to carry optimiser state: ``[N_new_total]`` with the old index
        of each kept Gaussian and -1 for appended ones.
        """
        idx = torch.nonzero(keep).flatten()
        src = torch.cat([idx, torch.full((0 if new is None else len(new["xyz"]),), -1, dtype=torch.long)])
        with torch.no_grad():
            for name in PARAMS:
                p = getattr(self, name)
                data = p.data[idx]
                if new is not None:
                    data = torch.cat([data, new[name].to(data)], dim=0)
                setattr(self, name, nn.Parameter(data))
            pid = self.plane_id[idx]
            if new is not None:
                pid = torch.cat([pid, new_plane_id.to(pid)])
            self.plane_id = pid
        return src

    def make_free(self, mask: torch.Tensor) -> int:
        """Turn the planar Gaussians in ``mask`` back to free ``xyz`` centres (DGR); returns how many."""
        mask = mask & self.planar_mask
        if mask.any():
            with torch.no_grad():
                self.xyz.data[mask] = self.means()[mask]
                self.quats.data[mask] = self.world_quats()[mask]
                self.plane_id[mask] = -1
        return int(mask.sum())


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton products ``a b`` of quaternions ``[N, 4]`` (w, x, y, z): the rotation ``b`` first, then ``a``."""
    aw, av = a[:, :1], a[:, 1:]
    bw, bv = b[:, :1], b[:, 1:]
    w = aw * bw - (av * bv).sum(1, keepdim=True)
    v = aw * bv + bw * av + torch.linalg.cross(av, bv, dim=1)
    return torch.cat([w, v], dim=1)


def _quat_z_to(n: torch.Tensor) -> torch.Tensor:
    """Quaternions (w, x, y, z) rotating +z onto the unit vectors ``n [N, 3]``."""
    n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)
    z = torch.tensor([0.0, 0.0, 1.0]).expand_as(n)
    axis = torch.cross(z, n, dim=1)
    w = 1.0 + (z * n).sum(1)
    q = torch.cat([w[:, None], axis], dim=1)
    flip = w < 1e-6  # n = -z: rotate 180 degrees about x
    q[flip] = torch.tensor([0.0, 1.0, 0.0, 0.0])
    return q / q.norm(dim=1, keepdim=True)
