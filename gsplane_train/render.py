"""Gaussian splatting renderers behind one interface: a pure-PyTorch rasterizer (CPU default, the
reference in tests) and gsplat (optional, CUDA).

``render(gaussians, camera, backend=...)`` returns RGB, alpha, expected depth and normals.  The
torch backend follows 3DGS (Kerbl et al. 2023): EWA splatting (Zwicker et al. 2001) of each
Gaussian's covariance through the local affine approximation of the projection, a 0.3 px
low-pass, alpha = opacity * exp(-d^T conic d / 2) clipped at 0.99 and dropped below 1/255, and
front-to-back compositing in depth order with early termination before the Gaussian that would
take the transmittance below 1e-4.  Instead of 16x16 tiles it enumerates the (pixel, Gaussian) pairs inside each
Gaussian's 3-sigma box, sorts them by (pixel, depth) and composites every pixel at once with a
segmented cumulative sum in float64, so autograd gives exact gradients of the same function.
Cost grows with the number of pairs: the footprint radius is capped at ``max_radius`` pixels and
the pair count at ``max_pairs`` (the lowest-alpha pairs are dropped first beyond it).

Extra channels: expected depth and normals are composited with the same weights.  A pair's depth
is where the pixel's ray meets the Gaussian's own plane (through its centre, normal to its
shortest axis; its centre's camera z where the ray grazes that plane): the centre z of 3DGS biases
the expected depth of an oblique surface towards the camera, by about a centimetre on our rooms,
because the nearer splats are composited first.  Normals are each Gaussian's shortest axis in world
coordinates, turned towards the camera.
``depth`` and ``normal`` are returned unnormalised; divide by ``alpha`` for per-pixel values.

Against gsplat's documented rules (``tests/test_gsplat_parity.py`` checks the rest, on the CPU, against its
pure-torch reference): the same projection, eps2d blur, 1/255 cut and transmittance stop; on purpose, alpha is
clamped at 0.99 (3DGS's value; gsplat's kernels use 0.999), a pixel stops before a Gaussian that would take T
*below* 1e-4 (gsplat: to 1e-4 or below, which only differs at equality), and the footprint is the
opacity-aware box rather than gsplat's 3.33-sigma radius per axis.

Colours are per-Gaussian RGB (spherical harmonics of degree 0, stored as the DC coefficient as
3DGS files do); view-dependent colour is left out of this CPU-first implementation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = [
    "RenderCamera",
    "RenderOutput",
    "render",
    "project_gaussians",
    "quat_to_rotmat",
    "SH_C0",
    "available_backends",
    "pixel_pairs",
    "composite_order",
    "transmittance",
    "exclusive_segment_cumsum",
    "segment_starts",
    "gsplat_module",
]

SH_C0 = 0.28209479177387814


@dataclass(frozen=True)
class RenderCamera:
    """World-to-camera ``R [3, 3]``, ``t [3]`` (OpenCV axes) and pinhole intrinsics of an image size."""

    R: torch.Tensor
    t: torch.Tensor
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @staticmethod
    def from_view(view, *, scale: float = 1.0, dtype=torch.float32) -> RenderCamera:
        """From a ``gsplane_train.data.View``, optionally downscaled (``scale`` < 1)."""
        c = view.camera
        w, h = max(1, round(c.width * scale)), max(1, round(c.height * scale))
        sx, sy = w / c.width, h / c.height
        return RenderCamera(
            torch.as_tensor(view.R, dtype=dtype),
            torch.as_tensor(view.t, dtype=dtype),
            c.fx * sx,
            c.fy * sy,
            c.cx * sx,
            c.cy * sy,
            w,
            h,
        )

    @property
    def centre(self) -> torch.Tensor:
        return -self.R.T @ self.t

    def matrices(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The 4x4 world-to-camera matrix and the 3x3 intrinsics, in ``like``'s dtype and device (gsplat's
        ``viewmats`` and ``Ks``, one camera)."""
        viewmat = torch.eye(4, device=like.device, dtype=like.dtype)
        viewmat[:3, :3] = self.R.to(like)
        viewmat[:3, 3] = self.t.to(like)
        K = torch.tensor([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=like.dtype)
        return viewmat, K.to(like.device)


@dataclass
class RenderOutput:
    """``rgb [H, W, 3]``, ``alpha [H, W]``, ``depth [H, W]`` and ``normal [H, W, 3]`` (both weighted
    sums: divide by alpha), ``means2d [N, 2]`` (pixel positions, gradients kept for densification),
    ``radii [N]`` (pixels, 0 = not drawn) and ``n_pairs``; surfels (:mod:`gsplane_train.surfels`) also give
    ``median_depth [H, W]`` (where the transmittance falls to 0.5; 0 where nothing is drawn) and
    ``distortion [H, W]`` (the depth distortion per pixel)."""

    rgb: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor
    normal: torch.Tensor
    means2d: torch.Tensor
    radii: torch.Tensor
    n_pairs: int
    median_depth: torch.Tensor | None = None
    distortion: torch.Tensor | None = None


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[N, 3, 3]`` of quaternions ``[N, 4]`` (w, x, y, z; normalised here)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)  # fmt: skip


