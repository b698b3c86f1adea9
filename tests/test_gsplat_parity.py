"""Our rasterizers against gsplat's pure-torch reference, on the CPU: the gsplat backend's conventions checked
by construction (gsplat's CUDA kernels do not run here).

- 3DGS projection (means2d, conics, depths, culling) against ``_fully_fused_projection`` on random Gaussians and
  cameras: anisotropic, tiny, huge, near and behind the camera, off-screen.
- 3DGS compositing against gsplat's documented per-pixel rules (alpha = min(clamp, o exp(-σ)), σ < 0 or alpha
  below 1/255 skipped, a pixel stops where T would reach 1e-4), written as gsplat's CUDA loop is, one pixel at
  a time, with gsplat's projection; and against gsplat's torch ``accumulate`` on our pairs.
- 2DGS projection (ray transforms, normals, depths, culling) against ``_fully_fused_projection_2dgs``, and the
  surfel kernel (ray-splat intersection, low-pass filter) and compositing against ``accumulate_2dgs``.

gsplat's torch ``accumulate`` functions import two compositing primitives from nerfacc (a CUDA package): the
tests give them a small stand-in (exclusive product of 1 - alpha along sorted rays, weighted sums), so the
kernels compared are gsplat's own.
"""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
import torch

gsplat_torch = pytest.importorskip("gsplat.cuda._torch_impl")
gsplat_2dgs = pytest.importorskip("gsplat.cuda._torch_impl_2dgs")

from gsplane_train.render import RenderCamera, project_gaussians, quat_to_rotmat, render  # noqa: E402
from gsplane_train.surfels import render_surfels, surfel_projection  # noqa: E402

torch.set_default_dtype(torch.float32)


@pytest.fixture(autouse=True)
def _nerfacc_stand_in(monkeypatch):
    """nerfacc's two primitives gsplat's torch ``accumulate`` calls, for pairs sorted by ray."""
    mod = types.ModuleType("nerfacc")

    def render_weight_from_alpha(alphas, ray_indices, n_rays):
        la = torch.log1p(-alphas.double())
        cs = torch.cumsum(la, 0) - la
        first = torch.ones_like(ray_indices, dtype=torch.bool)
        first[1:] = ray_indices[1:] != ray_indices[:-1]
        seg = torch.cumsum(first.long(), 0) - 1
        trans = torch.exp(cs - cs[first][seg]).to(alphas.dtype)
        return trans * alphas, trans

    def accumulate_along_rays(weights, values, ray_indices, n_rays):
        v = weights[:, None] if values is None else weights[:, None] * values
        return torch.zeros(n_rays, v.shape[1], dtype=v.dtype).index_add(0, ray_indices, v)

    mod.render_weight_from_alpha = render_weight_from_alpha
    mod.accumulate_along_rays = accumulate_along_rays
    monkeypatch.setitem(sys.modules, "nerfacc", mod)


def _camera(rng, W=96, H=72) -> RenderCamera:
    """A random camera looking at the origin from 1.5-4 units away, with a random roll and principal point."""
    eye = rng.normal(size=3)
    eye *= rng.uniform(1.5, 4.0) / np.linalg.norm(eye)
    fwd = -eye / np.linalg.norm(eye)
    up = rng.normal(size=3)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])  # rows: camera x, y, z in the world (OpenCV)
    t = -R @ eye
    f = rng.uniform(0.6, 1.6) * W
    return RenderCamera(torch.tensor(R, dtype=torch.float32), torch.tensor(t, dtype=torch.float32), f,
                        f * rng.uniform(0.9, 1.1), W / 2 + rng.uniform(-8, 8), H / 2 + rng.uniform(-6, 6), W, H)  # fmt: skip


def _gaussians(rng, n=400, cam: RenderCamera | None = None):
    """Random Gaussians: most around the origin, some near and behind the camera and off-screen; scales from
    tiny (0.1 px) to huge (half the scene), very anisotropic."""
    means = rng.normal(scale=0.7, size=(n, 3))
    if cam is not None:
        c = cam.centre.numpy()
        fwd = cam.R[2].numpy()
        k = n // 8
        means[:k] = (
            c + fwd * rng.uniform(-0.2, 0.05, size=(k, 1)) + rng.normal(scale=0.05, size=(k, 3))
        )  # near / behind
        means[k : 2 * k] = c + fwd * 2.0 + rng.normal(scale=3.0, size=(k, 3))  # many off-screen
    log_s = rng.uniform(np.log(1e-4), np.log(0.5), size=(n, 3))
    quats = rng.normal(size=(n, 4))
    op = rng.uniform(0.05, 0.95, size=n)
    col = rng.uniform(size=(n, 3))
    as_t = [torch.tensor(a, dtype=torch.float32) for a in (means, quats, np.exp(log_s), op, col)]
    return as_t


