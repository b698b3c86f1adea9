"""gsplane_train: rasterizer (dense float64 reference, gradcheck), planar model, densification, DGR, fit smoke test."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gsplane_train.config import Schedule  # noqa: E402
from gsplane_train.model import GaussianModel, affine_weights  # noqa: E402
from gsplane_train.render import RenderCamera, quat_to_rotmat, render  # noqa: E402
from gsplane_train.strategy import Strategy, carry_optimizer_state, dgr_select  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "data" / "scenes" / "tiny_0"


def _camera(w=12, h=9, dtype=torch.float64):
    return RenderCamera(torch.eye(3, dtype=dtype), torch.zeros(3, dtype=dtype), 10.0, 10.0, w / 2, h / 2, w, h)


def _gaussians(n=6, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    means = torch.cat(
        [torch.rand(n, 2, generator=g, dtype=dtype) * 0.8 - 0.4, 1.5 + torch.rand(n, 1, generator=g, dtype=dtype)], 1
    )
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = 0.05 + 0.1 * torch.rand(n, 3, generator=g, dtype=dtype)
    opac = 0.3 + 0.6 * torch.rand(n, generator=g, dtype=dtype)
    cols = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, cols


def _dense_reference(means, quats, scales, opac, cols, cam, bg):
    """Per pixel, loop over Gaussians in depth order: the 3DGS forward pass written plainly."""
    R, t = cam.R, cam.t
    pc = means @ R.T + t
    rot = quat_to_rotmat(quats)
    cov = rot @ torch.diag_embed(scales**2) @ rot.transpose(1, 2)
    order = torch.argsort(pc[:, 2])
    img = torch.zeros(cam.height, cam.width, 3, dtype=means.dtype)
    acc = torch.zeros(cam.height, cam.width, dtype=means.dtype)
    dep = torch.zeros(cam.height, cam.width, dtype=means.dtype)
    for yy in range(cam.height):
        for xx in range(cam.width):
            T = 1.0
            c = torch.zeros(3, dtype=means.dtype)
            a_sum = 0.0
            d_sum = 0.0
            for i in order.tolist():
                x, y, z = pc[i]
                J = torch.tensor(
                    [[cam.fx / z, 0, -cam.fx * x / z**2], [0, cam.fy / z, -cam.fy * y / z**2]], dtype=means.dtype
                )
                s2 = J @ (R @ cov[i] @ R.T) @ J.T + 0.3 * torch.eye(2, dtype=means.dtype)
                mu = torch.stack([cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy])
                d = torch.tensor([xx + 0.5, yy + 0.5], dtype=means.dtype) - mu
                power = -0.5 * d @ torch.linalg.inv(s2) @ d
                alpha = min(0.99, float(opac[i] * torch.exp(power)))
                if alpha < 1 / 255:
                    continue
                if T * (1 - alpha) < 1e-4:
                    break
                # depth: the ray meets the Gaussian's plane (normal = shortest axis)
                n = rot[i][:, int(torch.argmin(scales[i]))]
                n_c = R @ n
                ray = torch.tensor([(xx + 0.5 - cam.cx) / cam.fx, (yy + 0.5 - cam.cy) / cam.fy, 1.0], dtype=means.dtype)
                den = float(n_c @ ray)
                zp = float(z) if abs(den) < 0.2 * float(ray.norm()) else float(n_c @ pc[i]) / den
                c = c + T * alpha * cols[i]
                a_sum += T * alpha
                d_sum += T * alpha * zp
                T *= 1 - alpha
            img[yy, xx] = c + (1 - a_sum) * bg
            acc[yy, xx] = a_sum
            dep[yy, xx] = d_sum
    return img, acc, dep


def test_torch_rasterizer_matches_a_dense_reference():
    cam = _camera()
    g = _gaussians(8)
    bg = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    out = render(*g, cam, background=bg, max_radius=100)
    ref_rgb, ref_a, ref_d = _dense_reference(*g, cam, bg)
    assert out.n_pairs > 50
    assert torch.allclose(out.rgb, ref_rgb, atol=1e-10)
    assert torch.allclose(out.alpha, ref_a, atol=1e-10)
    assert torch.allclose(out.depth, ref_d, atol=1e-10)
    # normals: unit-length per Gaussian, so the composited normal is at most alpha long
    assert (out.normal.norm(dim=-1) <= out.alpha + 1e-9).all()


def test_torch_rasterizer_early_termination_and_order():
    cam = _camera(6, 4)
    # an opaque wall in front: nothing behind it shows
    means = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]], dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    scales = torch.tensor([[2.0, 2.0, 0.01], [2.0, 2.0, 0.01]], dtype=torch.float64)
    opac = torch.tensor([0.99, 0.99], dtype=torch.float64)
    cols = torch.tensor([[1.0, 0, 0], [0, 1.0, 0]], dtype=torch.float64)
    a = render(means, quats, scales, opac, cols, cam)
    b = render(means.flip(0), quats, scales, opac.flip(0), cols.flip(0), cam)
    assert torch.allclose(a.rgb, b.rgb)  # order of the inputs does not matter, depth does
    assert (a.rgb[..., 0] > 0.97).all() and (a.rgb[..., 1] < 0.025).all()
    # expected depth: the front wall's z, plus the sliver of the one behind it seen through
    assert torch.allclose(a.depth / a.alpha, torch.full_like(a.depth, 1.0), atol=0.05)


def test_torch_rasterizer_gradients_pass_gradcheck():
    cam = _camera(8, 6)
    means, quats, scales, opac, cols = _gaussians(4, seed=3)

    def f(m, s, o, c, q):
        out = render(m, q, s, o, c, cam, max_radius=100)
        return out.rgb.sum() * 0.3 + (out.rgb**2).sum() + out.depth.sum() * 0.1 + out.alpha.sum()

    args = [x.clone().requires_grad_(True) for x in (means, scales, opac, cols, quats)]
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_render_empty_and_behind_camera():
    cam = _camera()
    means = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64, requires_grad=True)
    out = render(
        means,
        torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
        torch.full((1, 3), 0.1, dtype=torch.float64),
        torch.tensor([0.9], dtype=torch.float64),
        torch.ones(1, 3, dtype=torch.float64),
        cam,
    )
    assert out.n_pairs == 0 and float(out.alpha.sum()) == 0.0 and out.radii[0] == 0
    with pytest.raises(ValueError, match="backend"):
        render(means, torch.zeros(1, 4), torch.ones(1, 3), torch.ones(1), torch.ones(1, 3), cam, backend="nope")


# ------------------------------------------------------------------------------------- model


def _plane_model(n_planar=200, n_free=100, seed=0):
    rng = np.random.default_rng(seed)
    basis = np.array([[[0.0, 0, 0], [1.0, 0, 0], [0.0, 1.0, 0]], [[0.0, 0, 0], [0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    basis[1] += [2.0, 0, 0]  # plane x = 2
    p0 = np.c_[rng.uniform(-1, 2, n_planar // 2), rng.uniform(-1, 2, n_planar // 2), np.zeros(n_planar // 2)]
    p1 = np.c_[np.full(n_planar // 2, 2.0), rng.uniform(-1, 2, n_planar // 2), rng.uniform(0, 2, n_planar // 2)]
    free = rng.uniform(0, 2, (n_free, 3))
    xyz = np.vstack([p0, p1, free])
    pid = np.r_[np.zeros(n_planar // 2, int), np.ones(n_planar // 2, int), -np.ones(n_free, int)]
    return GaussianModel(
        xyz,
        rng.uniform(0, 1, (len(xyz), 3)),
        pid,
        basis,
        np.full(len(xyz), 0.05),
        normals=np.array([[0, 0, 1.0], [1.0, 0, 0]]),
    )


def _plane_distance(model):
    eq = model.plane_equations()
    m = model.means().detach().double().numpy()
    pid = model.plane_id.numpy()
    on = pid >= 0
    return np.abs((m[on] * eq[pid[on], :3]).sum(1) + eq[pid[on], 3])


def test_affine_weights_reproduce_points_outside_the_triangle():
    F = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]]).expand(3, 3, 3)
    p = torch.tensor([[3.0, -2.0, 0.0], [0.2, 0.3, 0.0], [0.5, 0.5, 0.7]])  # last one off the plane
    w = affine_weights(p, F)
    rec = w[:, :1] * F[:, 0] + w[:, 1:] * F[:, 1] + (1 - w.sum(1, keepdim=True)) * F[:, 2]
    assert torch.allclose(rec[:2], p[:2], atol=1e-6)
    assert torch.allclose(rec[2], torch.tensor([0.5, 0.5, 0.0]), atol=1e-6)  # its projection


def test_planar_gaussians_stay_on_their_planes_through_optimiser_steps():
    model = _plane_model()
    assert _plane_distance(model).max() <= 1e-6
    opt = torch.optim.Adam([{"params": [p], "lr": 0.05} for p in model.parameters()])
    target = torch.randn(len(model), 3)
    for _ in range(30):  # pull every centre somewhere off its plane, move the basis points too
        loss = ((model.means() - target) ** 2).sum() + (model.basis**2).sum() * 0.1
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert _plane_distance(model).max() <= 1e-6
    assert float((model.basis.detach() - torch.tensor(model.plane_equations()[:, :3]).float()[:, None]).abs().sum()) > 0
    free = ~model.planar_mask
    assert torch.allclose(model.means()[free], model.xyz[free])


def test_densification_keeps_planar_children_planar_and_carries_adam_state():
    model = _plane_model()
    opt = torch.optim.Adam(
        [
            {"params": [getattr(model, n)], "lr": 1e-3, "name": n}
            for n in ("xyz", "w", "basis", "log_scales", "quats", "opacity_logits", "f_dc")
        ]
    )
    loss = model.means().sum() + model.opacities().sum() + model.scales().sum() + model.quats.sum() + model.f_dc.sum()
    loss.backward()
    opt.step()
    st = Strategy(schedule=Schedule(100, 1, 50, 1, 1000, 1, 200, 1), dgr=False, extent=1.0, percent_dense=0.06)
    st.reset_stats(len(model), "cpu")
    st.stats["grad2d"][:] = 1.0  # everyone densifies
    st.stats["count"][:] = 1
    with torch.no_grad():
        model.log_scales.data[::2] = math.log(0.2)  # half of them large: split; the others cloned
    n0, p0 = len(model), model.n_planar
    st._densify(model, opt, 1)
    assert len(model) == 2 * n0  # clones add n/2; splits replace n/2 parents by n children
    assert model.n_planar == 2 * p0
    assert _plane_distance(model).max() <= 1e-6
    # optimiser points at the new tensors, with moments for kept rows and zeros for new ones
    for g in opt.param_groups:
        p = g["params"][0]
        assert p is getattr(model, g["name"])
        if g["name"] != "basis":
            assert opt.state[p]["exp_avg"].shape == p.shape
    opt.step()  # and can step


def test_carry_optimizer_state_keeps_rows():
    model = _plane_model(20, 10)
    opt = torch.optim.Adam([{"params": [model.xyz], "lr": 1e-2, "name": "xyz"}])
    model.xyz.sum().backward()
    opt.step()
    before = opt.state[model.xyz]["exp_avg"].clone()
    keep = torch.zeros(len(model), dtype=torch.bool)
    keep[::3] = True
    src = model.edit(keep)
    carry_optimizer_state(opt, model, src)
    assert torch.equal(opt.state[model.xyz]["exp_avg"], before[keep])


def test_dgr_converts_mislabelled_gaussians_and_leaves_true_planar_ones():
    g = torch.Generator().manual_seed(0)
    n_planar, n_free = 400, 400
    planar = torch.cat([torch.ones(n_planar, dtype=torch.bool), torch.zeros(n_free, dtype=torch.bool)])
    avg = torch.cat([0.01 * torch.rand(n_planar, generator=g), 0.05 * torch.rand(n_free, generator=g)])
    wrong = torch.arange(0, 10)  # ten "planar" Gaussians that really belong to an object: large gradients
    avg[wrong] = 1.0
    sel = dgr_select(avg, planar)
    assert set(torch.nonzero(sel).flatten().tolist()) == set(wrong.tolist())
    # when planar gradients are all small, nothing is converted
    avg2 = avg.clone()
    avg2[wrong] = 0.005
    assert not dgr_select(avg2, planar).any()


def test_dgr_end_to_end_on_a_mislabelled_object():
    """Planar Gaussians forced onto z = 0 that must reach an object at z = 0.5: DGR frees them."""
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-1, 1, 300), rng.uniform(-1, 1, 300), np.zeros(300)]
    obj = np.c_[rng.uniform(-0.2, 0.2, 30), rng.uniform(-0.2, 0.2, 30), np.zeros(30)]  # mislabelled
    xyz = np.vstack([floor, obj, rng.uniform(-1, 1, (100, 3))])
    pid = np.r_[np.zeros(330, int), -np.ones(100, int)]
    model = GaussianModel(
        xyz, np.full((430, 3), 0.5), pid, np.array([[[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]]]), np.full(430, 0.05)
    )
    free_target = xyz[330:] + rng.normal(0, 0.05, (100, 3))  # free Gaussians near where they belong
    target = torch.as_tensor(np.vstack([floor, obj + [0, 0, 0.5], free_target]), dtype=torch.float32)
    # DGR phases of 25 iterations before the (idle: no screen gradients) densification steps at 100..250
    sch = Schedule(300, 100, 250, 50, 10000, 25, 1000, 1)
    st = Strategy(schedule=sch, extent=1.0)
    opt = torch.optim.Adam([{"params": [getattr(model, n)], "lr": 1e-3, "name": n} for n in ("w", "xyz")])

    class _Out:
        radii = torch.ones(430)
        means2d = type("M", (), {"grad": None})()

    for step in range(300):
        means = model.means()
        means.retain_grad()
        loss = ((means - target) ** 2).sum(1).sum()
        opt.zero_grad()
        loss.backward()
        st.after_backward(model, opt, step, _Out(), means, _camera())
        opt.step()
    freed = ~model.planar_mask
    assert freed[300:330].float().mean() > 0.8  # most mislabelled ones freed
    assert freed[:300].float().mean() < 0.05  # true floor Gaussians stay planar


def test_schedule_scaling_and_phases():
    s = Schedule().scaled(3000)
    assert (s.densify_from, s.densify_until, s.densify_every, s.dgr_late_at) == (50, 1500, 10, 2000)
    p = Schedule()
    # the 50 iterations up to each densification step (451..500 before the step at 500)
    assert p.dgr_active(451) and not p.dgr_active(450) and p.dgr_active(500) and not p.dgr_active(501)
    assert p.dgr_active(20_050) and not p.dgr_active(25_000)


# ------------------------------------------------------------------------------------- fit


def test_fit_smoke_on_the_tiny_scene(tmp_path):
    pytest.importorskip("open3d")
    pytest.importorskip("igraph")
    from gsplane_cli.gsplane_train_cmd import main

    out = tmp_path / "fit"
    assert main(["fit", str(TINY), "-o", str(out), "--preset", "smoke", "-q"]) == 0
    rep = json.loads((out / "fit.json").read_text())
    for f in ("mesh.ply", "mesh_refined.ply", "planes.json", "gaussians.ply", "checkpoint.pt", "priors/planes.json"):
        assert (out / f).exists(), f
    assert rep["planar_gaussians"] > 0 and rep["mesh"]["faces"] > 1000
    assert math.isfinite(rep["test"]["psnr"])
    from gsplane_train.export import read_gaussians_ply
    from planemesh.planes import read_planes

    g = read_gaussians_ply(out / "gaussians.ply")
    assert len(g["x"]) == rep["gaussians"] and {"f_dc_0", "opacity", "scale_2", "rot_3"} <= set(g)
    planes = read_planes(out / "planes.json")
    assert len(planes) == rep["planes"]
    # the exported member points (planar Gaussian centres) lie on the exported planes
    for p in planes:
        if p.points is not None:
            assert np.abs(p.points @ p.normal + p.offset).max() < 1e-5
    # resume: a longer run continues from the checkpoint's step
    assert (
        main(
            [
                "fit",
                str(TINY),
                "-o",
                str(out),
                "--preset",
                "smoke",
                "--iterations",
                "16",
                "--resume",
                "-q",
                "--no-refine",
            ]
        )
        == 0
    )
    rep2 = json.loads((out / "fit.json").read_text())
    assert rep2["history"][-1]["step"] == 16


def test_a_fit_that_fails_after_training_keeps_its_checkpoint(tmp_path, monkeypatch):
    pytest.importorskip("open3d")
    pytest.importorskip("igraph")
    import gsplane_train.fit as fit_mod
    from gsplane_train.config import PRESETS
    from gsplane_train.data import load_dataset

    def broken(trainer):
        raise RuntimeError("extraction failed")

    monkeypatch.setattr(fit_mod, "extract_mesh", broken)
    out = tmp_path / "fit"
    with pytest.raises(RuntimeError, match="extraction failed"):
        fit_mod.fit(load_dataset(TINY), out, config=PRESETS["smoke"])
    # the results are gone, what --resume needs stays
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt", "priors"]


def test_tsdf_volume_extracts_a_mesh():
    """The open3d volume used by the exporter extracts vertices from rendered depth (DESIGN.md's warning)."""
    o3d = pytest.importorskip("open3d")
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        2.0, 64, 0.1, o3d.pipelines.integration.TSDFVolumeColorType.RGB8, np.array([[-1.0], [-1.0], [0.0]])
    )
    depth = np.full((48, 64), 1.0, dtype=np.float32)
    color = np.full((48, 64, 3), 128, dtype=np.uint8)
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(color),
        o3d.geometry.Image(depth),
        depth_scale=1.0,
        depth_trunc=5.0,
        convert_rgb_to_intensity=False,
    )
    intr = o3d.camera.PinholeCameraIntrinsic(64, 48, 40.0, 40.0, 31.5, 23.5)
    vol.integrate(rgbd, intr, np.eye(4))
    mesh = vol.extract_triangle_mesh()
    v = np.asarray(mesh.vertices)
    assert len(v) > 100 and np.allclose(v[:, 2], 1.0, atol=0.05)


