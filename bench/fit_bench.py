"""Benchmark of gsplane-train fit on generated scenes: GSPlane (planar representation + DGR) against
the same schedule without them (the ablation), side by side.

    python bench/fit_bench.py                      # the shipped scene data/scenes/tiny_0, cpu-small preset
    python bench/fit_bench.py --scenes DIR ...     # other scenes made by data/make_scenes.py
    python bench/fit_bench.py --basis 3dgs 2dgs    # both Gaussian bases, each with and without the planes

The priors are computed once per scene and shared by every run (``--priors``).  Per run: held-out PSNR / SSIM
(every 8th view), seconds per training iteration, the TSDF mesh and the refined mesh scored against
the GT mesh (scene-wise F-score at 5 and 2 cm, NeuralRecon protocol, 2 cm voxel), planar RMS and
normal consistency of the refined mesh on the GT planes (planemesh.metrics.mesh_quality), vertex
counts and wall seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gsplane_cli.gsplane_train_cmd import main as train_main  # noqa: E402
from planemesh import load_mesh, read_planes  # noqa: E402
from planemesh.metrics import mesh_quality, planar_reference, scene_metrics  # noqa: E402


def _score(out: Path, scene: Path) -> dict:
    rep = json.loads((out / "fit.json").read_text())
    gt = load_mesh(scene / "gt_mesh.ply")
    gt_planes = read_planes(scene / "gt_planes.json")
    gfp = np.load(scene / "gt_face_plane.npy")
    ref = planar_reference(gt.vertices, gt.faces, gfp, gt_planes)
    row = {
        "psnr": rep["test"]["psnr"],
        "ssim": rep["test"]["ssim"],
        "gaussians": rep["gaussians"],
        "planar": rep["planar_gaussians"],
        "dgr": rep["dgr_converted"],
        "seconds": rep["seconds"].get("total", sum(rep["seconds"].values())),  # not the total twice
    }
    for name in ("mesh", "mesh_refined"):
        m = load_mesh(out / f"{name}.ply")
        s = scene_metrics((m.vertices, m.faces), (gt.vertices, gt.faces))
        q = mesh_quality((m.vertices, m.faces), gt_planar=ref)
        row[name] = {
            "vertices": len(m.vertices),
            "f5": s["fscore@5cm"],
            "f2": s["fscore@2cm"],
            "planar_rms": q.get("planar_rms"),
            "normal_consistency": q.get("normal_consistency"),
        }
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=[str(ROOT / "data" / "scenes" / "tiny_0")])
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--basis", nargs="+", default=["3dgs"], choices=["3dgs", "2dgs"], help="Gaussian bases to run")
    ap.add_argument("--runs", nargs="+", default=["gsplane", "ablation"], choices=["gsplane", "ablation"])
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args()
    base = Path(args.out or tempfile.mkdtemp(prefix="fit_bench_"))
    for scene in map(Path, args.scenes):
        rows = {}
        # one priors run per scene, shared by every run (the same planes and stereo depth for all)
        priors = base / scene.name / "priors"
        if not (priors / "planes.json").is_file() and train_main(["priors", str(scene), "-o", str(priors), "-q"]):
            raise SystemExit(f"priors failed on {scene}")
        for basis in args.basis:
            for name in args.runs:
                extra = ["--no-planar"] if name == "ablation" else []
                out = base / scene.name / f"{basis}_{name}"
                cmd = ["fit", str(scene), "-o", str(out), "--preset", args.preset, "-q", "--basis", basis,
                       "--priors", str(priors)] + extra  # fmt: skip
                if args.iterations:
                    cmd += ["--iterations", str(args.iterations)]
                t0 = time.perf_counter()
                if not (out / "fit.json").is_file() and train_main(cmd) != 0:
                    raise SystemExit(f"fit failed on {scene} ({basis}, {name})")
                row = _score(out, scene)
                row["wall"] = time.perf_counter() - t0
                rep = json.loads((out / "fit.json").read_text())
                row["s_per_it"] = rep["seconds"]["train"] / rep["config"]["schedule"]["iterations"]
                rows[f"{basis} {name}"] = row
                print(f"{scene.name} {basis} {name}: done in {row['wall']:.0f} s", flush=True)
        print(f"\n{scene.name} ({args.preset}):")
        print(
            "| run | held-out PSNR | SSIM | Gaussians (planar, DGR-freed) | TSDF F@5cm / F@2cm | TSDF normal consistency "
            "| refined F@5cm / F@2cm | refined normal consistency | refined planar RMS (mm) | refined vertices "
            "| s / iteration |"
        )
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for name, r in rows.items():
            m, f = r["mesh"], r["mesh_refined"]
            rms = f["planar_rms"]
            print(
                f"| {name} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['gaussians']:,} ({r['planar']:,}, {r['dgr']}) | "
                f"{m['f5']:.3f} / {m['f2']:.3f} | {m['normal_consistency'] or float('nan'):.4f} | "
                f"{f['f5']:.3f} / {f['f2']:.3f} | {f['normal_consistency'] or float('nan'):.4f} | "
                f"{'-' if rms is None else f'{1000 * rms:.1f}'} | {f['vertices']:,} | {r['s_per_it']:.2f} |"
            )
        (base / scene.name / "bench.json").write_text(json.dumps(rows, indent=1))
    print(f"\nruns kept in {base}")


if __name__ == "__main__":
    main()
