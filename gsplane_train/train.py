"""Training of planar-constrained Gaussian splatting: loss, optimiser, schedule, evaluation, checkpoints.

Loss: (1 - λ) L1 + λ D-SSIM (λ = 0.2, as 3DGS), plus ``depth_weight`` × L1 of the expected
depth where the dataset has depth maps (0 turns it off).  Held-out views: every ``test_every``-th
view (the usual 1-in-8 split), never trained on, scored by PSNR and SSIM.

Options and presets: :mod:`gsplane_train.config`.
"""

from __future__ import annotations

import logging
import math
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from planemesh.progress import progress_bar

from .config import BASES, TrainConfig
from .data import Dataset
from .model import GaussianModel
from .render import RenderCamera, render
from .strategy import Strategy
from .surfels import distortion_map, normal_consistency, render_surfels

__all__ = ["Trainer", "ssim", "psnr", "init_model", "read_checkpoint"]

log = logging.getLogger(__name__)


def _gauss_window(size=11, sigma=1.5, channels=3, dtype=torch.float32):
    g = torch.exp(-((torch.arange(size, dtype=dtype) - size // 2) ** 2) / (2 * sigma**2))
    g = g / g.sum()
    w = (g[:, None] * g[None, :])[None, None]
    return w.expand(channels, 1, size, size).contiguous()


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """SSIM (Wang et al. 2004; 11x11 Gaussian window, σ = 1.5) of ``[H, W, 3]`` images in [0, 1]."""
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]
    w = _gauss_window(channels=x.shape[1], dtype=x.dtype).to(x.device)
    pad = w.shape[-1] // 2

    def blur(t):
        return F.conv2d(t, w, padding=pad, groups=x.shape[1])

    mx, my = blur(x), blur(y)
    sxx = blur(x * x) - mx * mx
    syy = blur(y * y) - my * my
    sxy = blur(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return s.mean()


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(((a - b) ** 2).mean())
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def init_model(
    ds: Dataset,
    point_labels: np.ndarray | None,
    planes,
    *,
    planar: bool = True,
    seed: int = 0,
    basis_kind: str = "3dgs",
) -> GaussianModel:
    """Gaussians on the dataset's points; points labelled with a plane become planar (projected onto it).
    ``basis_kind="2dgs"``: surfels, the free ones facing along their 8 nearest points' normal (the smallest axis of
    their covariance), the planar ones in their plane."""
    from scipy.spatial import cKDTree

    pts = np.asarray(ds.points, dtype=np.float64)
    k = min(4, len(pts))
    tree = cKDTree(pts)
    d, _ = tree.query(pts, k=k)
    scale = (
        np.sqrt(np.mean(np.asarray(d).reshape(len(pts), -1)[:, 1:] ** 2, axis=1)) if k > 1 else np.full(len(pts), 0.01)
    )
    scale = np.clip(scale, 1e-3, np.percentile(scale, 95) if len(scale) > 20 else 1.0)
    pid = np.full(len(pts), -1, dtype=np.int64)
    basis = np.zeros((0, 3, 3))
    normals = np.zeros((0, 3))
    if planar and point_labels is not None and planes is not None and len(planes):
        ids = [p.id for p in planes]
        pos = {pl: i for i, pl in enumerate(ids)}
        lab = np.asarray(point_labels)
        pid = np.array([pos.get(int(v), -1) for v in lab], dtype=np.int64)
        basis = np.stack([_basis_of(p) for p in planes])
        normals = np.stack([p.normal for p in planes])
        on = pid >= 0
        n = normals[pid[on]]
        d_off = np.array([p.offset for p in planes])[pid[on]]
        pts = pts.copy()
        pts[on] -= ((pts[on] * n).sum(1) + d_off)[:, None] * n  # project onto the plane (the paper)
    colors = np.asarray(ds.colors, dtype=np.float64) / 255.0
    torch.manual_seed(seed)
    surfel = basis_kind == "2dgs"
    return GaussianModel(
        pts, colors, pid, basis if len(basis) else np.zeros((1, 3, 3)), scale, normals=normals if len(normals) else None,
        surfel=surfel, point_normals=_point_normals(tree, pts) if surfel else None,
    )  # fmt: skip


def _point_normals(tree, pts: np.ndarray, k: int = 8) -> np.ndarray:
    """Each point's normal: the least-variance direction of its ``k`` nearest points (+z with fewer points)."""
    if len(pts) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    _, idx = tree.query(pts, k=min(k, len(pts)))
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vec[:, :, 0]


def _basis_of(plane) -> np.ndarray:
    if plane.basis is not None:
        return np.asarray(plane.basis, dtype=np.float64)
    n = np.asarray(plane.normal)
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    o = -plane.offset * n
    return np.stack([o, o + a, o + b])


@dataclass
class _ViewData:
    camera: RenderCamera
    image: torch.Tensor  # [H, W, 3]
    depth: torch.Tensor | None  # [H, W], 0 = unknown


class Trainer:
    """Owns the model, optimiser, strategy and data of one training run."""

    def __init__(self, ds: Dataset, model: GaussianModel, config: TrainConfig):
        self.cfg = config
        self.ds = ds
        if config.basis not in BASES:
            raise ValueError(f"basis: expected one of {', '.join(BASES)}, got {config.basis!r}")
        if model.surfel != (config.basis == "2dgs"):
            raise ValueError(
                f"basis: the model holds {'surfels' if model.surfel else '3D Gaussians'} and the configuration asks "
                f"for {config.basis} (init_model(..., basis_kind=config.basis))"
            )
        self.device = torch.device(config.device)
        random.seed(config.seed)
        torch.manual_seed(config.seed)
        self.model = model.to(self.device)
        n = len(ds)
        test = set(range(0, n, config.test_every)) if config.test_every and n >= 4 else set()
        self.test_ids = sorted(test)
        self.train_ids = [k for k in range(n) if k not in test]
        self.views = [self._load(k) for k in range(n)]
        self.background = self._background()
        centres = np.array([v.centre for v in ds.views])
        self.extent = float(1.1 * max(np.linalg.norm(centres - centres.mean(0), axis=1).max(), 1e-2))
        if len(ds.views) == 1:
            self.extent = float(np.linalg.norm(ds.points - ds.points.mean(0), axis=1).max())
        self.strategy = Strategy(
            schedule=config.schedule, grad_threshold=config.grad_threshold, max_gaussians=config.max_gaussians,
            dgr=config.dgr and config.planar, extent=self.extent,
        )  # fmt: skip
        self.optimizer = self._optimizer()
        self.step = 0
        self.history: list[dict] = []
        self.train_seconds = 0.0  # training time of every run that led here (kept across --resume)

    def _load(self, k: int) -> _ViewData:
        v = self.ds.views[k]
        scale = 1.0
        if self.cfg.max_width and v.camera.width > self.cfg.max_width:
            scale = self.cfg.max_width / v.camera.width
        cam = RenderCamera.from_view(v, scale=scale)
        img = torch.as_tensor(self.ds.image(k), dtype=torch.float32) / 255.0
        depth = self.ds.depth(k)
        if scale != 1.0:
            img = F.interpolate(img.permute(2, 0, 1)[None], size=(cam.height, cam.width), mode="area")[0].permute(
                1, 2, 0
            )
            if depth is not None:
                d = torch.as_tensor(depth, dtype=torch.float32)[None, None]
                depth = F.interpolate(d, size=(cam.height, cam.width), mode="nearest")[0, 0].numpy()
        d = None if depth is None else torch.as_tensor(depth, dtype=torch.float32)
        cam = RenderCamera(
            cam.R.to(self.device), cam.t.to(self.device), cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height
        )
        return _ViewData(cam, img.to(self.device), None if d is None else d.to(self.device))

    def _background(self) -> torch.Tensor:
        name = self.cfg.background
        if name == "black":
            return torch.zeros(3, device=self.device)
        if name == "white":
            return torch.ones(3, device=self.device)
        if name == "mean":
            ids = self.train_ids or range(len(self.views))
            return torch.stack([self.views[k].image.reshape(-1, 3).mean(0) for k in ids]).mean(0)
        raise ValueError(f"background: expected 'mean', 'black' or 'white', got {name!r}")

    def _optimizer(self) -> torch.optim.Adam:
        m, c = self.model, self.cfg
        lr_pos = c.lr_xyz * self.extent
        span = 1.0
        if len(m.basis):
            F_ = m.basis.detach()
            span = float(torch.stack([(F_[:, 0] - F_[:, 2]).norm(dim=1), (F_[:, 1] - F_[:, 2]).norm(dim=1)]).mean())
        groups = [
            {"params": [m.xyz], "lr": lr_pos, "name": "xyz"},
            {"params": [m.w], "lr": lr_pos / max(span, 1e-6), "name": "w"},
            {"params": [m.basis], "lr": lr_pos * c.lr_basis, "name": "basis"},
            {"params": [m.log_scales], "lr": c.lr_scale, "name": "log_scales"},
            {"params": [m.quats], "lr": c.lr_quat, "name": "quats"},
            {"params": [m.opacity_logits], "lr": c.lr_opacity, "name": "opacity_logits"},
            {"params": [m.f_dc], "lr": c.lr_color, "name": "f_dc"},
        ]
        opt = torch.optim.Adam(groups, lr=0.0, eps=1e-15)
        for g in opt.param_groups:
            g["initial_lr"] = g["lr"]
        return opt

    def _lr_decay(self) -> None:
        t = min(1.0, self.step / max(1, self.cfg.iterations))
        f = math.exp(t * math.log(0.01))  # exponential decay to 1% (3DGS: 1.6e-4 -> 1.6e-6)
        for g in self.optimizer.param_groups:
            if g["name"] in ("xyz", "w", "basis"):
                g["lr"] = g["initial_lr"] * f

    def render_view(self, k: int):
        m = self.model
        v = self.views[k]
        means = m.means()
        if self.cfg.basis == "2dgs":
            out = render_surfels(
                means, m.world_quats(), m.scales(), m.opacities(), m.colors(), v.camera,
                background=self.background, backend=self.cfg.backend, distortion_near=0.1 * self.extent,
            )  # fmt: skip
        else:
            out = render(
                means, m.quats, m.scales(), m.opacities(), m.colors(), v.camera,
                background=self.background, backend=self.cfg.backend,
            )  # fmt: skip
        return out, means

    def surface_depth(self, out) -> torch.Tensor:
        """The depth a mesh is fused from (normalised; 0 where nothing is drawn): surfels' median depth (where
        the surface is: 2DGS), 3D Gaussians' expected depth."""
        if out.median_depth is not None:
            return out.median_depth
        return torch.where(out.alpha > 0, out.depth / out.alpha.clamp_min(1e-6), torch.zeros_like(out.depth))

    def loss(self, k: int):
        out, means = self.render_view(k)
        v = self.views[k]
        if out.means2d.requires_grad:
            out.means2d.retain_grad()
        if means.requires_grad:
            means.retain_grad()
        l1 = (out.rgb - v.image).abs().mean()
        loss = (1 - self.cfg.lambda_dssim) * l1 + self.cfg.lambda_dssim * (1 - ssim(out.rgb, v.image))
        if self.cfg.depth_weight > 0 and v.depth is not None:
            ok = (v.depth > 0) & (out.alpha > 0.5)
            if ok.any():
                d = out.depth[ok] / out.alpha[ok]
                loss = loss + self.cfg.depth_weight * (d - v.depth[ok]).abs().mean()
        if self.cfg.basis == "2dgs":  # the surfels' geometric losses, on their published schedule
            c, t = self.cfg, self.step / max(1, self.cfg.iterations)
            if c.lambda_dist > 0 and t >= c.dist_from:
                loss = loss + c.lambda_dist * distortion_map(out)
            if c.lambda_normal > 0 and t >= c.normal_from:
                loss = loss + c.lambda_normal * normal_consistency(out, v.camera)
        return loss, out, means

    def train(self, *, progress: bool = False, checkpoint: Path | None = None) -> None:
        """Run until ``config.iterations`` (from the current step: resumable)."""
        bar = progress_bar(enabled=progress, total=self.cfg.iterations - self.step, desc="training", unit="it")
        started = time.perf_counter() - self.train_seconds
        order: list[int] = []
        rng = random.Random(self.cfg.seed + self.step)
        try:
            while self.step < self.cfg.iterations:
                if not order:
                    order = list(self.train_ids)
                    rng.shuffle(order)
                k = order.pop()
                self._lr_decay()
                loss, out, means = self.loss(k)
                loss.backward()
                self.strategy.after_backward(self.model, self.optimizer, self.step, out, means, self.views[k].camera)
                self.optimizer.step()
                self.optimizer.zero_grad(set_to_none=True)
                self._normalise_quats()
                self.step += 1
                self.train_seconds = time.perf_counter() - started
                if self.step % 50 == 0 or self.step == self.cfg.iterations:
                    self.history.append(
                        {
                            "step": self.step,
                            "loss": float(loss.detach()),
                            "gaussians": len(self.model),
                            "planar": self.model.n_planar,
                        }
                    )
                if checkpoint and self.cfg.checkpoint_every and self.step % self.cfg.checkpoint_every == 0:
                    self.save(checkpoint)
                bar.update()
        finally:
            bar.close()
        if checkpoint:
            self.save(checkpoint)

    def _normalise_quats(self) -> None:
        with torch.no_grad():
            q = self.model.quats
            q.data = q.data / q.data.norm(dim=1, keepdim=True).clamp_min(1e-12)

    @torch.no_grad()
    def evaluate(self, ids=None) -> dict:
        """Mean PSNR and SSIM over ``ids`` (default: the held-out views; the training views if none),
        and ``coverage``, the mean fraction of pixels the Gaussians cover (alpha >= 0.5), with
        ``psnr_covered``, the PSNR over those pixels only: a held-out view at the end of a capture
        sees parts of the scene that no training view saw, and the two numbers tell that apart from
        a bad fit."""
        ids = list(ids if ids is not None else (self.test_ids or self.train_ids))
        ps, ss, cov, pc = [], [], [], []
        for k in ids:
            out, _ = self.render_view(k)
            rgb, gt = out.rgb.clamp(0, 1), self.views[k].image
            ps.append(psnr(rgb, gt))
            ss.append(float(ssim(rgb, gt)))
            covered = out.alpha >= 0.5
            cov.append(float(covered.float().mean()))
            if covered.any():
                pc.append(psnr(rgb[covered], gt[covered]))
        return {
            "views": len(ids),
            "psnr": float(np.mean(ps)) if ps else float("nan"),
            "ssim": float(np.mean(ss)) if ss else float("nan"),
            "coverage": float(np.mean(cov)) if cov else float("nan"),
            "psnr_covered": float(np.mean(pc)) if pc else float("nan"),
        }

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: Path) -> None:
        from planemesh.io import atomic_write

        state = {
            "step": self.step,
            "config": asdict(self.cfg),
            "model": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "strategy_stats": {k: v for k, v in self.strategy.stats.items() if not torch.is_tensor(v)},
            "history": self.history,
            "train_seconds": float(self.train_seconds),
        }
        atomic_write(path, lambda fh: torch.save(state, fh))

    def load(self, path: Path) -> None:
        """Resume from a checkpoint written by :meth:`save` (:func:`read_checkpoint`, then :meth:`restore`)."""
        self.restore(read_checkpoint(path), where=path)

    def restore(self, state: dict, *, where="checkpoint") -> None:
        """Take over a checkpoint's model, optimiser moments and step; one from another model or
        dataset raises :class:`~gsplane_train.errors.CheckpointError`."""
        from .errors import CheckpointError

        try:
            self._restore(state)
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as exc:
            if isinstance(exc, CheckpointError):
                raise CheckpointError(f"{where}: cannot resume from it: {exc}") from None
            raise CheckpointError(f"{where}: cannot resume from it ({type(exc).__name__}: {str(exc)[:200]})") from None

    def _restore(self, state: dict) -> None:
        from .errors import CheckpointError

        if not isinstance(state, dict) or not isinstance(state.get("model"), dict):
            raise CheckpointError("not a gsplane-train checkpoint (no model state)")
        basis = (state.get("config") or {}).get("basis", "3dgs") if isinstance(state.get("config"), dict) else "3dgs"
        if basis != self.cfg.basis:
            raise CheckpointError(f"config.basis: the checkpoint trained {basis}, this run asks for {self.cfg.basis}")
        sd = state["model"]
        m = self.model
        names = ("xyz", "w", "log_scales", "quats", "opacity_logits", "f_dc", "basis")
        for name in (*names, "plane_id"):
            if not torch.is_tensor(sd.get(name)):
                raise CheckpointError(f"model.{name}: missing")
        n = len(sd["xyz"])
        if any(len(sd[k]) != n for k in names[:-1] + ("plane_id",)) or sd["basis"].shape[1:] != m.basis.shape[1:]:
            raise CheckpointError("model tensors of inconsistent shapes")
        if len(sd["basis"]) != len(m.basis):
            raise CheckpointError(f"{len(sd['basis'])} planes in the checkpoint, {len(m.basis)} in this run's priors")
        pid = sd["plane_id"]
        if n and (pid.dtype.is_floating_point or int(pid.max()) >= len(m.basis) or int(pid.min()) < -1):
            raise CheckpointError("model.plane_id: plane indices out of range")
        step = state.get("step")
        if not isinstance(step, int) or step < 0:
            raise CheckpointError(f"step: expected a non-negative integer, got {step!r}")
        with torch.no_grad():
            for name in names:
                t = sd[name]
                if not torch.isfinite(t).all():
                    raise CheckpointError(f"model.{name}: non-finite values")
                setattr(m, name, torch.nn.Parameter(t.to(self.device, dtype=torch.float32)))
            m.plane_id = pid.to(self.device, dtype=torch.long)
        self.optimizer = self._optimizer()
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = step
        self.history = list(state.get("history", []))
        secs = state.get("train_seconds", 0.0)
        self.train_seconds = (
            float(secs) if isinstance(secs, (int, float)) and math.isfinite(secs) and secs >= 0 else 0.0
        )
        self.strategy.stats = dict(state.get("strategy_stats", {}))
        self.strategy.reset_stats(len(m), self.device)


def read_checkpoint(path: Path) -> dict:
    """The state a checkpoint holds, loaded with ``weights_only=True`` (tensors, numbers, strings, lists
    and dicts only, so a crafted file cannot run code); a corrupt or foreign file raises
    :class:`~gsplane_train.errors.CheckpointError`."""
    import pickle

    from .errors import CheckpointError

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint (not a regular file)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError, OSError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a checkpoint of gsplane-train fit ({first[:160]})") from None
    if not isinstance(state, dict) or not isinstance(state.get("model"), dict) or "optimizer" not in state:
        raise CheckpointError(f"{path}: not a checkpoint of gsplane-train fit (no model and optimiser state)")
    return state