def available_backends() -> list[str]:
    out = ["torch"]
    try:
        import gsplat  # noqa: F401

        if torch.cuda.is_available():
            out.append("gsplat")
    except ImportError:
        pass
    return out


def render(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    camera: RenderCamera,
    *,
    background: torch.Tensor | None = None,
    backend: str = "torch",
    near: float = 0.01,
    max_radius: int = 0,
    max_pairs: int = 8_000_000,
) -> RenderOutput:
    """Render Gaussians.

    Parameters
    ----------
    means
        ``[N, 3]`` centres (world).
    quats
        ``[N, 4]`` rotations (w, x, y, z), not necessarily normalised.
    scales
        ``[N, 3]`` standard deviations along the rotated axes (positive).
    opacities
        ``[N]`` in (0, 1).
    colors
        ``[N, 3]`` RGB.
    camera
        the view.
    background
        ``[3]`` colour behind the Gaussians (default black).
    backend
        ``"torch"`` (any device) or ``"gsplat"`` (CUDA, ``pip install gsplat``).
    near
        Gaussians closer than this (camera z) are not drawn.
    max_radius
        footprint cap in pixels; 0 = a quarter of the larger image side.
    max_pairs
        cap on (pixel, Gaussian) pairs.
    """
    if backend == "gsplat":
        return _render_gsplat(means, quats, scales, opacities, colors, camera, background, near)
    if backend != "torch":
        raise ValueError(f"backend: expected 'torch' or 'gsplat', got {backend!r}")
    return _render_torch(means, quats, scales, opacities, colors, camera, background, near, max_radius, max_pairs)


