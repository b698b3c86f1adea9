"""GPU check: gsplat backend against the torch backend on one scene, for each Gaussian basis (3DGS through
gsplat's ``rasterization``, 2DGS surfels through ``rasterization_2dgs``), and iterations per second of both.

    python bench/gsplat_parity.py [--scene data/scenes/tiny_0] [--iterations 200] [--basis 3dgs 2dgs]

Needs CUDA and ``pip install -e ".[train,gsplat]"``.  Trains the same model for ``--iterations`` steps
with each backend on the GPU (from the same initialisation), then reports the mean absolute RGB,
alpha, depth (surfels: the median depth) and normal differences of the two renderers on every view for identical Gaussians, and the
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
    from gsplane_train.train import Trainer, init_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "data" / "scenes" / "tiny_0"))
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--basis", nargs="+", default=["3dgs", "2dgs"], choices=["3dgs", "2dgs"])
    args = ap.parse_args()
    if not torch.cuda.is_available():
        raise SystemExit("needs CUDA")
    ds = load_dataset(args.scene)
    pri = compute_priors(ds)
    for basis in args.basis:
        speeds, trainers = {}, {}
        for backend in ("torch", "gsplat"):
            base = PRESETS["cpu-small"].with_iterations(args.iterations)
            cfg = replace(
                base,
                schedule=replace(base.schedule, densify_until=args.iterations // 2),
                device="cuda",
                backend=backend,
                basis=basis,
                checkpoint_every=0,
            )
            model = init_model(ds, pri.lift.point_labels, pri.lift.planes, seed=0, basis_kind=basis)
            tr = Trainer(ds, model, cfg)
            torch.cuda.synchronize()
            t0 = time.perf_counter()
            tr.train()
            torch.cuda.synchronize()
            speeds[backend] = args.iterations / (time.perf_counter() - t0)
            trainers[backend] = tr
            print(
                f"{basis} {backend}: {speeds[backend]:.1f} it/s, {len(tr.model):,} Gaussians, held-out {tr.evaluate()}"
            )
        # the same Gaussians through both renderers: the torch trainer's, rendered by each backend in turn
        tr = trainers["torch"]
        diffs = {"rgb": [], "alpha": [], "depth": [], "normal": []}
        with torch.no_grad():
            for k in range(len(tr.views)):
                outs = []
                for backend in ("torch", "gsplat"):
                    tr.cfg = replace(tr.cfg, backend=backend)
                    outs.append(tr.render_view(k)[0])
                a, b = outs
                diffs["rgb"].append(float((a.rgb - b.rgb).abs().mean()))
                diffs["alpha"].append(float((a.alpha - b.alpha).abs().mean()))
                diffs["depth"].append(float((tr.surface_depth(a) - tr.surface_depth(b)).abs().mean()))
                diffs["normal"].append(float((a.normal - b.normal).abs().mean()))
        n = len(tr.views)
        print(
            f"{basis} parity over {n} views: mean |rgb| {sum(diffs['rgb']) / n:.5f}, |alpha| {sum(diffs['alpha']) / n:.5f}, "
            f"|depth| {sum(diffs['depth']) / n:.5f}, |normal| {sum(diffs['normal']) / n:.5f}; "
            f"speed gsplat/torch {speeds['gsplat'] / speeds['torch']:.1f}x"
        )


if __name__ == "__main__":
    main()