def test_fit_bad_input(tmp_path, capsys):
    from gsplane_cli.gsplane_train_cmd import main

    assert main(["fit", str(tmp_path / "none"), "-o", str(tmp_path / "o"), "--preset", "smoke", "-q"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["fit", str(TINY), "-o", str(TINY), "--preset", "smoke", "-q"]) == 2
    assert "refusing to write into the dataset folder" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main(["fit", str(TINY), "-o", str(tmp_path / "o"), "--preset", "paper", "-q"]) == 2
        assert "needs a CUDA GPU" in capsys.readouterr().err


@pytest.mark.cuda
def test_gsplat_backend_matches_torch():  # pragma: no cover - needs CUDA
    if not torch.cuda.is_available():
        pytest.skip("no CUDA")
    pytest.importorskip("gsplat")
    cam = _camera(64, 48, dtype=torch.float32)
    cam = RenderCamera(cam.R.cuda(), cam.t.cuda(), cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    g = [x.float().cuda() for x in _gaussians(50)]
    a = render(*g, cam, backend="torch")
    b = render(*g, cam, backend="gsplat")
    assert (a.rgb - b.rgb).abs().mean() < 0.01


def test_split_children_of_flat_gaussians_sample_inside_the_parent():
    # a float32 covariance with one axis a hair above zero is not positive definite to Cholesky (a real fit
    # on photos stopped there); the split samples through the eigen-decomposition instead
    torch.manual_seed(0)
    model = _plane_model()
    st = Strategy(schedule=Schedule(100, 1, 50, 1, 1000, 1, 200, 1), dgr=False, extent=1.0, percent_dense=0.06)
    with torch.no_grad():
        model.log_scales.data[:] = torch.tensor([math.log(3.0), math.log(2.0), math.log(1e-9)])
        model.quats.data[:] = torch.randn_like(model.quats.data)
    cov = model.covariances().detach()
    assert (torch.linalg.cholesky_ex(cov + 1e-10 * torch.eye(3))[1] > 0).any()  # the case that failed
    split = torch.ones(len(model), dtype=torch.bool)
    kids = st._children(model, torch.zeros_like(split), split)["params"]
    d = kids["xyz"] - model.means().detach().repeat(2, 1)
    # each child within 6 sigma of its parent, measured in the parent's own axes
    lam, vec = torch.linalg.eigh(cov.double())
    local = torch.einsum("nij,cni->cnj", vec, d.double().reshape(2, -1, 3))  # (copies, n, axes)
    assert torch.isfinite(d).all()
    # (float32 leaves about sqrt(eps) x the largest scale along the flat axis: 1e-3 of it)
    assert (local.abs() <= 6 * lam.clamp_min(0).sqrt()[None] + 1e-3 * 3.0).all()


def test_background_is_the_training_images_mean_colour_and_evaluation_reports_coverage():
    from dataclasses import replace

    from gsplane_train.config import PRESETS
    from gsplane_train.data import load_dataset
    from gsplane_train.train import Trainer, init_model

    ds = load_dataset(TINY)
    cfg = PRESETS["smoke"]
    tr = Trainer(ds, init_model(ds, None, None, planar=False), cfg)
    mean = torch.stack([tr.views[k].image.reshape(-1, 3).mean(0) for k in tr.train_ids]).mean(0)
    assert torch.allclose(tr.background, mean) and tr.test_ids
    # nothing drawn (every Gaussian below 1/255): each pixel is the background
    with torch.no_grad():
        tr.model.opacity_logits.fill_(-20.0)
    out, _ = tr.render_view(tr.test_ids[0])
    assert torch.allclose(out.rgb, mean.expand_as(out.rgb))
    rep = tr.evaluate()
    assert rep["coverage"] == 0.0 and math.isnan(rep["psnr_covered"]) and math.isfinite(rep["psnr"])
    with torch.no_grad():
        tr.model.opacity_logits.fill_(10.0)  # opaque: most pixels covered, the covered PSNR defined
    rep = tr.evaluate()
    assert rep["coverage"] > 0.5 and math.isfinite(rep["psnr_covered"])
    black = Trainer(ds, init_model(ds, None, None, planar=False), replace(cfg, background="black"))
    assert float(black.background.abs().sum()) == 0.0
    with pytest.raises(ValueError, match="background"):
        Trainer(ds, init_model(ds, None, None, planar=False), replace(cfg, background="grey"))
