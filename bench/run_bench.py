"""Benchmark: planemesh refine against quadric-decimation peers at the same final vertex count.

    python bench/run_bench.py                 # writes bench/.cache/run_bench.md (about 15 minutes on 2 cores)
    python bench/run_bench.py --quick         # one small scene, for a smoke run
    python bench/run_bench.py --scenes small:0,small:1 --hard hard:0   # BENCHMARKS.md's first three sections

Needs the bench extra: pip install -e ".[bench,synthetic]".

Inputs: synthetic scenes (planemesh.synth: TSDF fusion of noisy ray-cast depth, ~250k and ~1.1M vertices,
exact GT mesh and planes) and the real Kinect meshes of ../shared/data/real when present.  Planes come from
``planemesh detect`` on the input (no GT leaks into refinement).  The peers run at the vertex count refine
reached: ``fast_simplification.simplify(target_count=F)`` and pymeshlab
``meshing_decimation_quadric_edge_collapse(targetfacenum=F, planarquadric=True, preserveboundary=True)``,
with F tuned until the vertex count matches within 2%.  Every tool runs 3 times in its own process; the table
gives the median compute seconds and the largest peak RSS.  ``--large`` scenes (~3M vertices) are timed for
refine alone, in one process and with the default workers.  ``--hard`` scenes (the "hard" preset: 1 cm voxel,
white noise of a voxel, smooth per-view bias and world warp of several voxels, ~1M vertices) are refined with
their GT planes (``gt_planes.json``) and with the twin variant (``gt_planes_twins.json``: also the hidden faces
coplanar with visible ones), the peers at the same vertex count, all scored on the GT planes' interiors, with
refine's coverage of each big GT plane (``bench/hard_score.py`` scores one scene on its own).

Metrics (planemesh.metrics): planar vertices, RMS distance to their plane of planar vertices and of uniform
surface samples near the planes (by area: fair between dense and sparse meshes), area-weighted normal
consistency of planar faces, measured the same way for every output against (a) the detected planes
on the interiors of the input's planar regions ("own") and (b) the GT planes on the GT planar interiors
("GT"); F-score at 5 cm and 2 cm against the GT mesh (against the input for real scans); open and
non-manifold edges.  Interiors are samples farther than 2 cm from any other surface of that mesh; a vertex
(face, sample) counts as planar within 1 cm of one.  On its own planes refine's interiors are flat by
construction, so "own" mostly ranks the peers and shows what refine leaves next to the planes; "GT" is the
independent measure, and it includes the detected planes' own error.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from planemesh import (  # noqa: E402
    Plane,
    PlaneSet,
    detect_planes,
    load_mesh,
    read_planes,
    refine,
    save_mesh,
    write_planes,
)
from planemesh.metrics import mesh_quality, planar_reference, scene_metrics  # noqa: E402
from planemesh.refine.regions import planar_face_labels  # noqa: E402
from planemesh.synth import build_scene, random_room, scene_preset  # noqa: E402


def run_worker(*args) -> dict:
    cmd = [sys.executable, str(HERE / "worker.py"), *map(str, args)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def timed(*args, runs: int = 3) -> dict:
    rs = [run_worker(*args) for _ in range(runs)]
    return {
        "seconds": statistics.median(r["seconds"] for r in rs),
        "peak_mb": max(r["peak_mb"] for r in rs),
        "vertices": rs[-1]["vertices"],
        "workers": rs[-1].get("workers", 1),
        "faces": rs[-1]["faces"],
        "all_seconds": [r["seconds"] for r in rs],
    }


def match_faces(tool, mesh_path, out_path, target_vertices, n_faces_in) -> int:
    """Face target for which ``tool`` ends at ``target_vertices`` (within 2%)."""
    faces = int(2 * target_vertices)
    best = None
    for _ in range(6):
        faces = int(np.clip(faces, 4, n_faces_in))
        r = run_worker(tool, mesh_path, out_path, "--faces", faces)
        err = r["vertices"] / target_vertices - 1
        if best is None or abs(err) < abs(best[1]):
            best = (faces, err)
        if abs(err) <= 0.02:
            break
        faces = int(faces * target_vertices / max(r["vertices"], 1))
    return best[0]


def quality_row(name, mesh, refs, gt_mesh, timing=None):
    v, f = mesh
    row = {"tool": name}
    own = mesh_quality((v, f), gt_planar=refs["own"], radius=0.01)
    row.update(
        {
            "vertices": own["vertices"],
            "planar_vertices": own["planar_vertices"],
            "planar_rms_own": own["planar_rms"],
            "planar_rms_area_own": own["planar_rms_area"],
            "normals_own": own["normal_consistency"],
            "open": own["open_edges"],
            "non_manifold": own["non_manifold_edges"],
        }
    )
    if refs.get("gt") is not None:
        g = mesh_quality((v, f), gt_planar=refs["gt"], radius=0.01)
        row.update(
            {
                "planar_rms_gt": g["planar_rms_area"],
                "normals_gt": g["normal_consistency"],
                "planar_vertices_gt": g["planar_vertices"],
            }
        )
    sm = scene_metrics((v, f), gt_mesh)
    row.update({"f5": sm["fscore@5cm"], "f2": sm["fscore@2cm"]})
    if timing:
        row.update({"seconds": timing["seconds"], "peak_mb": timing["peak_mb"]})
    return row


def references(mesh, planes, gt=None):
    """The planar references a row is scored on (the input's own assigned planar faces within 1 cm of
    ``planes``; the GT planes' faces when ``gt`` is given) and the mesh F-scores are taken against."""
    res = refine(mesh, planes)
    labels = planar_face_labels(mesh.faces, res.input_vertex_plane)
    refs = {"own": planar_reference(mesh.vertices, mesh.faces, labels, planes, max_distance=0.01)}
    gt_mesh = (mesh.vertices, mesh.faces)
    if gt is not None:
        gv, gf, gfp, gplanes = gt
        refs["gt"] = planar_reference(gv, gf, gfp, gplanes)
        gt_mesh = (gv, gf)
    return refs, gt_mesh


def bench_input(name, mesh_path, work, gt=None, log=print):
    mesh = load_mesh(mesh_path)
    t0 = time.perf_counter()
    found = detect_planes(mesh)
    t_detect = time.perf_counter() - t0
    planes_path = work / f"{name}.planes.json"
    write_planes(found.planes, planes_path)
    refs, gt_mesh = references(mesh, found.planes, gt)
    rows = [quality_row("input", (mesh.vertices, mesh.faces), refs, gt_mesh)]
    out_pm = work / f"{name}.planemesh.ply"
    tm = timed("planemesh", mesh_path, out_pm, "--planes", planes_path)
    log(f"  planemesh: {tm['vertices']:,} vertices, {tm['seconds']:.2f} s")
    pm = load_mesh(out_pm)
    rows.append(
        quality_row(
            f"planemesh refine ({tm['workers']} process{'es' if tm['workers'] > 1 else ''})",
            (pm.vertices, pm.faces),
            refs,
            gt_mesh,
            tm,
        )
    )
    if tm["workers"] > 1:  # the same result from one process: only its time and memory differ
        t1 = timed("planemesh", mesh_path, work / f"{name}.planemesh1.ply", "--planes", planes_path, "--workers", 1)
        log(f"  planemesh, 1 process: {t1['seconds']:.2f} s")
        rows.append(
            {**rows[-1], "tool": "planemesh refine (1 process)", "seconds": t1["seconds"], "peak_mb": t1["peak_mb"]}
        )
    rows += peer_rows(name, mesh_path, mesh, tm["vertices"], work, refs, gt_mesh, log)
    return {
        "name": name,
        "input_vertices": len(mesh.vertices),
        "planes": len(found.planes),
        "detect_seconds": t_detect,
        "rows": rows,
    }


def make_scene(size, seed, cache: Path):
    d = cache / f"{size}_{seed}"
    if not (d / "recon_mesh.ply").exists():
        preset = scene_preset(size)
        build_scene(random_room(seed, size), out=d, images=False, seed=seed, twins=size == "hard", **preset)
    gplanes = read_planes(d / "gt_planes.json")
    gt = load_mesh(d / "gt_mesh.ply")
    gfp = np.load(d / "gt_face_plane.npy").astype(np.int64)
    return d / "recon_mesh.ply", (gt.vertices, gt.faces, gfp, gplanes)


def peer_rows(name, mesh_path, mesh, target, work, refs, gt_mesh, log=print) -> list[dict]:
    """fast_simplification and pymeshlab at ``target`` vertices (within 2%), timed and scored."""
    rows = []
    for tool, label in (("fast_simplification", "fast_simplification"), ("pymeshlab", "pymeshlab quadric (planar)")):
        out = work / f"{name}.{tool}.ply"
        faces = match_faces(tool, mesh_path, out, target, len(mesh.faces))
        t = timed(tool, mesh_path, out, "--faces", faces)
        log(f"  {tool}: {t['vertices']:,} vertices, {t['seconds']:.2f} s")
        m = load_mesh(out)
        rows.append(quality_row(label, (m.vertices, m.faces), refs, gt_mesh, t))
    return rows


def bench_hard(size, seed, cache: Path, work: Path, log=print) -> dict:
    """The hard reconstruction with its GT planes and with the twin variant (hidden coplanar faces listed):
    refine and the peers at its vertex count, scored on the GT planes' interiors, plus per big GT plane
    the share refined and the patches it went in."""
    from hard_score import coverage, gt_plane_areas

    mesh_path, (gv, gf, gfp, gplanes) = make_scene(size, seed, cache)
    d = mesh_path.parent
    mesh = load_mesh(mesh_path)
    gt_ref = planar_reference(gv, gf, gfp, gplanes)
    areas = gt_plane_areas(load_mesh(d / "gt_mesh.ply"), gfp, len(gplanes))
    variants = []
    peers = None
    for planes_file in ("gt_planes.json", "gt_planes_twins.json"):
        name = f"{size}_{seed}.{Path(planes_file).stem}"
        planes = read_planes(d / planes_file)
        res = refine(mesh, planes)
        labels = planar_face_labels(mesh.faces, res.input_vertex_plane)
        refs = {"own": planar_reference(mesh.vertices, mesh.faces, labels, planes, max_distance=0.01), "gt": gt_ref}
        rows = [quality_row("input", (mesh.vertices, mesh.faces), refs, (gv, gf))]
        tm = timed("planemesh", mesh_path, work / f"{name}.planemesh.ply", "--planes", d / planes_file)
        log(f"  {planes_file}: planemesh {tm['vertices']:,} vertices, {tm['seconds']:.2f} s")
        pm = load_mesh(work / f"{name}.planemesh.ply")
        label = f"planemesh refine ({tm['workers']} process{'es' if tm['workers'] > 1 else ''})"
        rows.append(quality_row(label, (pm.vertices, pm.faces), refs, (gv, gf), tm))
        if peers is None or abs(peers[0] / tm["vertices"] - 1) > 0.02:  # the peers know no planes: once
            peers = (tm["vertices"], peer_rows(f"{size}_{seed}", mesh_path, mesh, tm["vertices"], work, refs, (gv, gf)))
        else:  # the same peer meshes, scored against this variant's "own" reference
            peers = (peers[0], [_rescore(r, work / f"{size}_{seed}.{_tool(r)}.ply", refs, (gv, gf)) for r in peers[1]])
        rows += peers[1]
        cov = coverage(res, gplanes, gt_ref, areas, mesh)
        variants.append({"planes": planes_file, "n_planes": len(planes), "rows": rows, "coverage": cov,
                         "patches_refined": res.n_patches_refined, "twins": _twin_pairs(res)})  # fmt: skip
    return {"name": f"{size}_{seed}", "input_vertices": len(mesh.vertices), "variants": variants}


def _tool(row) -> str:
    return "fast_simplification" if row["tool"].startswith("fast") else "pymeshlab"


def _rescore(row, path, refs, gt_mesh) -> dict:
    m = load_mesh(path)
    timing = {"seconds": row["seconds"], "peak_mb": row["peak_mb"]}
    return quality_row(row["tool"], (m.vertices, m.faces), refs, gt_mesh, timing)


def _twin_pairs(res) -> int:
    """Planes that share a twin group with another plane."""
    g = res.twin_group
    return int(sum((g == x).sum() > 1 for x in g.tolist()))


def tile(mesh_path, planes_path, copies, out_dir: Path):
    """``copies`` translated copies of a mesh and its planes, side by side (a building of rooms)."""
    mesh = load_mesh(mesh_path)
    planes = read_planes(planes_path)
    ext = np.ptp(mesh.vertices, axis=0)
    cols = int(math.ceil(math.sqrt(copies)))
    vs, fs, ps = [], [], []
    for c in range(copies):
        t = np.array([(c % cols) * (ext[0] + 1.0), (c // cols) * (ext[1] + 1.0), 0.0])
        vs.append(mesh.vertices + t)
        fs.append(mesh.faces + c * len(mesh.vertices))
        for p in planes:
            pts = None if p.points is None else np.asarray(p.points) + t
            ps.append(
                Plane(
                    id=len(ps), normal=np.array(p.normal), offset=p.offset - float(np.array(p.normal) @ t), points=pts
                )
            )
    mp, pp = out_dir / f"tile{copies}.ply", out_dir / f"tile{copies}.planes.json"
    save_mesh(mp, np.vstack(vs), np.vstack(fs))
    write_planes(PlaneSet(ps, voxel_size=planes.voxel_size), pp)
    return mp, pp, sum(len(v) for v in vs)


def fmt_table(result) -> list[str]:
    has_gt = "planar_rms_gt" in result["rows"][0]
    head = [
        "tool",
        "vertices",
        "planar vertices",
        "planar RMS own, vertices (mm)",
        "planar RMS own, area (mm)",
        "normals own",
    ]
    if has_gt:
        head += ["planar RMS GT, area (mm)", "normals GT"]
    head += ["F@5cm", "F@2cm", "open edges", "non-manifold", "median s", "peak MB"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        cells = [
            r["tool"],
            f"{r['vertices']:,}",
            f"{r['planar_vertices']:,}",
            f"{1000 * r['planar_rms_own']:.3f}",
            f"{1000 * r['planar_rms_area_own']:.3f}",
            f"{r['normals_own']:.4f}",
        ]
        if has_gt:
            cells += [f"{1000 * r['planar_rms_gt']:.3f}", f"{r['normals_gt']:.4f}"]
        cells += [
            f"{r['f5']:.3f}",
            f"{r['f2']:.3f}",
            f"{r['open']:,}",
            f"{r['non_manifold']:,}",
            f"{r['seconds']:.2f}" if "seconds" in r else "–",
            f"{r['peak_mb']:.0f}" if "peak_mb" in r else "–",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def hard_section(h) -> list[str]:
    """The hard reconstruction's tables: every tool per planes variant, then refine's big-plane coverage."""
    lines = [
        "",
        f"## {h['name']}: the hard reconstruction ({h['input_vertices']:,} input vertices; GT planes, "
        "then GT planes plus the hidden twin faces)",
        "",
        "1 cm voxel, white depth noise of a voxel, a smooth per-view bias peaking at 2.6 voxels, a 0.3% depth "
        "scale error per view and a smooth world warp of 1.5 voxels (`planemesh.synth.noise_preset('hard')`). "
        "Refine gets the scene's `gt_planes.json` (member points: the sparse points of each plane), or "
        "`gt_planes_twins.json`, which also lists the faces hidden against a coplanar visible one, facing "
        "away (a box's bottom on the table), without points. Planar vertices and normals on the GT planes' "
        "interiors (1 cm).",
        "",
    ]
    for var in h["variants"]:
        rows = var["rows"]
        base = rows[0]["planar_vertices_gt"]
        lines += [
            f"### {var['planes']} ({var['n_planes']} planes; {var['twins']} in twin groups)",
            "",
            "| tool | vertices | planar vertices (GT) | of the input's | normals GT | planar RMS GT, area (mm) | "
            "normals own | F@5cm | F@2cm | open edges | non-manifold | median s | peak MB |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {r['tool']} | {r['vertices']:,} | {r['planar_vertices_gt']:,} | "
                f"{100 * r['planar_vertices_gt'] / max(base, 1):.1f}% | {r['normals_gt']:.4f} | "
                f"{1000 * r['planar_rms_gt']:.3f} | {r['normals_own']:.4f} | {r['f5']:.3f} | {r['f2']:.3f} | "
                f"{r['open']:,} | {r['non_manifold']:,} | "
                + (f"{r['seconds']:.2f} | {r['peak_mb']:.0f} |" if "seconds" in r else "– | – |")
            )
        lines += [
            "",
            "Big GT planes (over 1 m²), refine's output: the share of the plane's interior that the input "
            "reconstructs (an input face within 2 cm) lying on refined faces of that plane, on its largest "
            "refined patch, and the patches it went in.",
            "",
            "| plane | m² | refined | largest patch | patches |",
            "|---|---|---|---|---|",
        ]
        for c in var["coverage"]:
            lines.append(
                f"| {c['label']} | {c['area_m2']:.2f} | {100 * c['covered']:.1f}% | "
                f"{100 * c['largest_patch']:.1f}% | {c['patches']} |"
            )
        lines.append("")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=str(HERE / ".cache"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / ".cache" / "run_bench.md"), help="the Markdown report to write")
    ap.add_argument(
        "--scenes", default="small:0,small:1,medium:0,medium:1", help="comma-separated size:seed synthetic scenes"
    )
    ap.add_argument(
        "--large",
        default="",
        help="comma-separated size:seed scenes timed for refine only (one process and the default), e.g. large:0",
    )
    ap.add_argument(
        "--hard",
        default="",
        help="comma-separated size:seed hard reconstructions scored with their GT planes and twin planes, e.g. hard:0",
    )
    a = ap.parse_args()
    cache = Path(a.cache)
    work = cache / "work"
    work.mkdir(parents=True, exist_ok=True)
    specs = [("small", 0)] if a.quick else [(x.split(":")[0], int(x.split(":")[1])) for x in a.scenes.split(",")]
    results = []
    for size, seed in specs:
        print(f"scene {size}_{seed}")
        mesh_path, gt = make_scene(size, seed, cache)
        results.append(bench_input(f"{size}_{seed}", mesh_path, work, gt))
    real = REPO.parent / "shared" / "data" / "real"
    if not a.quick:
        for name in ("kinect_table_mug.ply", "kinect_room_capture0001.ply"):
            if (real / name).exists():
                print(name)
                results.append(bench_input(Path(name).stem, real / name, work))
    # scaling: tiles of the first scene with its detected planes
    scaling = []
    base_mesh = cache / f"{specs[0][0]}_{specs[0][1]}" / "recon_mesh.ply"
    base_planes = work / f"{specs[0][0]}_{specs[0][1]}.planes.json"
    for copies in [1, 2] if a.quick else [1, 4, 8]:
        mp, pp, n = tile(base_mesh, base_planes, copies, work)
        t = timed("planemesh", mp, work / f"tile{copies}.out.ply", "--planes", pp, "--workers", 1)
        scaling.append({"copies": copies, "vertices": n, "seconds": t["seconds"], "peak_mb": t["peak_mb"]})
        print(f"  tile x{copies}: {n:,} vertices {t['seconds']:.2f} s {t['peak_mb']:.0f} MB")

    large = []
    for spec in [x for x in a.large.split(",") if x]:
        size, seed = spec.split(":")[0], int(spec.split(":")[1])
        print(f"large scene {size}_{seed}")
        mesh_path, _gt = make_scene(size, seed, cache)
        mesh = load_mesh(mesh_path)
        planes_path = work / f"{size}_{seed}.planes.json"
        if not planes_path.exists():
            write_planes(detect_planes(mesh).planes, planes_path)
        one = timed(
            "planemesh", mesh_path, work / f"{size}_{seed}.planemesh1.ply", "--planes", planes_path, "--workers", 1
        )
        auto = timed("planemesh", mesh_path, work / f"{size}_{seed}.planemesh.ply", "--planes", planes_path)
        n_in = len(mesh.vertices)
        del mesh  # the timed runs load it in their own processes
        large.append({"name": f"{size}_{seed}", "vertices": n_in, "one": one, "auto": auto})
        print(f"  {n_in:,} vertices: {one['seconds']:.2f} s (1 process), {auto['seconds']:.2f} s ({auto['workers']})")

    hard = []
    for spec in [x for x in a.hard.split(",") if x]:
        size, seed = spec.split(":")[0], int(spec.split(":")[1])
        print(f"hard scene {size}_{seed}")
        hard.append(bench_hard(size, seed, cache, work))

    lines = [
        "# Benchmarks",
        "",
        f"Made by `python bench/run_bench.py{' --quick' if a.quick else ' --scenes ' + a.scenes}"
        f"{' --large ' + a.large if a.large else ''}{' --hard ' + a.hard if a.hard else ''}` on "
        f"{datetime.date.today()} "
        f"({platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}); "
        "all numbers below come from that one run.",
        "",
        "How: see the docstring of `bench/run_bench.py`. Planes are detected on each input with "
        "`planemesh detect` defaults; every tool ends at the vertex count `planemesh refine` reached; "
        "seconds are the median of 3 runs in separate processes (compute only, I/O excluded), memory "
        "is the largest peak RSS of those processes (including the loaded mesh; with worker processes, the "
        "parent's plus the largest child's, an upper bound since forked children share pages).",
        "",
    ]
    for r in results:
        lines += [
            f"## {r['name']} ({r['input_vertices']:,} input vertices, {r['planes']} planes detected in "
            f"{r['detect_seconds']:.1f} s)",
            "",
        ]
        lines += fmt_table(r)
        pm = r["rows"][1]
        inp = r["rows"][0]
        ratio = pm["planar_rms_own"] / inp["planar_rms_own"] if inp["planar_rms_own"] else float("nan")
        ra = pm["planar_rms_area_own"] / inp["planar_rms_area_own"] if inp["planar_rms_area_own"] else float("nan")
        red = 1 - pm["planar_vertices"] / max(inp["planar_vertices"], 1)
        lines += [
            "",
            f"planemesh vs input: planar vertices -{100 * red:.1f}%, planar RMS (own planes) x{ratio:.3f} by "
            f"vertices, x{ra:.3f} by area.",
            "",
        ]
    lines += [
        "## Scaling of `planemesh refine` (tiled copies of the first scene, its detected planes, one process)",
        "",
        "| copies | vertices | median s | peak MB | s per 100k vertices |",
        "|---|---|---|---|---|",
    ]
    for s in scaling:
        lines.append(
            f"| {s['copies']} | {s['vertices']:,} | {s['seconds']:.2f} | {s['peak_mb']:.0f} | "
            f"{1e5 * s['seconds'] / s['vertices']:.3f} |"
        )
    if len(scaling) >= 2:
        a0, a1 = scaling[0], scaling[-1]
        nlogn = (a1["vertices"] * math.log(a1["vertices"])) / (a0["vertices"] * math.log(a0["vertices"]))
        lines += [
            "",
            f"Time grew x{a1['seconds'] / a0['seconds']:.2f} for x{a1['vertices'] / a0['vertices']:.2f} "
            f"vertices (n log n would be x{nlogn:.2f}).",
        ]
    if large:
        lines += [
            "",
            "## Large generated scenes (`--large`: refine only, its detected planes)",
            "",
            "| scene | input vertices | output vertices | processes | median s | peak MB | s per 100k vertices |",
            "|---|---|---|---|---|---|---|",
        ]
        for g in large:
            for t in (g["one"], g["auto"]):
                lines.append(
                    f"| {g['name']} | {g['vertices']:,} | {t['vertices']:,} | {t['workers']} | {t['seconds']:.2f} | "
                    f"{t['peak_mb']:.0f} | {1e5 * t['seconds'] / g['vertices']:.3f} |"
                )
    for h in hard:
        lines += hard_section(h)
    out = Path(a.out)
    tail = ""
    if out.exists():  # keep the sections other benchmarks wrote (gsplane-train ...)
        old = out.read_text()
        at = old.find("\n## gsplane-train")
        tail = old[at:] if at >= 0 else ""
    out.write_text("\n".join(lines) + "\n" + tail)
    (cache / "results.json").write_text(
        json.dumps({"results": results, "scaling": scaling, "large": large, "hard": hard}, indent=1)
    )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
