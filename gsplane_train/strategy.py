"""Densification (3DGS's clone / split / prune / opacity reset) and the Dynamic Gaussian Re-classifier.

A strategy is a dataclass with documented defaults and hooks the trainer calls around
``backward()`` (the shape of gsplat's strategies): ``after_backward(model, optimizer, step,
out, means)`` accumulates statistics and edits the model on schedule.

Densification keeps planar children planar: a clone keeps its parent's weights; a split samples
positions from the parent's Gaussian, projects them onto the parent's plane and solves their
affine weights.  The opacity reset is done here (gsplat 1.5.3's DefaultStrategy never resets
opacity, an operator-precedence bug).

DGR (Sec. 3.2, Appendix B): during the ``dgr_window`` iterations before each densification step
and a ``dgr_late_window`` late in training, the norm of every Gaussian's centre gradient is
accumulated; at the end of the phase, planar Gaussians in the top ``dgr_top_planar`` (5%) by
average gradient whose average exceeds the mean of the top ``dgr_top_free`` (20%) of the free
Gaussians' averages are turned back into free ``xyz`` Gaussians.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import torch

from .config import Schedule
from .model import PARAMS, GaussianModel, affine_weights

__all__ = ["Strategy", "carry_optimizer_state", "dgr_select"]

log = logging.getLogger(__name__)


def carry_optimizer_state(optimizer: torch.optim.Optimizer, model: GaussianModel, src: torch.Tensor) -> None:
    """After ``model.edit``: point the optimiser at the new tensors, keeping Adam moments of kept rows."""
    for group in optimizer.param_groups:
        name = group["name"]
        if name not in PARAMS:
            continue
        old = group["params"][0]
        new = getattr(model, name)
        state = optimizer.state.pop(old, None)
        if state:
            for key in ("exp_avg", "exp_avg_sq"):
                if key in state:
                    v = state[key]
                    fresh = torch.zeros((len(src),) + v.shape[1:], dtype=v.dtype, device=v.device)
                    ok = src >= 0
                    fresh[ok] = v[src[ok]]
                    state[key] = fresh
            optimizer.state[new] = state
        group["params"] = [new]


def dgr_select(avg: torch.Tensor, planar: torch.Tensor, *, top_planar: float = 0.05, top_free: float = 0.2):
    """The DGR rule: bool ``[N]`` of planar Gaussians to turn free.

    Parameters
    ----------
    avg
        ``[N]`` average centre-gradient norm over the phase (NaN = never seen).
    planar
        ``[N]`` bool.
    top_planar
        fraction of planar Gaussians examined (highest gradients first).
    top_free
        fraction of free Gaussians whose mean gradient is the threshold.
    """
    out = torch.zeros_like(planar)
    seen = torch.isfinite(avg)
    p_idx = torch.nonzero(planar & seen).flatten()
    f_val = avg[~planar & seen]
    if len(p_idx) == 0 or len(f_val) == 0:
        return out
    k_free = max(1, math.ceil(top_free * len(f_val)))
    thr = torch.topk(f_val, k_free).values.mean()
    k_p = max(1, math.ceil(top_planar * len(p_idx)))
    top = p_idx[torch.topk(avg[p_idx], k_p).indices]
    out[top[avg[top] > thr]] = True
    return out


@dataclass
class Strategy:
    """Densification and DGR.

    Attributes
    ----------
    schedule
        when things happen.
    grad_threshold
        average screen-space gradient (NDC units, as 3DGS) that densifies.
    percent_dense
        Gaussians larger than this fraction of the scene extent are split, smaller cloned.
    prune_opacity
        Gaussians below this opacity are removed at each densification step.
    max_world_scale
        Gaussians larger than this fraction of the scene extent are removed after a reset.
    max_gaussians
        no densification beyond this count (CPU budgets).
    dgr
        run the Dynamic Gaussian Re-classifier.
    dgr_top_planar, dgr_top_free
        the DGR fractions (paper: 5% and 20%).
    extent
        scene extent (radius of the cameras' bounding sphere, times 1.1), set by the trainer.
    """

    schedule: Schedule = field(default_factory=Schedule)
    grad_threshold: float = 0.0002
    percent_dense: float = 0.01
    prune_opacity: float = 0.005
    max_world_scale: float = 0.1
    max_gaussians: int = 1_000_000
    dgr: bool = True
    dgr_top_planar: float = 0.05
    dgr_top_free: float = 0.2
    extent: float = 1.0
    stats: dict = field(default_factory=dict)

    def reset_stats(self, n: int, device) -> None:
        self.stats = {
            "grad2d": torch.zeros(n, device=device),
            "count": torch.zeros(n, device=device),
            "grad3d": torch.zeros(n, device=device),
            "count3d": torch.zeros(n, device=device),
            "converted": self.stats.get("converted", 0),
            "resets": self.stats.get("resets", 0),
        }

    def after_backward(self, model: GaussianModel, optimizer, step: int, out, means: torch.Tensor, camera) -> None:
        """Call after ``loss.backward()`` and before ``optimizer.step()``."""
        if not self.stats or len(self.stats["grad2d"]) != len(model):
            self.reset_stats(len(model), means.device)
        s = self.schedule
        visible = out.radii > 0
        if step <= s.densify_until and out.means2d.grad is not None:
            g = out.means2d.grad.detach().clone()
            g[:, 0] *= 0.5 * camera.width
            g[:, 1] *= 0.5 * camera.height
            self.stats["grad2d"][visible] += g[visible].norm(dim=1)
            self.stats["count"][visible] += 1
        if self.dgr and s.dgr_active(step) and means.grad is not None:
            self.stats["grad3d"][visible] += means.grad.detach()[visible].norm(dim=1)
            self.stats["count3d"][visible] += 1
        if self.dgr and s.dgr_ends(step) and model.n_planar:
            c = self.stats["count3d"]
            avg = torch.where(c > 0, self.stats["grad3d"] / c.clamp_min(1), torch.full_like(c, float("nan")))
            n = model.make_free(
                dgr_select(avg, model.planar_mask, top_planar=self.dgr_top_planar, top_free=self.dgr_top_free)
            )
            self.stats["converted"] += n
            self.stats["grad3d"].zero_()
            self.stats["count3d"].zero_()
            if n:
                log.info("step %d: DGR turned %d planar Gaussians free (%d planar left)", step, n, model.n_planar)
        if s.densify_now(step):
            self._densify(model, optimizer, step)
        if s.densify_from <= step <= s.densify_until and step % s.reset_every == 0 and step > 0:
            self._reset_opacity(model, optimizer)

    # ------------------------------------------------------------------
    def _densify(self, model: GaussianModel, optimizer, step: int) -> None:
        st = self.stats
        avg = st["grad2d"] / st["count"].clamp_min(1)
        big_grad = (avg >= self.grad_threshold) & (st["count"] > 0)
        room = self.max_gaussians - len(model)
        if room <= 0:
            big_grad[:] = False
        elif int(big_grad.sum()) > room:
            thr = torch.topk(avg[big_grad], room).values[-1]
            big_grad &= avg >= thr
        with torch.no_grad():
            size = model.scales().max(dim=1).values
            small = size <= self.percent_dense * self.extent
            clone = big_grad & small
            split = big_grad & ~small
            new = self._children(model, clone, split)
            prune = model.opacities() < self.prune_opacity
            if st.get("resets", 0) > 0:
                prune |= size > self.max_world_scale * self.extent
            keep = ~(prune | split)
            # never prune everything
            if not keep.any():
                keep = ~split
        src = model.edit(keep, new["params"], new["plane_id"])
        carry_optimizer_state(optimizer, model, src)
        self.reset_stats(len(model), model.xyz.device)
        log.debug(
            "step %d: +%d clone, +%d split, -%d pruned -> %d",
            step,
            int(clone.sum()),
            int(split.sum()),
            int((prune & ~split).sum()),
            len(model),
        )

    def _children(self, model: GaussianModel, clone: torch.Tensor, split: torch.Tensor) -> dict:
        means = model.means().detach()
        parts, pids = {k: [] for k in PARAMS}, []
        for mask, copies in ((clone, 1), (split, 2)):
            idx = torch.nonzero(mask).flatten().repeat(copies)
            if len(idx) == 0:
                continue
            pos = means[idx]
            log_s = model.log_scales.data[idx]
            if copies == 2:  # split: sample inside the parent, shrink by 1.6
                # a square root of the covariance by its eigen-decomposition: a flat Gaussian's float32
                # covariance can be a hair short of positive definite, where Cholesky fails
                lam, vec = torch.linalg.eigh(model.covariances().detach()[idx])
                z = torch.randn(len(idx), 3, 1)
                pos = pos + (vec @ (lam.clamp_min(0).sqrt()[..., None] * z))[..., 0]
                log_s = log_s - math.log(1.6)
            pid = model.plane_id[idx]
            w = model.w.data[idx].clone()
            planar = pid >= 0
            if planar.any() and copies == 2:
                w[planar] = affine_weights(pos[planar], model.basis.data[pid[planar]])
            parts["xyz"].append(pos)
            parts["w"].append(w)
            parts["log_scales"].append(log_s)
            parts["quats"].append(model.quats.data[idx])
            parts["opacity_logits"].append(model.opacity_logits.data[idx])
            parts["f_dc"].append(model.f_dc.data[idx])
            pids.append(pid)
        if not pids:
            return {"params": None, "plane_id": None}
        return {"params": {k: torch.cat(v) for k, v in parts.items()}, "plane_id": torch.cat(pids)}

    def _reset_opacity(self, model: GaussianModel, optimizer) -> None:
        with torch.no_grad():
            cap = math.log(0.01 / 0.99)
            model.opacity_logits.data.clamp_(max=cap)
        for group in optimizer.param_groups:
            if group["name"] == "opacity_logits":
                st = optimizer.state.get(group["params"][0])
                if st:
                    st["exp_avg"].zero_()
                    st["exp_avg_sq"].zero_()
        self.stats["resets"] = self.stats.get("resets", 0) + 1