def _viewmat(cam: RenderCamera) -> torch.Tensor:
    v = torch.eye(4)
    v[:3, :3] = cam.R
    v[:3, 3] = cam.t
    return v[None]


def _K(cam: RenderCamera, dtype=torch.float32) -> torch.Tensor:
    return torch.tensor([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]], dtype=dtype)[None]


@pytest.mark.parametrize("seed", range(4))
def test_3dgs_projection_matches_gsplat(seed):
    rng = np.random.default_rng(seed)
    cam = _camera(rng)
    # in float64: the comparison is of the formulas, not of float32 rounding in near-singular covariances
    means, quats, scales, op, _ = (x.double() for x in _gaussians(rng, cam=cam))
    mean2d, conic, z, radius, extent, valid, _ = project_gaussians(means, quats, scales, cam, 0.01)
    covars, _ = gsplat_torch._quat_scale_to_covar_preci(quats, scales, compute_preci=False, triu=False)
    radii, g_m2, g_depth, g_conic, _ = gsplat_torch._fully_fused_projection(
        means, covars, _viewmat(cam).double(), _K(cam, torch.float64), cam.width, cam.height, eps2d=0.3, near_plane=0.01
    )
    g_m2, g_depth, g_conic, radii = g_m2[0], g_depth[0], g_conic[0], radii[0]
    # depth and near-plane culling: the same
    torch.testing.assert_close(z, g_depth, rtol=1e-12, atol=1e-12)
    g_valid = radii.amax(-1) > 0
    assert not (g_valid & ~valid).any()  # gsplat draws nothing we cull at the near plane
    # where drawn: the same pixel centre and the same blurred conic (the tangent point clamped alike)
    ok = valid & g_valid
    assert ok.sum() > 100
    torch.testing.assert_close(mean2d[ok], g_m2[ok], rtol=1e-9, atol=1e-9)
    scale = g_conic[ok].abs().amax(1, keepdim=True)
    torch.testing.assert_close(conic[ok] / scale, g_conic[ok] / scale, rtol=1e-9, atol=1e-9)
    # off-screen culling: gsplat's 3.33-sigma box per axis against ours (3.33 sigma at opacity 1, less below)
    box = 3.33 * extent
    inside = ((mean2d + box > 0) & (mean2d - box < torch.tensor([cam.width, cam.height]))).all(1) & valid
    near_edge = ((mean2d + box).abs().amin(1) < 2) | (
        (torch.tensor([cam.width, cam.height]) - (mean2d - box)).abs().amin(1) < 2
    )
    assert ((inside != g_valid) & ~near_edge).sum() == 0


def _reference_pixel(px, py, order, m2, conic, op, col, clamp):
    """One pixel, as gsplat's CUDA forward loop documents it: Gaussians front to back; sigma < 0 or alpha below
    1/255 skipped; stop (exclusive) where the next transmittance would be 1e-4 or below."""
    T, rgb = 1.0, np.zeros(3)
    for g in order:
        dx, dy = m2[g, 0] - px, m2[g, 1] - py
        a, b, c = conic[g]
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = min(clamp, op[g] * np.exp(-sigma))
        if sigma < 0 or alpha < 1 / 255:
            continue
        nxt = T * (1 - alpha)
        if nxt <= 1e-4:
            break
        rgb += col[g] * alpha * T
        T = nxt
    return rgb, 1 - T