def project_gaussians(means, quats, scales, camera: RenderCamera, near: float = 0.01):
    """EWA projection of 3D Gaussians: ``(mean2d [N, 2], conic [N, 3] (a, b, c of the blurred 2D covariance's
    inverse), z [N] (camera depth), radius [N] (3 sigma of the larger axis, pixels), extent [N, 2] (per-axis
    pixel standard deviations), valid [N] (in front of ``near``), normal [N, 3] (world shortest axis towards the
    camera))``.

    The same conventions as gsplat's ``fully_fused_projection`` (pinhole, eps2d 0.3 px, the tangent point clamped
    to 1.3x the field of view); it differs on purpose in the radius (3 sigma of the larger eigenvalue, where gsplat
    takes 3.33 sigma per axis) and in culling (the opacity-aware box of the rasterizer, not the radius).
    """
    R, t = camera.R.to(means), camera.t.to(means)
    pc = means @ R.T + t
    x, y, z = pc.unbind(-1)
    valid = z > near
    zs = torch.where(valid, z, torch.ones_like(z))
    rot = quat_to_rotmat(quats)
    m = rot * scales[:, None, :]
    cov = m @ m.transpose(1, 2)
    cov_c = R @ cov @ R.T
    # clamp the tangent point to 1.3x the field of view, as 3DGS does, so edge Gaussians stay sane
    w_, h_ = camera.width, camera.height
    tx = (x / zs).clamp((-0.15 * w_ - camera.cx) / camera.fx, (1.15 * w_ - camera.cx) / camera.fx) * zs
    ty = (y / zs).clamp((-0.15 * h_ - camera.cy) / camera.fy, (1.15 * h_ - camera.cy) / camera.fy) * zs
    zeros = torch.zeros_like(zs)
    J = torch.stack(
        [camera.fx / zs, zeros, -camera.fx * tx / zs**2, zeros, camera.fy / zs, -camera.fy * ty / zs**2], dim=-1
    ).reshape(-1, 2, 3)
    cov2 = J @ cov_c @ J.transpose(1, 2)
    a = cov2[:, 0, 0] + 0.3
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + 0.3
    det = (a * c - b * b).clamp_min(1e-12)
    conic = torch.stack([c / det, -b / det, a / det], dim=-1)
    mean2d = torch.stack([camera.fx * x / zs + camera.cx, camera.fy * y / zs + camera.cy], dim=-1)
    mid = 0.5 * (a + c)
    lam = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
    radius = torch.ceil(3.0 * torch.sqrt(lam)).detach()
    extent = torch.sqrt(torch.stack([a, c], dim=-1)).detach()  # per-axis standard deviations (pixels)
    # world-frame normal: the shortest axis, facing the camera
    axis = torch.gather(rot, 2, scales.argmin(dim=1)[:, None, None].expand(-1, 3, 1)).squeeze(2)
    view_dir = means - camera.centre.to(means)
    axis = torch.where(((axis * view_dir).sum(-1) > 0)[:, None], -axis, axis)
    return mean2d, conic, z, radius, extent, valid, axis


