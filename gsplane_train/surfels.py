"""2D Gaussian surfels (Huang et al., SIGGRAPH 2024): a CPU torch rasterizer and the surfels' geometric losses,
written from the paper's equations.

A surfel is a flat Gaussian disc: centre ``p``, two tangent axes ``t_u``, ``t_v`` (the first two columns of its
rotation) with standard deviations ``s_u``, ``s_v``, and the normal ``t_u × t_v``.  A point of its plane is
``p + s_u t_u u + s_v t_v v``; in homogeneous pixel coordinates ``T (u, v, 1)`` with
``T = K [R s_u t_u, R s_v t_v, R p + t]`` (3 x 3; the transpose of the paper's ``(WH)^T`` without its depth
row).  The ray of pixel ``(x, y)`` meets the surfel's plane where ``h_u = x T_3 - T_1`` and ``h_v = y T_3 - T_2``
(rows of ``T``, the two planes through the ray) are both orthogonal to ``(u, v, 1)``: ``(u, v) = (h_u × h_v)_{1,2}
/ (h_u × h_v)_3`` (the paper's Eq. 9).  The Gaussian there is ``exp(-(u² + v²) / 2)``; the paper's object-space
low-pass filter takes the larger of it and ``exp(-|x - c|² / (2 σ²))`` with ``σ = √2 / 2`` px around the
projected centre ``c`` (Eq. 11), so a surfel seen edge-on still covers a pixel.  The depth of a pair is the
camera z of the intersection point (``T_3 · (u, v, 1)``), or the centre's where the filter decides.

Compositing follows our 3DGS rasterizer (:mod:`gsplane_train.render`): pairs inside each surfel's box (the
projected square of half-side ``sqrt(2 ln(255 o))`` in (u, v), where alpha can reach 1/255, and the filter's
disc), alpha = min(0.99, o Ĝ), pairs below 1/255 dropped, sorted by (pixel, centre depth), each pixel stopped
before the transmittance would fall below 1e-4, the weights differentiable through one gather and one scatter.

Outputs: RGB, alpha, the expected depth (a weighted sum: divide by alpha), the rendered normal (weighted sum of
the surfels' normals, each turned towards the camera), the **median depth** (the depth of the pair at which the
transmittance falls to 0.5: where the surface is) and the **depth distortion** per pixel,
``Σ_ij w_i w_j (m_i - m_j)²`` over the pairs' mapped depths ``m = 1 - z_n / z`` (``z_n`` the distortion's near
depth), summed in one pass as ``2 Σ_i w_i (m_i² A_i - 2 m_i B_i + C_i)`` with ``A_i``, ``B_i``, ``C_i`` the
exclusive sums of ``w``, ``w m`` and ``w m²`` before ``i`` (exact in any order).  The paper's Eq. 13 prints
``|m_i - m_j|``; its weights (1000 bounded, 100 unbounded) go with the squared form its implementation uses (with
the absolute value at 1000 the loss drives a room's surfels transparent within 200 iterations: 0.16 mean alpha
against 0.46 without it on ``tiny_0``; squared at 100: 0.42).

Differences from gsplat's ``rasterization_2dgs`` on purpose (``tests/test_gsplat_parity.py`` compares the
rest): alpha is clamped at 0.99 (3DGS's value; gsplat's CUDA kernels use 0.999); the filter is centred on the
projected centre (the paper) where gsplat centres it on the middle of the projected ellipse's bounding box (the
same point for a surfel facing the camera); a pair's depth is its ray-surfel intersection where gsplat renders the
centre's depth; and the footprint box follows the opacity, as our 3DGS box does.
"""

from __future__ import annotations

import torch

from .render import (
    RenderCamera,
    RenderOutput,
    composite_order,
    exclusive_segment_cumsum,
    gsplat_module,
    pixel_pairs,
    quat_to_rotmat,
    transmittance,
)

__all__ = [
    "render_surfels",
    "surfel_projection",
    "pair_kernel",
    "depth_normals",
    "normal_consistency",
    "distortion_map",
]

FILTER_INV_VAR = 2.0  # 1 / σ² of the low-pass filter, σ = √2 / 2 px (the paper)


