"""gsplane_train's 2D Gaussian surfels: ray-surfel depth, median depth, distortion, normal consistency, planar
surfels that take their plane's normal, DGR on surfels, gradients, and ``fit --basis 2dgs``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gsplane_train.model import GaussianModel  # noqa: E402
from gsplane_train.render import RenderCamera, quat_to_rotmat  # noqa: E402
from gsplane_train.surfels import depth_normals, normal_consistency, render_surfels  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "data" / "scenes" / "tiny_0"


def _cam(w=48, h=36, f=40.0, dtype=torch.float64):
    return RenderCamera(torch.eye(3, dtype=dtype), torch.zeros(3, dtype=dtype), f, f, w / 2, h / 2, w, h)


def _quat_about(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return torch.tensor([[math.cos(angle / 2), *(math.sin(angle / 2) * axis)]], dtype=torch.float64)


def test_an_oblique_surfel_renders_the_depth_where_each_ray_meets_its_plane():
    cam = _cam()
    q = _quat_about([1.0, 0.3, 0.0], 0.7)  # tilted 40 degrees
    mean = torch.tensor([[0.1, -0.05, 2.0]], dtype=torch.float64)
    scales = torch.tensor([[0.6, 0.4, 0.0]], dtype=torch.float64)
    out = render_surfels(mean, q, scales, torch.tensor([0.98], dtype=torch.float64),
                         torch.ones(1, 3, dtype=torch.float64), cam)  # fmt: skip
    n = quat_to_rotmat(q)[0, :, 2]
    ys, xs = torch.meshgrid(torch.arange(36.0, dtype=torch.float64) + 0.5,
                            torch.arange(48.0, dtype=torch.float64) + 0.5, indexing="ij")  # fmt: skip
    rays = torch.stack([(xs - 24) / 40, (ys - 18) / 40, torch.ones_like(xs)], -1)
    z_true = (n @ mean[0]) / (rays @ n)  # camera z of the ray-plane intersection
    core = out.alpha > 0.5  # well inside the disc: the intersection, not the filter, decides
    assert core.sum() > 100
    z = out.depth[core] / out.alpha[core]
    assert torch.allclose(z, z_true[core], atol=1e-9)
    assert torch.allclose(out.median_depth[core], z_true[core], atol=1e-9)
    # one surfel: no distortion; the rendered normal faces the camera
    assert out.distortion.abs().max() < 1e-12
    nn = out.normal[core] / out.alpha[core, None]
    assert torch.allclose(nn, -n.expand_as(nn) if n[2] > 0 else n.expand_as(nn), atol=1e-12)
    # the alpha follows exp(-(u² + v²)/2) at the centre pixel's ray
    assert abs(float(out.alpha.max()) - 0.98) < 0.02


def test_two_surfels_on_a_ray_give_the_papers_distortion_and_the_median_depth():
    cam = _cam(8, 8, f=8.0)
    means = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]], dtype=torch.float64)
    q = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    s = torch.tensor([[5.0, 5.0, 0.0]] * 2, dtype=torch.float64)  # both cover the image evenly
    op = torch.tensor([0.4, 0.9], dtype=torch.float64)
    out = render_surfels(means, q, s, op, torch.ones(2, 3, dtype=torch.float64), cam, distortion_near=0.5)
    # the centre pixel (4, 4): its ray (1/16, 1/16, 1) meets the surfels at (u, v) = z / 16 / 5 on each axis
    a1 = 0.4 * math.exp(-0.5 * 2 * (1 / 16 / 5) ** 2)
    a2 = 0.9 * math.exp(-0.5 * 2 * (3 / 16 / 5) ** 2)
    w1, w2 = a1, (1 - a1) * a2
    m1, m2 = 1 - 0.5 / 1.0, 1 - 0.5 / 3.0
    assert abs(float(out.alpha[4, 4]) - (w1 + w2)) < 1e-12
    assert abs(float(out.depth[4, 4]) - (w1 * 1.0 + w2 * 3.0)) < 1e-12
    assert abs(float(out.distortion[4, 4]) - 2 * w1 * w2 * (m2 - m1) ** 2) < 1e-12  # Σ_ij w_i w_j (m_i - m_j)²
    # median: the transmittance after the first surfel is 0.6 > 0.5, so the second one's depth
    assert abs(float(out.median_depth[4, 4]) - 3.0) < 1e-9


def test_normal_consistency_is_zero_on_a_flat_wall_of_aligned_surfels_and_grows_with_misalignment():
    cam = _cam(32, 24, f=30.0)
    g = np.stack(np.meshgrid(np.linspace(-1.5, 1.5, 25), np.linspace(-1.2, 1.2, 21)), -1).reshape(-1, 2)
    means = torch.tensor(np.c_[g, np.full(len(g), 2.0)], dtype=torch.float64)
    s = torch.full((len(g), 3), 0.12, dtype=torch.float64)
    op = torch.full((len(g),), 0.9, dtype=torch.float64)
    col = torch.ones(len(g), 3, dtype=torch.float64)
    flat = render_surfels(means, torch.tensor([[1.0, 0, 0, 0]] * len(g), dtype=torch.float64), s, op, col, cam)
    N, ok = depth_normals(flat.median_depth, cam)
    assert ok.sum() > 300 and torch.allclose(N[ok], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64), atol=1e-9)
    assert float(normal_consistency(flat, cam)) < 1e-6
    tilted = render_surfels(means, _quat_about([1, 0, 0], 0.5).expand(len(g), 4), s, op, col, cam)
    assert float(normal_consistency(tilted, cam)) > 0.05


def _planar_surfels(n=30, seed=0):
    rng = np.random.default_rng(seed)
    F = np.array([[[0.0, 0, 2.0], [1.0, 0.2, 2.3], [0.1, 1.0, 1.8]]])
    w = rng.uniform(-0.5, 1.2, size=(n, 2))
    pts = w[:, :1] * F[0, 0] + w[:, 1:] * F[0, 1] + (1 - w.sum(1, keepdims=True)) * F[0, 2]
    pid = np.r_[np.zeros(n - 5, int), -np.ones(5, int)]
    nrm = np.cross(F[0, 1] - F[0, 0], F[0, 2] - F[0, 0])
    return GaussianModel(pts, rng.uniform(size=(n, 3)), pid, F, np.full(n, 0.05), normals=[nrm / np.linalg.norm(nrm)],
                         surfel=True, point_normals=np.tile([0, 0, 1.0], (n, 1)))  # fmt: skip


def _normals_of(model):
    return quat_to_rotmat(model.world_quats())[:, :, 2]


def test_a_planar_surfels_normal_is_its_planes_normal_through_optimiser_steps():
    model = _planar_surfels()
    cam = RenderCamera(torch.eye(3), torch.zeros(3), 40.0, 40.0, 24, 18, 48, 36)
    opt = torch.optim.Adam([model.basis, model.w, model.quats, model.log_scales, model.f_dc], lr=0.02)
    target = torch.rand(36, 48, 3)
    for _ in range(15):
        out = render_surfels(model.means(), model.world_quats(), model.scales(), model.opacities(), model.colors(), cam)
        loss = (out.rgb - target).abs().mean() + normal_consistency(out, cam)
        opt.zero_grad()
        loss.backward()
        assert model.basis.grad.abs().sum() > 0 and model.quats.grad[:25, [0, 3]].abs().sum() > 0
        assert torch.isfinite(model.quats.grad).all() and torch.isfinite(model.basis.grad).all()
        opt.step()
    planar = model.planar_mask
    n = model.plane_normals()[0].detach()
    normals = _normals_of(model).detach()
    assert model.basis.detach().sub(model.basis.detach()[0, 0]).abs().sum() > 0  # the basis moved
    assert torch.allclose(normals[planar].abs() @ n.abs(), torch.ones(int(planar.sum())), atol=1e-6)
    assert (normals[planar] @ n).abs().min() > 1 - 1e-6
    # centres on the plane, scales two-axis
    p = model.means().detach()[planar]
    assert (((p - model.basis.detach()[0, 0]) @ n).abs() < 1e-5).all()
    assert (model.scales()[:, 2] == 0).all()
    # the in-plane angle turns the tangent axes, not the normal
    rot0 = quat_to_rotmat(model.world_quats()).detach()
    with torch.no_grad():
        model.quats[:, 3] += 0.3
    rot1 = quat_to_rotmat(model.world_quats()).detach()
    assert torch.allclose(rot0[planar][:, :, 2], rot1[planar][:, :, 2], atol=1e-6)
    assert (rot0[planar][:, :, 0] - rot1[planar][:, :, 0]).abs().max() > 0.1


def test_dgr_frees_a_surfel_where_it_is():
    model = _planar_surfels()
    cam = RenderCamera(torch.eye(3), torch.zeros(3), 40.0, 40.0, 24, 18, 48, 36)
    with torch.no_grad():
        model.quats[:, 3] = 0.4  # an in-plane angle
        before = render_surfels(model.means(), model.world_quats(), model.scales(), model.opacities(),
                                model.colors(), cam).rgb  # fmt: skip
        q_before = model.world_quats().clone()
    mask = torch.zeros(len(model), dtype=torch.bool)
    mask[:10] = True
    assert model.make_free(mask) == 10
    with torch.no_grad():
        after = render_surfels(model.means(), model.world_quats(), model.scales(), model.opacities(),
                               model.colors(), cam).rgb  # fmt: skip
    assert (model.plane_id[:10] == -1).all() and model.n_planar == 15
    assert torch.allclose(before, after, atol=1e-6)
    assert torch.allclose(quat_to_rotmat(model.world_quats()), quat_to_rotmat(q_before), atol=1e-6)


def test_surfel_render_edge_cases():
    cam = _cam(16, 12)
    # nothing in front of the camera: background, zero maps, gradients still defined
    m = torch.tensor([[0.0, 0, -1.0]], dtype=torch.float64, requires_grad=True)
    out = render_surfels(m, torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
                         torch.tensor([[0.1, 0.1, 0]], dtype=torch.float64), torch.tensor([0.5], dtype=torch.float64),
                         torch.ones(1, 3, dtype=torch.float64), cam)  # fmt: skip
    assert out.n_pairs == 0 and out.alpha.abs().max() == 0 and out.median_depth.abs().max() == 0
    # a surfel seen exactly edge-on is still drawn (the low-pass filter), at its centre's depth
    q = _quat_about([0, 1, 0], math.pi / 2)  # its plane contains the optical axis
    out = render_surfels(torch.tensor([[0.0, 0, 2.0]], dtype=torch.float64), q,
                         torch.tensor([[0.3, 0.3, 0]], dtype=torch.float64), torch.tensor([0.9], dtype=torch.float64),
                         torch.ones(1, 3, dtype=torch.float64), cam)  # fmt: skip
    assert out.n_pairs > 0 and out.alpha.max() > 0.5
    assert torch.isfinite(out.depth).all() and torch.isfinite(out.distortion).all()


def test_fit_with_the_2dgs_basis(tmp_path):
    pytest.importorskip("open3d")
    pytest.importorskip("igraph")
    from gsplane_cli.gsplane_train_cmd import main
    from gsplane_train.export import read_gaussians_ply
    from planemesh.planes import read_planes

    out = tmp_path / "fit"
    assert main(["fit", str(TINY), "-o", str(out), "--preset", "smoke", "--basis", "2dgs", "-q"]) == 0
    rep = json.loads((out / "fit.json").read_text())
    assert rep["config"]["basis"] == "2dgs" and rep["planar_gaussians"] > 0 and rep["mesh"]["faces"] > 1000
    assert math.isfinite(rep["test"]["psnr"])
    g = read_gaussians_ply(out / "gaussians.ply")
    assert np.all(g["scale_2"] < np.minimum(g["scale_0"], g["scale_1"]))  # flat discs to a 3DGS viewer
    # the exported planar surfels' normals (their rotations' third axis) are their planes' normals
    q = torch.tensor(np.c_[g["rot_0"], g["rot_1"], g["rot_2"], g["rot_3"]])
    normals = quat_to_rotmat(q)[:, :, 2].numpy()
    xyz = np.c_[g["x"], g["y"], g["z"]]
    planes = read_planes(out / "planes.json")
    aligned = np.zeros(len(xyz), bool)  # on a plane and facing along its normal
    for p in planes:
        on = np.abs(xyz @ p.normal + p.offset) < 1e-5
        assert on.sum() > 0
        aligned |= on & (np.abs(np.abs(normals @ p.normal) - 1) < 1e-5)
    assert aligned.sum() >= rep["planar_gaussians"]
    # a checkpoint of one basis does not resume the other: one line, exit 2
    assert main(["fit", str(TINY), "-o", str(out), "--preset", "smoke", "--basis", "3dgs", "--resume", "-q"]) == 2


def test_gsplat_2dgs_backend_matches_torch():  # pragma: no cover - needs CUDA
    if not torch.cuda.is_available():
        pytest.skip("no CUDA")
    pytest.importorskip("gsplat")
    cam = RenderCamera(torch.eye(3).cuda(), torch.zeros(3).cuda(), 60.0, 60.0, 32, 24, 64, 48)
    g = torch.Generator().manual_seed(0)
    means = torch.cat([torch.rand(80, 2, generator=g) - 0.5, 1.5 + torch.rand(80, 1, generator=g)], 1)
    quats, scales = torch.randn(80, 4, generator=g), 0.05 + 0.1 * torch.rand(80, 3, generator=g)
    op, col = 0.3 + 0.6 * torch.rand(80, generator=g), torch.rand(80, 3, generator=g)
    args = [x.cuda() for x in (means, quats, scales, op, col)]
    a = render_surfels(*args, cam, backend="torch")
    b = render_surfels(*args, cam, backend="gsplat")
    assert (a.rgb - b.rgb).abs().mean() < 0.01 and (a.alpha - b.alpha).abs().mean() < 0.01
    assert (a.normal - b.normal).abs().mean() < 0.02


def test_a_trainer_refuses_a_model_of_the_other_basis():
    from dataclasses import replace

    from gsplane_train.config import PRESETS
    from gsplane_train.data import load_dataset
    from gsplane_train.train import Trainer, init_model

    ds = load_dataset(TINY)
    gaussians = init_model(ds, None, None, planar=False)
    with pytest.raises(ValueError, match="basis: the model holds 3D Gaussians"):
        Trainer(ds, gaussians, replace(PRESETS["smoke"], basis="2dgs"))
    with pytest.raises(ValueError, match="basis: expected one of 3dgs, 2dgs"):
        Trainer(ds, gaussians, replace(PRESETS["smoke"], basis="4dgs"))
    surfels = init_model(ds, None, None, planar=False, basis_kind="2dgs")
    assert surfels.surfel and Trainer(ds, surfels, replace(PRESETS["smoke"], basis="2dgs")).model is surfels
    # free surfels start facing along their points' local normal, not all along +z
    n = quat_to_rotmat(surfels.world_quats())[:, :, 2]
    assert (n[:, 2].abs() < 0.9).float().mean() > 0.3