def _render_torch(means, quats, scales, opacities, colors, camera, background, near, max_radius, max_pairs):
    dev, dt = means.device, means.dtype
    H, W = camera.height, camera.width
    mean2d, conic, z, radius, extent, valid, normal = project_gaussians(means, quats, scales, camera, near)
    cap = max_radius or max(4, max(H, W) // 4)
    r = radius.clamp(max=cap)
    # the box where alpha can reach 1/255: Mahalanobis distance sqrt(2 ln(255 o)) along each axis
    k = torch.sqrt((2.0 * torch.log(255.0 * opacities.detach().clamp_min(1e-6))).clamp_min(0.0))
    ex = (k[:, None] * extent).clamp(max=cap)
    mx, my = mean2d[:, 0].detach(), mean2d[:, 1].detach()
    x0 = torch.floor(mx - ex[:, 0]).clamp(0, W).long()
    x1 = torch.ceil(mx + ex[:, 0]).clamp(0, W).long()
    y0 = torch.floor(my - ex[:, 1]).clamp(0, H).long()
    y1 = torch.ceil(my + ex[:, 1]).clamp(0, H).long()
    bw, bh = (x1 - x0).clamp_min(0), (y1 - y0).clamp_min(0)
    drawn = valid & (bw > 0) & (bh > 0)
    counts = torch.where(drawn, bw * bh, torch.zeros_like(bw))
    radii = torch.where(drawn, r, torch.zeros_like(r))
    total = int(counts.sum())
    bg = torch.zeros(3, device=dev, dtype=dt) if background is None else background.to(dev, dt)
    if total == 0:
        zero = torch.zeros(H, W, device=dev, dtype=dt)
        rgb = bg.expand(H, W, 3) + 0.0 * colors.sum()
        return RenderOutput(rgb, zero, zero, zero[..., None].expand(H, W, 3), mean2d, radii, 0)
    with torch.no_grad():  # which pairs, in which order: no gradients needed
        gid, px, py = pixel_pairs(x0, y0, bw, counts)
        alpha = _pair_alpha(px, py, mean2d.detach()[gid], conic.detach()[gid], opacities.detach()[gid])
        gid, pix = composite_order(gid, py * W + px, alpha, z.detach(), max_pairs)
        pxc = (pix % W).to(dt) + 0.5
        pyc = torch.div(pix, W, rounding_mode="floor").to(dt) + 0.5
    # the differentiable part: one gather of everything per Gaussian, one scatter of everything per pixel
    ones = torch.ones_like(z)[:, None]
    # per-pixel depth of a pair: where the pixel's ray meets the Gaussian's own plane (through its
    # centre, normal to its shortest axis), not its centre's z, which biases the expected depth of an
    # oblique surface towards the camera (front splats weigh more); centre z where the ray grazes it
    n_cam = normal @ camera.R.to(means).T
    num = (n_cam * (means @ camera.R.to(means).T + camera.t.to(means))).sum(-1, keepdim=True)
    per_g = torch.cat([mean2d, conic, opacities[:, None], colors, z[:, None], normal, ones, n_cam, num], dim=1)
    per_g = per_g.index_select(0, gid)  # backward: index_add (CPU index_put with accumulate is slower)
    # one split, not column slices: each slice's backward zero-fills a whole [pairs, 18] gradient
    # (a fifth of a training step on a real facade), the split's backward is one concatenation
    g_m2, g_conic, g_op, g_col, g_z, g_normal1, g_ncam, g_num = per_g.split([2, 3, 1, 3, 1, 4, 3, 1], dim=1)
    alpha = _pair_alpha(pxc, pyc, g_m2, g_conic, g_op[:, 0], centred=True)
    T = transmittance(alpha, pix)
    w = T * alpha
    ray = torch.stack([(pxc - camera.cx) / camera.fx, (pyc - camera.cy) / camera.fy, torch.ones_like(pxc)], dim=1)
    den = (g_ncam * ray).sum(-1)
    grazing = den.abs() < 0.2 * ray.norm(dim=1)
    zp = torch.where(grazing, g_z[:, 0], g_num[:, 0] / torch.where(grazing, torch.ones_like(den), den))
    feats = torch.cat([g_col, zp[:, None], g_normal1], dim=1)
    out = torch.zeros(H * W, 8, device=dev, dtype=dt).index_add(0, pix, w[:, None] * feats)
    acc = out[:, 7]
    rgb = out[:, :3] + (1.0 - acc)[:, None] * bg
    return RenderOutput(
        rgb.reshape(H, W, 3),
        acc.reshape(H, W),
        out[:, 3].reshape(H, W),
        out[:, 4:7].reshape(H, W, 3),
        mean2d,
        radii,
        int(len(gid)),
    )


def _pair_alpha(px, py, m2, cg, op, centred=False):
    """alpha = min(0.99, o exp(-d^T conic d / 2)) of pixel centres (px, py) (+0.5 unless ``centred``)."""
    off = 0.0 if centred else 0.5
    mx, my = m2.unbind(1)  # unbind: one stack in backward, where column selects zero-fill a gradient each
    ca, cb, cc = cg.unbind(1)
    dx = px.to(m2.dtype) + off - mx
    dy = py.to(m2.dtype) + off - my
    power = -0.5 * (ca * dx * dx + 2 * cb * dx * dy + cc * dy * dy)
    return (op * torch.exp(power.clamp(max=0.0))).clamp(max=0.99)


def pixel_pairs(x0: torch.Tensor, y0: torch.Tensor, bw: torch.Tensor, counts: torch.Tensor):
    """``(gid, px, py)`` of every pixel in each Gaussian's box: ``counts`` (its box's pixels, 0 = not drawn)
    pixels from ``(x0, y0)`` in rows of ``bw``.  Shared by both rasterizers."""
    total = int(counts.sum())
    gid = torch.repeat_interleave(torch.arange(len(counts), device=counts.device), counts)
    start = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=counts.device) - start[gid]
    px = x0[gid] + local % bw[gid]
    py = y0[gid] + torch.div(local, bw[gid], rounding_mode="floor")
    return gid, px, py