def surfel_projection(means, quats, scales, camera: RenderCamera, near: float = 0.01):
    """Per surfel: ``T [N, 3, 3]`` (rows: x, y, w of ``K [R s_u t_u, R s_v t_v, R p + t]``), the projected
    centre ``mean2d [N, 2]`` (its gradient is the surfel's screen-space gradient: ``T``'s third column is
    written as ``z (mean2d, 1)``), camera depth ``z [N]``, ``valid`` (in front of ``near``) and the world normal
    ``[N, 3]`` turned towards the camera."""
    R, t = camera.R.to(means), camera.t.to(means)
    pc = means @ R.T + t
    x, y, z = pc.unbind(-1)
    valid = z > near
    zs = torch.where(valid, z, torch.ones_like(z))
    rot = quat_to_rotmat(quats)
    KR = camera.matrices(means)[1] @ R
    tu = rot[:, :, 0] * scales[:, 0:1]
    tv = rot[:, :, 1] * scales[:, 1:2]
    mean2d = torch.stack([camera.fx * x / zs + camera.cx, camera.fy * y / zs + camera.cy], dim=-1)
    centre = zs[:, None] * torch.cat([mean2d, torch.ones_like(zs)[:, None]], dim=1)
    T = torch.stack([tu @ KR.T, tv @ KR.T, centre], dim=2)  # columns
    normal = rot[:, :, 2]
    view_dir = means - camera.centre.to(means)
    normal = torch.where(((normal * view_dir).sum(-1) > 0)[:, None], -normal, normal)
    return T, mean2d, z, valid, normal


def pair_kernel(px, py, T, mean2d):
    """The surfel kernel at pixel centres ``(px, py)`` (already +0.5) of pairs with rows ``T [M, 3, 3]`` and
    centres ``mean2d [M, 2]``: ``(power, depth, hit)``: ``power`` = ½ min(u² + v², 2 |x - c|²) (alpha is
    ``o exp(-power)``), the pair's camera depth, and ``hit`` (the ray-surfel intersection decided, not the
    filter)."""
    T0, T1, T2 = T[:, 0], T[:, 1], T[:, 2]
    hu = px[:, None] * T2 - T0
    hv = py[:, None] * T2 - T1
    cr = torch.linalg.cross(hu, hv, dim=1)
    c2 = cr[:, 2]
    tiny = c2.abs() < 1e-12
    c2 = torch.where(tiny, torch.full_like(c2, 1e-12), c2)
    u, v = cr[:, 0] / c2, cr[:, 1] / c2
    g3 = torch.where(tiny, torch.full_like(c2, float("inf")), u * u + v * v)
    dx, dy = px - mean2d[:, 0], py - mean2d[:, 1]
    g2 = FILTER_INV_VAR * (dx * dx + dy * dy)
    hit = g3 <= g2
    power = 0.5 * torch.minimum(g3, g2)
    uu = torch.where(hit, u, torch.zeros_like(u))
    vv = torch.where(hit, v, torch.zeros_like(v))
    depth = T2[:, 0] * uu + T2[:, 1] * vv + T2[:, 2]
    return power, depth, hit


def _boxes(T, mean2d, z, valid, opacities, camera, near, cap):
    """Each surfel's pixel box: the projected corners of the (u, v) square where alpha can reach 1/255, and
    the filter's disc; capped at ``cap`` pixels around the centre (and that cap where a corner is behind the
    camera)."""
    k = torch.sqrt((2.0 * torch.log(255.0 * opacities.clamp_min(1e-6))).clamp_min(0.0))
    corners = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], dtype=T.dtype, device=T.device)
    uv1 = torch.cat([k[:, None, None] * corners[None], torch.ones(len(k), 4, 1, dtype=T.dtype, device=T.device)], 2)
    h = uv1 @ T.transpose(1, 2)  # [N, 4, 3] homogeneous pixels of the corners
    w = h[..., 2]
    front = (w > near).all(dim=1)
    ws = torch.where(w > near, w, torch.ones_like(w))
    cx, cy = h[..., 0] / ws, h[..., 1] / ws
    r_f = k / FILTER_INV_VAR**0.5  # the filter: o exp(-|d|²) >= 1/255 within sqrt(ln(255 o)) px
    mx, my = mean2d[:, 0], mean2d[:, 1]
    lo_x = torch.minimum(cx.amin(1), mx - r_f)
    hi_x = torch.maximum(cx.amax(1), mx + r_f)
    lo_y = torch.minimum(cy.amin(1), my - r_f)
    hi_y = torch.maximum(cy.amax(1), my + r_f)
    big = torch.full_like(mx, float(cap))
    lo_x = torch.where(front, lo_x, mx - big).clamp(min=mx - cap)
    hi_x = torch.where(front, hi_x, mx + big).clamp(max=mx + cap)
    lo_y = torch.where(front, lo_y, my - big).clamp(min=my - cap)
    hi_y = torch.where(front, hi_y, my + big).clamp(max=my + cap)
    W, H = camera.width, camera.height
    x0 = torch.floor(lo_x).clamp(0, W).long()
    x1 = torch.ceil(hi_x).clamp(0, W).long()
    y0 = torch.floor(lo_y).clamp(0, H).long()
    y1 = torch.ceil(hi_y).clamp(0, H).long()
    bw, bh = (x1 - x0).clamp_min(0), (y1 - y0).clamp_min(0)
    drawn = valid & (bw > 0) & (bh > 0)
    radius = torch.maximum(torch.maximum(hi_x - mx, mx - lo_x), torch.maximum(hi_y - my, my - lo_y)).ceil()
    return x0, y0, bw, bh, drawn, radius