@pytest.mark.parametrize("case", ["random", "opaque stack", "faint", "tiny"])
def test_3dgs_compositing_follows_gsplats_rules(case):
    rng = np.random.default_rng(7)
    cam = _camera(rng, 48, 36)
    means, quats, scales, op, col = _gaussians(rng, 300)
    if case == "opaque stack":  # the transmittance stop: many opaque Gaussians on every ray
        op = torch.full_like(op, 0.9)
        scales = scales.clamp_min(0.2)
    elif case == "faint":  # the 1/255 cut
        op = torch.full_like(op, 0.012)
    elif case == "tiny":  # eps2d: sub-pixel Gaussians are drawn as the 0.3 px blur says
        scales = torch.full_like(scales, 1e-4)
        op = torch.full_like(op, 0.9)
    out = render(means, quats, scales, op, col, cam, max_radius=10_000)
    covars, _ = gsplat_torch._quat_scale_to_covar_preci(quats, scales, compute_preci=False, triu=False)
    radii, m2, depth, conic, _ = gsplat_torch._fully_fused_projection(
        means, covars, _viewmat(cam), _K(cam), cam.width, cam.height, eps2d=0.3, near_plane=0.01
    )
    m2, depth, conic, radii = (x[0].double().numpy() for x in (m2, depth, conic, radii))
    drawn = np.nonzero(radii.max(-1) > 0)[0]
    order = drawn[np.argsort(depth[drawn], kind="stable")]
    opn, coln = op.double().numpy(), col.double().numpy()
    worst = 0.0
    for py in range(0, cam.height, 3):
        for px in range(0, cam.width, 3):
            # 0.99: 3DGS's clamp, ours on purpose (gsplat 0.999); the rest is gsplat's loop
            rgb, alpha = _reference_pixel(px + 0.5, py + 0.5, order, m2, conic, opn, coln, 0.99)
            worst = max(worst, abs(alpha - float(out.alpha[py, px])), np.abs(rgb - out.rgb[py, px].numpy()).max())
    assert worst < 2e-4, worst
    assert out.alpha.max() > (0.9 if case != "faint" else 0.0)


def test_3dgs_pairs_through_gsplats_accumulate():
    """Our composited pairs fed to gsplat's torch ``accumulate`` (its kernel, its weights) give our image."""
    from gsplane_train.render import composite_order, pixel_pairs

    rng = np.random.default_rng(3)
    cam = _camera(rng, 40, 30)
    means, quats, scales, op, col = _gaussians(rng, 200)
    op = op.clamp(max=0.9)  # below both clamps: 0.99 (ours) and 0.999 (gsplat's)
    out = render(means, quats, scales, op, col, cam, max_radius=10_000)
    mean2d, conic, z, _, extent, valid, _ = project_gaussians(means, quats, scales, cam, 0.01)
    W, H = cam.width, cam.height
    x0 = torch.zeros(len(means), dtype=torch.long)
    bw = torch.full_like(x0, W)
    counts = torch.where(valid, torch.full_like(x0, W * H), torch.zeros_like(x0))
    gid, px, py = pixel_pairs(x0, x0, bw, counts)
    d = torch.stack([px + 0.5 - mean2d[gid, 0], py + 0.5 - mean2d[gid, 1]], 1)
    c = conic[gid]
    alpha = (
        op[gid] * torch.exp(-0.5 * (c[:, 0] * d[:, 0] ** 2 + c[:, 2] * d[:, 1] ** 2) - c[:, 1] * d[:, 0] * d[:, 1])
    ).clamp(max=0.99)
    gid, pix = composite_order(gid, py * W + px, alpha, z, 10**9)
    rgb, acc = gsplat_torch.accumulate(mean2d[None], conic[None], op[None], col[None], gid, pix,
                                       torch.zeros_like(gid), W, H)  # fmt: skip
    torch.testing.assert_close(acc[0, ..., 0], out.alpha, atol=2e-5, rtol=0)
    torch.testing.assert_close(rgb[0], out.rgb, atol=2e-5, rtol=0)


def _surfels(rng, n, cam):
    means, quats, scales, op, col = _gaussians(rng, n, cam)
    scales = scales.clone()
    # the third scale: ignored by our surfels; gsplat's normal is the rotation's third column times it (CUDA and
    # torch alike), so 1 gives unit normals, as our gsplat backend passes
    scales[:, 2] = 1.0
    return means, quats, scales, op, col