def composite_order(gid: torch.Tensor, pix: torch.Tensor, alpha: torch.Tensor, depth: torch.Tensor, max_pairs: int):
    """The (pixel, Gaussian) pairs a pixel composites, as ``(gid, pix)`` sorted by pixel, then by the
    Gaussians' ``depth``: alpha at least 1/255, at most ``max_pairs`` (the lowest alphas dropped first), and,
    as 3DGS, each pixel stopped before the Gaussian that would take its transmittance below 1e-4 (T only
    falls, so the survivors are a prefix of each pixel).  Shared by both rasterizers."""
    n = len(depth)
    keep = alpha >= 1.0 / 255.0
    if int(keep.sum()) > max_pairs:
        keep &= alpha >= torch.topk(alpha[keep], max_pairs).values[-1]
    gid, pix, alpha = gid[keep], pix[keep], alpha[keep]
    zrank = torch.empty(n, dtype=torch.long, device=depth.device)
    zrank[torch.argsort(depth)] = torch.arange(n, device=depth.device)
    order = torch.argsort(pix * n + zrank[gid])
    gid, pix, alpha = gid[order], pix[order], alpha[order]
    alive = transmittance(alpha, pix) * (1.0 - alpha) >= 1e-4
    return gid[alive], pix[alive]


def segment_starts(pix: torch.Tensor) -> torch.Tensor:
    """Bool mask of the first pair of each pixel (pairs sorted by pixel)."""
    first = torch.ones_like(pix, dtype=torch.bool)
    first[1:] = pix[1:] != pix[:-1]
    return first


def exclusive_segment_cumsum(x: torch.Tensor, pix: torch.Tensor) -> torch.Tensor:
    """Per pair, the sum of ``x`` over the pairs before it in its pixel (pairs sorted by pixel)."""
    cs = torch.cumsum(x, 0) - x  # exclusive prefix sum over the whole array
    first = segment_starts(pix)
    seg = torch.cumsum(first.long(), 0) - 1
    return cs - cs[first][seg]


def transmittance(alpha: torch.Tensor, pix: torch.Tensor) -> torch.Tensor:
    """Per pair, the product of (1 - alpha) of the pairs before it in its pixel (sorted by pixel), summed
    as logarithms in float64."""
    return torch.exp(exclusive_segment_cumsum(torch.log1p(-alpha.to(torch.float64)), pix)).to(alpha.dtype)


def gsplat_module():
    """``gsplat``, or MissingDependencyError saying how to install it (both backends' wrappers)."""
    try:
        import gsplat
    except ImportError:
        from .errors import MissingDependencyError

        raise MissingDependencyError(
            'the gsplat backend needs gsplat and CUDA: pip install "gsplane[gsplat]"'
        ) from None
    return gsplat


def _render_gsplat(means, quats, scales, opacities, colors, camera, background, near):  # pragma: no cover - CUDA only
    rasterization = gsplat_module().rasterization
    dev = means.device
    viewmat, K = camera.matrices(means)
    rot = quat_to_rotmat(quats)
    axis = torch.gather(rot, 2, scales.argmin(dim=1)[:, None, None].expand(-1, 3, 1)).squeeze(2)
    view_dir = means - camera.centre.to(means)
    axis = torch.where(((axis * view_dir).sum(-1) > 0)[:, None], -axis, axis)
    feats = torch.cat([colors, axis], dim=1)
    img, alpha, meta = rasterization(
        means, quats, scales, opacities, feats, viewmat[None], K[None], camera.width, camera.height,
        near_plane=near, render_mode="RGB+ED", packed=False, absgrad=False,
    )  # fmt: skip
    img, alpha = img[0], alpha[0, ..., 0]
    bg = torch.zeros(3, device=dev) if background is None else background.to(dev)
    rgb = img[..., :3] + (1 - alpha)[..., None] * bg
    depth = img[..., 6] * alpha  # RGB+ED gives the expected depth normalised by alpha
    means2d = meta["means2d"][0]
    if means2d.requires_grad:
        means2d.retain_grad()
    return RenderOutput(
        rgb,
        alpha,
        depth,
        img[..., 3:6],
        means2d,
        meta["radii"][0].float().amax(-1) if meta["radii"].dim() == 3 else meta["radii"][0].float(),
        -1,
    )