def render_surfels(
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
    distortion_near: float = 0.2,
    max_radius: int = 0,
    max_pairs: int = 8_000_000,
) -> RenderOutput:
    """Render 2D Gaussian surfels: the torch rasterizer, or gsplat's ``rasterization_2dgs`` (CUDA).

    Parameters
    ----------
    means, quats, opacities, colors, camera, background, backend, near, max_radius, max_pairs
        as :func:`gsplane_train.render.render`.
    scales
        ``[N, 2]`` or ``[N, 3]`` standard deviations along the first two rotated axes (a third is ignored).
    distortion_near
        ``z_n`` of the distortion's depth map ``m = 1 - z_n / z`` (scene units; the trainer passes a tenth of the
        scene extent).

    Returns
    -------
    RenderOutput
        with ``median_depth [H, W]`` (0 where nothing is drawn) and ``distortion [H, W]`` set.
    """
    if backend == "gsplat":
        return _render_gsplat_2dgs(means, quats, scales, opacities, colors, camera, background, near, distortion_near)
    if backend != "torch":
        raise ValueError(f"backend: expected 'torch' or 'gsplat', got {backend!r}")
    dev, dt = means.device, means.dtype
    H, W = camera.height, camera.width
    T, mean2d, z, valid, normal = surfel_projection(means, quats, scales, camera, near)
    cap = max_radius or max(4, max(H, W) // 4)
    with torch.no_grad():
        x0, y0, bw, bh, drawn, radius = _boxes(T.detach(), mean2d.detach(), z, valid, opacities.detach(), camera,
                                               near, cap)  # fmt: skip
        counts = torch.where(drawn, bw * bh, torch.zeros_like(bw))
        radii = torch.where(drawn, radius, torch.zeros_like(radius))
    bg = torch.zeros(3, device=dev, dtype=dt) if background is None else background.to(dev, dt)
    zero = torch.zeros(H, W, device=dev, dtype=dt)
    if int(counts.sum()) == 0:
        rgb = bg.expand(H, W, 3) + 0.0 * colors.sum()
        return RenderOutput(rgb, zero, zero, zero[..., None].expand(H, W, 3), mean2d, radii, 0, zero, zero)
    with torch.no_grad():
        gid, px, py = pixel_pairs(x0, y0, bw, counts)
        power, _, _ = pair_kernel(px.to(dt) + 0.5, py.to(dt) + 0.5, T.detach()[gid], mean2d.detach()[gid])
        alpha = (opacities.detach()[gid] * torch.exp(-power)).clamp(max=0.99)
        gid, pix = composite_order(gid, py * W + px, alpha, z.detach(), max_pairs)
        pxc = (pix % W).to(dt) + 0.5
        pyc = torch.div(pix, W, rounding_mode="floor").to(dt) + 0.5
    per_g = torch.cat([T.reshape(-1, 9), mean2d, opacities[:, None], colors, normal], dim=1).index_select(0, gid)
    g_T, g_m2, g_op, g_col, g_n = per_g.split([9, 2, 1, 3, 3], dim=1)
    power, depth, _ = pair_kernel(pxc, pyc, g_T.reshape(-1, 3, 3), g_m2)
    alpha = (g_op[:, 0] * torch.exp(-power)).clamp(max=0.99)
    Tr = transmittance(alpha, pix)
    w = Tr * alpha
    ones = torch.ones_like(w)[:, None]
    feats = torch.cat([g_col, depth[:, None], g_n, ones], dim=1)
    out = torch.zeros(H * W, 8, device=dev, dtype=dt).index_add(0, pix, w[:, None] * feats)
    acc = out[:, 7]
    rgb = out[:, :3] + (1.0 - acc)[:, None] * bg
    # median depth: the last pair entered while the transmittance is above 0.5 (the first always is)
    with torch.no_grad():
        idx = torch.arange(len(pix), device=dev)
        last = torch.full((H * W,), -1, dtype=torch.long, device=dev)
        last.scatter_reduce_(0, pix[Tr > 0.5], idx[Tr > 0.5], reduce="amax")
        has = last >= 0
    median = torch.zeros(H * W, device=dev, dtype=dt)
    median = median.index_put((torch.nonzero(has).flatten(),), depth[last[has]])
    m = 1.0 - distortion_near / depth.clamp_min(1e-6)
    A = exclusive_segment_cumsum(w, pix)
    B = exclusive_segment_cumsum(w * m, pix)
    C = exclusive_segment_cumsum(w * m * m, pix)
    dist = torch.zeros(H * W, device=dev, dtype=dt).index_add(0, pix, 2.0 * w * (m * m * A - 2.0 * m * B + C))
    return RenderOutput(
        rgb.reshape(H, W, 3),
        acc.reshape(H, W),
        out[:, 3].reshape(H, W),
        out[:, 4:7].reshape(H, W, 3),
        mean2d,
        radii,
        int(len(gid)),
        median.reshape(H, W),
        dist.reshape(H, W),
    )


def depth_normals(depth: torch.Tensor, camera: RenderCamera) -> tuple[torch.Tensor, torch.Tensor]:
    """Normals ``[H, W, 3]`` (world frame, towards the camera) of the surface a depth map ``[H, W]`` describes,
    from the cross product of its central differences in camera space, and the mask of pixels where all four
    neighbours have depth (the image border excluded)."""
    H, W = depth.shape
    ys, xs = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device) + 0.5,
        torch.arange(W, dtype=depth.dtype, device=depth.device) + 0.5,
        indexing="ij",
    )
    P = torch.stack([(xs - camera.cx) / camera.fx * depth, (ys - camera.cy) / camera.fy * depth, depth], dim=-1)
    dx = torch.zeros_like(P)
    dy = torch.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = torch.linalg.cross(dy, dx, dim=-1)  # OpenCV axes: (dy × dx) points back towards the camera
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    ok = torch.zeros_like(depth, dtype=torch.bool)
    d = depth > 0
    ok[1:-1, 1:-1] = d[1:-1, 1:-1] & d[2:, 1:-1] & d[:-2, 1:-1] & d[1:-1, 2:] & d[1:-1, :-2]
    return n @ camera.R.to(n), ok  # camera -> world: R^T n, row vectors


