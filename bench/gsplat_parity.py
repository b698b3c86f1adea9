"""GPU check: gsplat backend against the torch backend on one scene, and iterations per second of both.

    python bench/gsplat_parity.py [--scene data/scenes/tiny_0] [--iterations 200]

Needs CUDA and ``pip install -e ".[train,gsplat]"``.  Trains the same model for ``--iterations`` steps
with each backend on the GPU (from the same initialisation), then reports the mean absolute RGB,
alpha and depth differences of the two renderers on every view for identical Gaussians, and the
iterations per second of each.  Not run in the test suite.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    import torch

    from gsplane_train.config import PRESETS
    from gsplane_train.data import load_dataset
    from gsplane_train.priors import compute_priors
    from gsplane_train.render import render
    from gsplane_train.train import Trainer, init_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "data" / "scenes" / "tiny_0"))
    ap.add_argument("--iterations", type=int, default=200)
    args = ap.parse_args()
    if not torch.cuda.is_available():
        raise SystemExit("needs CUDA")
    ds = load_dataset(args.scene)
    pri = compute_priors(ds)
    speeds = {}
    trainers = {}
    for backend in ("torch", "gsplat"):
        base = PRESETS["cpu-small"].with_iterations(args.iterations)
        cfg = replace(
            base,
            schedule=replace(base.schedule, densify_until=args.iterations // 2),
            device="cuda",
            backend=backend,
            checkpoint_every=0,
        )
        model = init_model(ds, pri.lift.point_labels, pri.lift.planes, seed=0)
        tr = Trainer(ds, model, cfg)
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        tr.train()
        torch.cuda.synchronize()
        speeds[backend] = args.iterations / (time.perf_counter() - t0)
        trainers[backend] = tr
        print(f"{backend}: {speeds[backend]:.1f} it/s, {len(tr.model):,} Gaussians, held-out {tr.evaluate()}")
    tr = trainers["torch"]
    m = tr.model
    d_rgb, d_a, d_d = [], [], []
    with torch.no_grad():
        args_ = (m.means(), m.quats, m.scales(), m.opacities(), m.colors())
        for v in tr.views:
            a = render(*args_, v.camera, backend="torch")
            b = render(*args_, v.camera, backend="gsplat")
            d_rgb.append(float((a.rgb - b.rgb).abs().mean()))
            d_a.append(float((a.alpha - b.alpha).abs().mean()))
            d_d.append(float((a.depth - b.depth).abs().mean()))
    n = len(d_rgb)
    print(
        f"parity over {n} views: mean |rgb| {sum(d_rgb) / n:.5f}, |alpha| {sum(d_a) / n:.5f}, "
        f"|depth| {sum(d_d) / n:.5f} m; speed gsplat/torch {speeds['gsplat'] / speeds['torch']:.1f}x"
    )


if __name__ == "__main__":
    main()