@pytest.mark.parametrize("seed", range(4))
def test_2dgs_projection_matches_gsplat(seed):
    rng = np.random.default_rng(100 + seed)
    cam = _camera(rng)
    means, quats, scales, op, _ = (x.double() for x in _surfels(rng, 400, cam))
    T, mean2d, z, valid, normal = surfel_projection(means, quats, scales, cam, 0.01)
    radii, g_m2, g_depth, g_T, g_normal = gsplat_2dgs._fully_fused_projection_2dgs(
        means, quats, scales, _viewmat(cam).double(), _K(cam, torch.float64), cam.width, cam.height, near_plane=0.01
    )
    g_T, g_depth, g_normal, radii, g_m2 = g_T[0], g_depth[0], g_normal[0], radii[0], g_m2[0]
    torch.testing.assert_close(z, g_depth, rtol=1e-12, atol=1e-12)
    ok = valid
    s = g_T[ok].abs().amax(dim=(1, 2), keepdim=True)
    torch.testing.assert_close(T[ok] / s, g_T[ok] / s, rtol=1e-9, atol=1e-9)  # the ray transform, row for row
    # the normal: the rotation's third axis towards the camera (gsplat's in the camera frame)
    torch.testing.assert_close((normal @ cam.R.T.double())[ok], g_normal[ok], rtol=1e-9, atol=1e-9)
    assert not ((radii.amax(-1) > 0) & ~valid).any()
    # a surfel facing the camera: gsplat's bounding-box centre is the projected centre, our filter's centre
    face = (g_normal[:, 2].abs() > 0.999) & ok
    if face.any():
        torch.testing.assert_close(mean2d[face], g_m2[face], atol=1e-3, rtol=0)


@pytest.mark.parametrize("case", ["random", "edge-on"])
def test_2dgs_kernel_and_compositing_match_gsplats_accumulate(case):
    """Our surfel render against gsplat's ``accumulate_2dgs`` (its ray-splat intersection, its low-pass filter,
    its weights) on our composited pairs, with our projected centres as the filter's centre."""
    from gsplane_train.render import composite_order, pixel_pairs
    from gsplane_train.surfels import pair_kernel

    rng = np.random.default_rng(11)
    cam = _camera(rng, 40, 30)
    means, quats, scales, op, col = _surfels(rng, 200, None)
    op = op.clamp(max=0.9)
    if case == "edge-on":  # surfels whose plane contains the ray: only the filter draws them
        view = means - cam.centre
        n = torch.linalg.cross(view, torch.randn_like(view), dim=1)
        tu = view / view.norm(dim=1, keepdim=True)
        tv = torch.linalg.cross(n / n.norm(dim=1, keepdim=True), tu, dim=1)
        rot = torch.stack([tu, tv, torch.linalg.cross(tu, tv, dim=1)], dim=2)
        quats = _rotmat_to_quat(rot)
    out = render_surfels(means, quats, scales, op, col, cam, max_radius=10_000)
    T, mean2d, z, valid, normal = surfel_projection(means, quats, scales, cam, 0.01)
    W, H = cam.width, cam.height
    x0 = torch.zeros(len(means), dtype=torch.long)
    counts = torch.where(valid, torch.full_like(x0, W * H), torch.zeros_like(x0))
    gid, px, py = pixel_pairs(x0, x0, torch.full_like(x0, W), counts)
    power, _, _ = pair_kernel(px + 0.5, py + 0.5, T[gid], mean2d[gid])
    alpha = (op[gid] * torch.exp(-power)).clamp(max=0.99)
    gid, pix = composite_order(gid, py * W + px, alpha, z, 10**9)
    rgb, acc, nrm = gsplat_2dgs.accumulate_2dgs(mean2d[None], T[None], op[None], col[None], normal[None], gid, pix,
                                                torch.zeros_like(gid), W, H)  # fmt: skip
    torch.testing.assert_close(acc[0, ..., 0], out.alpha, atol=5e-5, rtol=0)
    torch.testing.assert_close(rgb[0], out.rgb, atol=5e-5, rtol=0)
    torch.testing.assert_close(nrm[0], out.normal, atol=5e-5, rtol=0)
    assert out.alpha.max() > 0.3
    if case == "edge-on":
        assert out.n_pairs > 0  # drawn by the filter alone


def _rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Quaternions (w, x, y, z) of proper rotation matrices (via the largest-diagonal branch)."""
    out = []
    for m in R.double().numpy():
        tr = np.trace(m)
        if tr > 0:
            s = 2 * np.sqrt(tr + 1)
            q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        else:
            i = int(np.argmax(np.diag(m)))
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
            q = [0.0] * 4
            q[0] = (m[k, j] - m[j, k]) / s
            q[1 + i] = 0.25 * s
            q[1 + j] = (m[j, i] + m[i, j]) / s
            q[1 + k] = (m[k, i] + m[i, k]) / s
        out.append(q)
    q = torch.tensor(np.array(out), dtype=torch.float32)
    torch.testing.assert_close(quat_to_rotmat(q), R, atol=1e-4, rtol=0)
    return q
