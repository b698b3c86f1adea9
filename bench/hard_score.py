"""Scores of a refinement on a generated scene with GT: planar vertices, normals and coverage of the GT planes.

    python bench/hard_score.py SCENE_DIR [--planes gt_planes_twins.json] [--out refined.ply]

Refines ``SCENE_DIR/recon_mesh.ply`` with the given planes (default ``gt_planes.json``) and prints, against
the GT mesh and planes of the scene:

- planar vertices of the output over the input's (a vertex is planar within 1 cm of a GT plane's interior,
  the samples of the GT plane farther than 2 cm from any other GT surface);
- area-weighted normal consistency of faces on the GT planes' interiors;
- per GT plane over 1 m²: the share of its interior that the input reconstructs (an input face within 2 cm)
  covered by refined faces (new faces of a refined patch), and by the single largest refined patch, and
  the number of refined patches;
- open and non-manifold edges before and after, scene F-score at 5 and 2 cm against the GT mesh;
- seconds of the refinement.

Prints a JSON line at the end with every figure.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planemesh import RunOptions, load_mesh, read_planes, refine, save_mesh  # noqa: E402
from planemesh.metrics import mesh_quality, planar_reference, scene_metrics  # noqa: E402
from planemesh.refine.regions import planar_face_labels  # noqa: E402
from planemesh.topology import build_topology, face_adjacency_pairs, face_normals  # noqa: E402


def refined_patches(result) -> np.ndarray:
    """(M',) patch id of each new face on a plane (edge-connected, per plane), -1 others."""
    f = result.faces
    lab = planar_face_labels(f, result.vertex_plane)
    new = (lab >= 0) & (result.face_source < 0)
    ids = np.flatnonzero(new)
    out = np.full(len(f), -1, dtype=np.int64)
    if ids.size == 0:
        return out
    topo = build_topology(len(result.vertices), f)
    a, b = face_adjacency_pairs(topo.face_edges[ids])
    same = lab[ids][a] == lab[ids][b]
    import scipy.sparse as sp

    g = sp.coo_matrix((np.ones(int(same.sum()), bool), (a[same], b[same])), shape=(ids.size, ids.size))
    out[ids] = connected_components(g, directed=False)[1]
    return out


def coverage(result, gt_planes, ref, plane_area, input_mesh, min_area: float = 1.0) -> list[dict]:
    """Per big GT plane, over its interior samples that the input reconstructs (an input face within
    2 cm): the share whose nearest output face is a refined face of the matching plane, the share of
    the largest such patch, and the patches touched."""
    pts, labels, _ = ref
    vin, fin = input_mesh.vertices, input_mesh.faces
    seen, _ = cKDTree(vin[fin].mean(axis=1)).query(pts, k=1, distance_upper_bound=0.02)
    pts, labels = pts[np.isfinite(seen)], labels[np.isfinite(seen)]
    v, f = result.vertices, result.faces
    patch = refined_patches(result)
    lab = planar_face_labels(f, result.vertex_plane)
    # the output surface sampled every 5 mm, each sample knowing its face (a refined triangle is large:
    # its centroid says little about what it covers)
    rng = np.random.default_rng(0)
    area = 0.5 * np.linalg.norm(face_normals(v, f), axis=1)
    owner = np.repeat(np.arange(len(f)), rng.poisson(area / 0.005**2) + 1)
    r1, r2 = rng.random(owner.size), rng.random(owner.size)
    sq = np.sqrt(r1)
    tri = v[f[owner]]
    samples = (1 - sq)[:, None] * tri[:, 0] + (sq * (1 - r2))[:, None] * tri[:, 1] + (sq * r2)[:, None] * tri[:, 2]
    tree = cKDTree(samples)
    rows = []
    area = plane_area
    for k in np.flatnonzero(plane_area >= min_area).tolist():
        s = pts[labels == k]
        d, j = tree.query(s, k=1, distance_upper_bound=0.05)
        ok = np.isfinite(d)
        jj = owner[np.where(ok, j, 0)]
        mine = ok & (lab[jj] == k) & (patch[jj] >= 0)
        pids, counts = np.unique(patch[jj][mine], return_counts=True)
        rows.append(
            {
                "plane": int(gt_planes.planes[k].id),
                "label": gt_planes.planes[k].label,
                "area_m2": round(float(area[k]), 2),
                "covered": round(float(mine.mean()), 4),
                "largest_patch": round(float(counts.max() / len(s)), 4) if counts.size else 0.0,
                "patches": int(pids.size),
            }
        )
    return rows


def gt_plane_areas(gt_mesh, gt_face_plane, n_planes: int) -> np.ndarray:
    """(K,) area of each GT plane's faces in the GT mesh."""
    fa = 0.5 * np.linalg.norm(face_normals(gt_mesh.vertices, gt_mesh.faces), axis=1)
    on = gt_face_plane >= 0
    return np.bincount(gt_face_plane[on], weights=fa[on], minlength=n_planes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--planes", default="gt_planes.json")
    ap.add_argument("--out")
    ap.add_argument("--workers", type=int)
    a = ap.parse_args()
    d = Path(a.scene)
    mesh = load_mesh(d / "recon_mesh.ply")
    gt = load_mesh(d / "gt_mesh.ply")
    planes = read_planes(d / a.planes)
    gt_planes = read_planes(d / "gt_planes.json")
    gt_face_plane = np.load(d / "gt_face_plane.npy").astype(np.int64)
    t0 = time.perf_counter()
    res = refine(mesh, planes, run=RunOptions(workers=a.workers))
    seconds = time.perf_counter() - t0
    if a.out:
        save_mesh(a.out, res.vertices, res.faces)
    ref = planar_reference(gt.vertices, gt.faces, gt_face_plane, gt_planes)
    q_in = mesh_quality(mesh, gt_planar=ref, radius=0.01)
    q_out = mesh_quality((res.vertices, res.faces), gt_planar=ref, radius=0.01)
    sm_in = scene_metrics(mesh, gt)
    sm_out = scene_metrics((res.vertices, res.faces), gt)
    cov = coverage(res, gt_planes, ref, gt_plane_areas(gt, gt_face_plane, len(gt_planes)), mesh)
    fn = face_normals(res.vertices, res.faces)
    out = {
        "scene": str(d),
        "planes": a.planes,
        "vertices": [q_in["vertices"], q_out["vertices"]],
        "planar_vertices": [q_in["planar_vertices"], q_out["planar_vertices"]],
        "planar_vertices_ratio": round(q_out["planar_vertices"] / max(q_in["planar_vertices"], 1), 4),
        "normal_consistency": [round(q_in["normal_consistency"], 4), round(q_out["normal_consistency"], 4)],
        "planar_rms_area_mm": [round(1000 * q_in["planar_rms_area"], 2), round(1000 * q_out["planar_rms_area"], 2)],
        "open_edges": [q_in["open_edges"], q_out["open_edges"]],
        "non_manifold_edges": [q_in["non_manifold_edges"], q_out["non_manifold_edges"]],
        "fscore@5cm": [round(sm_in["fscore@5cm"], 4), round(sm_out["fscore@5cm"], 4)],
        "fscore@2cm": [round(sm_in["fscore@2cm"], 4), round(sm_out["fscore@2cm"], 4)],
        "patches_refined": res.n_patches_refined,
        "patches_skipped": res.n_patches_skipped,
        "big_planes": cov,
        "big_planes_covered_min": min((c["covered"] for c in cov), default=1.0),
        "big_planes_largest_patch_min": min((c["largest_patch"] for c in cov), default=1.0),
        "seconds": round(seconds, 2),
        "degenerate_faces": int((np.linalg.norm(fn, axis=1) == 0).sum()),
    }
    for c in cov:
        print(
            f"  {c['label']:<24} {c['area_m2']:>6.2f} m²  covered {c['covered']:.3f}  largest patch "
            f"{c['largest_patch']:.3f}  patches {c['patches']}"
        )
    for key in ("vertices", "planar_vertices", "planar_vertices_ratio", "normal_consistency", "planar_rms_area_mm"):
        print(f"{key:<22} {out[key]}")
    for key in ("open_edges", "non_manifold_edges", "fscore@5cm", "fscore@2cm", "patches_refined", "patches_skipped"):
        print(f"{key:<22} {out[key]}")
    print(f"seconds                {out['seconds']}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