def normal_consistency(out: RenderOutput, camera: RenderCamera) -> torch.Tensor:
    """The paper's normal consistency ``Σ_i w_i (1 - n_iᵀ N)`` = alpha - n_rendered · N, averaged over the
    pixels where ``N``, the normal of the median depth's surface, is defined.  Gradients flow into both: the
    surfels turn towards the surface their depths describe, and the depths flatten towards the normals."""
    N, ok = depth_normals(out.median_depth, camera)
    if not ok.any():
        return out.alpha.sum() * 0.0
    per = out.alpha - (out.normal * N).sum(-1)
    return per[ok].mean()


def distortion_map(out: RenderOutput) -> torch.Tensor:
    """The mean per-pixel depth distortion of a surfel render."""
    return out.distortion.mean()


def _render_gsplat_2dgs(
    means, quats, scales, opacities, colors, camera, background, near, distortion_near
):  # pragma: no cover - CUDA only
    """gsplat's ``rasterization_2dgs`` with the torch rasterizer's inputs and outputs (CUDA only).  gsplat's
    normal of a surfel is its rotation's third column times its third scale, so the third scale is passed as 1
    (nothing else reads it); it renders the expected depth normalised by alpha (multiplied back), a pair's depth as
    its centre's, and the distortion as the absolute differences of camera depths (its "L1 version"): scaled here
    by ``(distortion_near / z²)² z`` at the median depth ``z``, the squared slope of our map ``m = 1 - z_n / z``
    times one depth's worth of differences: the same order of magnitude as the torch backend's, not the same
    function."""
    rasterization_2dgs = gsplat_module().rasterization_2dgs
    dev = means.device
    viewmat, K = camera.matrices(means)
    sc = torch.cat([scales[:, :2], torch.ones_like(scales[:, :1])], dim=1)
    img, alpha, normals, _, distort, median, meta = rasterization_2dgs(
        means, quats, sc, opacities, colors, viewmat[None], K[None], camera.width, camera.height,
        near_plane=near, render_mode="RGB+ED", distloss=True, depth_mode="median",
    )  # fmt: skip
    img, alpha = img[0], alpha[0, ..., 0]
    bg = torch.zeros(3, device=dev) if background is None else background.to(dev)
    rgb = img[..., :3] + (1 - alpha)[..., None] * bg
    med = median[0, ..., 0]
    zref = med[med > 0].median() if (med > 0).any() else torch.ones((), device=dev)
    means2d = meta["means2d"][0]
    if means2d.requires_grad:
        means2d.retain_grad()
    radii = meta["radii"][0].float()
    return RenderOutput(
        rgb, alpha, img[..., 3] * alpha, normals[0], means2d,  # gsplat turns the normals into the world frame
        radii.amax(-1) if radii.dim() == 2 else radii, -1, med,
        distort[0, ..., 0] * (distortion_near / zref.detach() ** 2) ** 2 * zref.detach(),
    )  # fmt: skip
