"""Concise seams and a light whole mesh: refine, ``--no-concise-seams`` and ``--simplify-rest`` against the peers.

    python bench/concise_bench.py [--scenes small:0] [--ratios 0.3,0.15] [--real kinect_table_mug.ply] [--grid-grading R]

For each generated room (and each shipped real scan named) planes are detected once, then
planemesh refine runs without concise seams (``--no-concise-seams``), as it ships (concise seams, graded), and with the
quadric decimation of the rest at each ratio; fast_simplification and pymeshlab's quadric edge collapse run
alone to the vertex count of the lightest planemesh result (within 2%).  Every row: vertices (and
% of the input's), planar vertices (% of the input's vertices and of its planar ones), F-score at 2 cm against the GT mesh (the input itself for a
real scan), normal consistency of the planar reference, open and non-manifold edges, the
smallest-angle distribution of faces lying on a plane, and the median of 3 timed runs (compute
only, in its own process).  Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from run_bench import REPO, make_scene, match_faces, quality_row, references, timed  # noqa: E402

from planemesh import detect_planes, load_mesh, read_planes, write_planes  # noqa: E402
from planemesh.refine.concise import min_angles  # noqa: E402


def on_plane_angles(v, f, planes, tol) -> tuple[float, float]:
    """5th percentile and median of the smallest angle of faces whose three vertices lie on one plane."""
    n = np.array([p.normal for p in planes])
    d = np.array([p.offset for p in planes])
    dist = np.abs(v @ n.T + d)  # (N, P)
    on = np.zeros(len(f), dtype=bool)
    for k in range(len(planes)):
        on |= (dist[f, k] <= tol).all(axis=1)
    if not on.any():
        return float("nan"), float("nan")
    a = min_angles(v, f[on])
    return float(np.percentile(a, 5)), float(np.median(a))


def bench_scene(name, mesh_path, work: Path, ratios, gt=None, log=print, grading=None) -> list[dict]:
    mesh = load_mesh(mesh_path)
    planes_path = work / f"{name}.planes.json"
    if not planes_path.exists():
        write_planes(detect_planes(mesh).planes, planes_path)
    planes = read_planes(planes_path)
    refs, gt_mesh = references(mesh, planes, gt)
    n_in = len(mesh.vertices)
    tol = 1e-9 * float(np.ptp(mesh.vertices, axis=0).max())
    rows = [quality_row("input", (mesh.vertices, mesh.faces), refs, gt_mesh)]
    variants = [("refine --no-concise-seams", ["--no-concise-seams"]), ("refine", [])]
    if grading is not None:
        g = ["--grid-grading", grading]
        variants += [
            (f"refine --no-concise-seams --grid-grading {grading:g}", ["--no-concise-seams", *g]),
            (f"refine --grid-grading {grading:g}", g),
        ]
    variants += [(f"refine --simplify-rest {r:g}", ["--simplify-rest", r]) for r in ratios]
    if grading is not None:
        variants += [
            (f"refine --grid-grading {grading:g} --simplify-rest {r:g}", [*g, "--simplify-rest", r])
            for r in ratios[-1:]
        ]
    for label, flags in variants:
        out = work / f"{name}.concise.{len(rows)}.ply"
        t = timed("planemesh", mesh_path, out, "--planes", planes_path, *flags)
        m = load_mesh(out)
        row = quality_row(label, (m.vertices, m.faces), refs, gt_mesh, t)
        row["min_angle_p5"], row["min_angle_median"] = on_plane_angles(m.vertices, m.faces, planes, tol)
        rows.append(row)
        log(f"  {label}: {row['vertices']:,} vertices, {t['seconds']:.2f} s")
    target = min(r["vertices"] for r in rows[1:])  # the lightest planemesh row
    for tool, label in (("fast_simplification", "fast_simplification"), ("pymeshlab", "pymeshlab quadric (planar)")):
        out = work / f"{name}.concise.{tool}.ply"
        faces = match_faces(tool, mesh_path, out, target, len(mesh.faces))
        t = timed(tool, mesh_path, out, "--faces", faces)
        m = load_mesh(out)
        rows.append(quality_row(label, (m.vertices, m.faces), refs, gt_mesh, t))
        log(f"  {label}: {rows[-1]['vertices']:,} vertices, {t['seconds']:.2f} s")
    for r in rows:
        r["vertex_share"] = r["vertices"] / n_in
        r["planar_share"] = r["planar_vertices"] / n_in
        r["planar_ratio"] = r["planar_vertices"] / max(rows[0]["planar_vertices"], 1)
    return rows


def _cell(x, fmt):
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def table(name, rows) -> list[str]:
    head = (
        "| tool | vertices | % of input | planar (% of input / of its planar) | F@2cm | normals (own) | open | non-manifold "
        "| min angle p5 / median | seconds |"
    )
    out = [f"**{name}**", "", head, "|" + "---|" * 10]
    for r in rows:
        ang = f"{_cell(r.get('min_angle_p5'), '.1f')}° / {_cell(r.get('min_angle_median'), '.1f')}°"
        out.append(
            f"| {r['tool']} | {r['vertices']:,} | {100 * r['vertex_share']:.2f}% | {r['planar_vertices']:,} "
            f"({100 * r['planar_share']:.2f}% / {100 * r['planar_ratio']:.2f}%) | {r['f2']:.4f} | {r['normals_own']:.4f} | {r['open']:,} "
            f"| {r['non_manifold']:,} | {ang if 'min_angle_p5' in r else '-'} | {_cell(r.get('seconds'), '.2f')} |"
        )
    return out + [""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=str(HERE / ".cache"))
    ap.add_argument("--scenes", default="small:0", help="comma-separated size:seed generated rooms")
    ap.add_argument("--ratios", default="0.3,0.15", help="comma-separated --simplify-rest ratios")
    ap.add_argument("--real", default="kinect_table_mug.ply", help="comma-separated shipped real scans")
    ap.add_argument(
        "--grid-grading", type=float, default=None, help="also rows with --grid-grading R (0: the plain grid)"
    )
    a = ap.parse_args()
    cache = Path(a.cache)
    work = cache / "work"
    work.mkdir(parents=True, exist_ok=True)
    ratios = [float(x) for x in a.ratios.split(",") if x]
    lines = []
    for spec in [x for x in a.scenes.split(",") if x]:
        size, seed = spec.split(":")[0], int(spec.split(":")[1])
        print(f"scene {size}_{seed}")
        mesh_path, gt = make_scene(size, seed, cache)
        lines += table(
            f"{size}_{seed}", bench_scene(f"{size}_{seed}", mesh_path, work, ratios, gt, grading=a.grid_grading)
        )
    real = REPO.parent / "shared" / "data" / "real"
    for name in [x for x in a.real.split(",") if x]:
        if (real / name).exists():
            print(name)
            lines += table(name, bench_scene(Path(name).stem, real / name, work, ratios, grading=a.grid_grading))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
