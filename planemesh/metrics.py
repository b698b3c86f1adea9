"""Evaluation: scene-wise and planar-wise geometry metrics, and mesh quality.

Scene-wise metrics follow the protocol of NeuralRecon / PlanarRecon (``eval_mesh``
in NeuralRecon's ``tools/evaluation_utils.py``, used by PlanarRecon, Xie et al.
2022, and by GSPlane Table 1): points of both meshes are voxel-downsampled at
2 cm (mean of the points in each voxel), matched by nearest neighbour both ways;
Accuracy = mean pred->GT distance, Completion = mean GT->pred distance,
Precision / Recall = fraction of those distances under a threshold (5 cm), and
F-score = 2PR / (P + R).  We also report them at 2 cm, where planar errors show.

Choices (documented, and different from NeuralRecon where said):

- Points are **uniform surface samples** (about one per (voxel/2)² of area, plus
  every vertex), not the PLY vertices NeuralRecon reads: a refined mesh has few
  vertices on large flat triangles, and vertex-based completion would punish
  exactly the sparsity refinement aims for.  ``sampling="vertices"`` gives the
  original behaviour.
- No visibility culling of the GT (NeuralRecon crops GT to what the cameras saw);
  crop meshes beforehand if needed.

Planar-wise metrics follow AirPlanes (Watson et al., CVPR 2024,
``benchmarks/meshing.py``): ~200k points are sampled on the planes-only GT mesh and
on the prediction's planar faces, each carrying its plane id; the top-k GT planes
by sample count are kept; each GT plane is matched to the predicted plane with the
lowest mean GT->pred distance; Fidelity = mean GT->pred distance and Accuracy =
mean pred->GT distance over the match, both weighted by GT sample count across
planes; Chamfer = (Fidelity + Accuracy) / 2; reported in cm.

Mesh quality: vertex and face counts, planar vertices, RMS and max distance of
planar vertices to their plane, area-weighted normal consistency of planar faces,
open and non-manifold edges, degenerate and self-intersecting faces.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import InvalidMeshError, LimitError
from .intersections import self_intersecting_count
from .io import as_mesh_arrays
from .limits import limit
from .planes import PlaneSet
from .testing import degenerate_face_count, sample_surface
from .topology import build_topology, face_normals

__all__ = [
    "voxel_downsample",
    "scene_metrics",
    "planar_metrics",
    "face_plane_labels",
    "mesh_quality",
    "planes_only_mesh",
    "sample_labelled",
    "evaluate",
    "planar_reference",
]


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Mean of the points in each occupied voxel (as Open3D's ``voxel_down_sample``)."""
    if len(points) == 0:
        return points.reshape(0, 3)
    key = np.floor(points / voxel).astype(np.int64)
    key -= key.min(axis=0)
    dims = key.max(axis=0) + 1
    if float(np.prod(dims.astype(np.float64))) < 2.0**62:
        # one int64 per voxel: a 1-D unique is several times faster than unique over rows
        flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
        _, inv = np.unique(flat, return_inverse=True)
    else:
        _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    count = np.bincount(inv)
    out = np.stack([np.bincount(inv, weights=points[:, c]) for c in range(3)], axis=1)
    return out / count[:, None]


def _points(mesh, sampling: str, spacing: float, seed: int) -> np.ndarray:
    v, f = as_mesh_arrays(mesh)
    if sampling == "vertices":
        return v[np.unique(f)] if len(f) else v
    if sampling == "surface":
        return sample_surface(v, f, spacing, seed=seed) if len(f) else v
    raise ValueError(f"sampling: expected 'surface' or 'vertices', got {sampling!r}")


def scene_metrics(
    pred,
    gt,
    *,
    thresholds: tuple = (0.05, 0.02),
    voxel: float = 0.02,
    sampling: str = "surface",
    seed: int = 0,
) -> dict:
    """Scene-wise Accuracy, Completion, Precision, Recall and F-score (NeuralRecon protocol).

    Parameters
    ----------
    pred, gt : mesh-like (Trimesh, MeshData or (vertices, faces))
    thresholds : tuple of float
        Distance thresholds for precision/recall/F (metres); the first is the headline one.
    voxel : float
        Down-sampling voxel (2 cm in the protocol).
    sampling : {"surface", "vertices"}

    Returns
    -------
    dict
        ``acc``, ``comp``, ``chamfer`` and, per threshold ``t`` in cm, ``prec@t``, ``recall@t``, ``fscore@t``.
    """
    # the same sampling seed on both sides: identical meshes get identical samples
    p = voxel_downsample(_points(pred, sampling, voxel / 2, seed), voxel)
    g = voxel_downsample(_points(gt, sampling, voxel / 2, seed), voxel)
    if len(p) == 0 or len(g) == 0:
        raise ValueError("pred/gt: a mesh without points cannot be evaluated")
    d1 = cKDTree(g).query(p, k=1)[0]  # pred -> gt
    d2 = cKDTree(p).query(g, k=1)[0]  # gt -> pred
    out = {"acc": float(d1.mean()), "comp": float(d2.mean()), "chamfer": float((d1.mean() + d2.mean()) / 2)}
    for t in thresholds:
        prec = float((d1 < t).mean())
        rec = float((d2 < t).mean())
        tag = f"{100 * t:g}cm"
        out[f"prec@{tag}"] = prec
        out[f"recall@{tag}"] = rec
        out[f"fscore@{tag}"] = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    out["n_points_pred"], out["n_points_gt"] = int(len(p)), int(len(g))
    return out


def face_plane_labels(vertices: np.ndarray, faces: np.ndarray, planes: PlaneSet, *, tol: float) -> np.ndarray:
    """(M,) plane index of faces whose three vertices lie within ``tol`` of one plane, else -1.

    When a face is within ``tol`` of several planes the nearest (by max vertex distance) wins.
    """
    m = len(faces)
    out = np.full(m, -1, dtype=np.int64)
    if m == 0 or len(planes) == 0:
        return out
    best = np.full(m, np.inf)
    tri = vertices[faces]
    for k, p in enumerate(planes):
        d = np.abs(tri @ p.normal + p.offset).max(axis=1)
        take = (d <= tol) & (d < best)
        out[take] = k
        best[take] = d[take]
    return out


def sample_labelled(vertices, faces, labels, n_samples: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """About ``n_samples`` area-uniform samples on faces with ``labels >= 0``, with their labels."""
    rng = np.random.default_rng(seed)
    keep = np.flatnonzero(labels >= 0)
    if keep.size == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    area = 0.5 * np.linalg.norm(face_normals(vertices, faces[keep]), axis=1)
    total = area.sum()
    if total <= 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    count = rng.poisson(area / total * n_samples)
    owner = np.repeat(keep, count)
    r1, r2 = rng.random(owner.size), rng.random(owner.size)
    s = np.sqrt(r1)
    t = vertices[faces[owner]]
    pts = (1 - s)[:, None] * t[:, 0] + (s * (1 - r2))[:, None] * t[:, 1] + (s * r2)[:, None] * t[:, 2]
    return pts, labels[owner]


def planar_metrics(
    pred_points: np.ndarray,
    pred_labels: np.ndarray,
    gt_points: np.ndarray,
    gt_labels: np.ndarray,
    *,
    k: int = 20,
    max_points_per_plane: int = 20000,
) -> dict:
    """AirPlanes planar-wise Fidelity, Accuracy and Chamfer (in cm) on the top-``k`` GT planes.

    Parameters
    ----------
    pred_points, gt_points : (P, 3) float
        Samples on the planar faces of the prediction / planes-only GT mesh.
    pred_labels, gt_labels : (P,) int
        Their plane ids.
    k : int
        Number of largest GT planes (by sample count) evaluated.
    """
    if len(gt_points) == 0:
        raise ValueError("gt: no planar samples to evaluate")
    if len(pred_points) == 0:
        return {
            "k": k,
            "fidelity_cm": float("inf"),
            "accuracy_cm": float("inf"),
            "chamfer_cm": float("inf"),
            "n_gt_planes": 0,
        }
    rng = np.random.default_rng(0)
    gt_ids, gt_count = np.unique(gt_labels, return_counts=True)
    top = gt_ids[np.argsort(-gt_count, kind="stable")[:k]]
    pred_ids = np.unique(pred_labels)

    def subset(points, labels, i):
        sel = np.flatnonzero(labels == i)
        if sel.size > max_points_per_plane:
            sel = rng.choice(sel, max_points_per_plane, replace=False)
        return points[sel]

    pred_sets = {i: subset(pred_points, pred_labels, i) for i in pred_ids}
    pred_trees = {i: cKDTree(p) for i, p in pred_sets.items()}
    fid, acc, weight = [], [], []
    for g in top:
        gp = subset(gt_points, gt_labels, g)
        best_id, best_d = None, np.inf
        for i, tree in pred_trees.items():
            d = float(tree.query(gp, k=1)[0].mean())
            if d < best_d:
                best_id, best_d = i, d
        acc_d = float(cKDTree(gp).query(pred_sets[best_id], k=1)[0].mean())
        fid.append(best_d)
        acc.append(acc_d)
        weight.append(int((gt_labels == g).sum()))
    w = np.asarray(weight, float)
    f = float(np.average(fid, weights=w)) * 100
    a = float(np.average(acc, weights=w)) * 100
    return {"k": k, "fidelity_cm": f, "accuracy_cm": a, "chamfer_cm": (f + a) / 2, "n_gt_planes": int(len(top))}


def mesh_quality(
    mesh,
    *,
    planes: PlaneSet | None = None,
    tol: float | None = None,
    gt_planar: tuple | None = None,
    radius: float = 0.02,
) -> dict:
    """Vertex/face counts, topology defects and planarity of a mesh.

    Planarity is measured one of two ways:

    - ``gt_planar = (points, labels, planes)``: samples of the GT planes with their
      plane index into ``planes``.  A vertex (face) is *planar* when the nearest GT
      planar sample is within ``radius`` of it (of its centroid); its error is the
      distance to that sample's GT plane.  This works for any mesh (also for peers
      that know nothing of planes) and is what the benchmark uses.
    - ``planes`` (+ ``tol``): vertices of faces lying within ``tol`` of a plane.

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``open_edges``, ``non_manifold_edges``, ``degenerate_faces``,
        ``self_intersecting_faces`` (faces passing through another: :mod:`planemesh.intersections`; None without the
        compiled kernels on a large mesh) and, when planarity is measured, ``planar_vertices``, ``planar_rms``, ``planar_max`` (over
        planar vertices), ``planar_rms_area`` (``gt_planar`` only: over uniform surface samples near
        the planes, so a sparse mesh is weighed by area, not by its few vertices) and
        ``normal_consistency`` (area-weighted mean |n_face . n_plane| over planar faces).
    """
    v, f = as_mesh_arrays(mesh)
    topo = build_topology(len(v), f)
    c = topo.edge_face_count
    out = {
        "vertices": int(len(np.unique(f))) if len(f) else 0,
        "faces": int(len(f)),
        "open_edges": int((c == 1).sum()),
        "non_manifold_edges": int((c > 2).sum()),
        "degenerate_faces": degenerate_face_count(v, f),
        "self_intersecting_faces": self_intersecting_count(v, f),
    }
    if len(f) == 0:
        return out
    fn = face_normals(v, f)
    area2 = np.linalg.norm(fn, axis=1)
    unit = fn / np.maximum(area2, 1e-300)[:, None]
    if gt_planar is not None:
        pts, labels, gplanes = gt_planar
        eq = gplanes.as_array()
        tree = cKDTree(pts)
        used = np.unique(f)
        dv, iv = tree.query(v[used], k=1, distance_upper_bound=radius)
        planar_v = np.isfinite(dv)
        lab = labels[iv[planar_v]]
        err = np.abs(np.einsum("ij,ij->i", v[used][planar_v], eq[lab, :3]) + eq[lab, 3])
        cent = v[f].mean(axis=1)
        df, jf = tree.query(cent, k=1, distance_upper_bound=radius)
        planar_f = np.isfinite(df)
        flab = labels[jf[planar_f]]
        cons = np.abs(np.einsum("ij,ij->i", unit[planar_f], eq[flab, :3]))
        wts = area2[planar_f]
        # area-weighted: uniform surface samples near the planes, without the vertices (which would
        # weigh a dense mesh by its vertex count again)
        samp = sample_surface(v, f, radius / 2, seed=3, with_vertices=False)
        ds, js = tree.query(samp, k=1, distance_upper_bound=radius)
        hit = np.isfinite(ds)
        slab = labels[js[hit]]
        serr = np.abs(np.einsum("ij,ij->i", samp[hit], eq[slab, :3]) + eq[slab, 3])
        out.update(
            {
                "planar_vertices": int(planar_v.sum()),
                "planar_rms": float(np.sqrt(np.mean(err**2))) if err.size else 0.0,
                "planar_max": float(err.max()) if err.size else 0.0,
                "planar_rms_area": float(np.sqrt(np.mean(serr**2))) if serr.size else 0.0,
                "normal_consistency": float(np.average(cons, weights=wts)) if wts.sum() > 0 else 1.0,
            }
        )
    elif planes is not None:
        tol = tol if tol is not None else 1e-6 * float(np.ptp(v, axis=0).max())
        lab = face_plane_labels(v, f, planes, tol=tol)
        on = lab >= 0
        eq = planes.as_array()
        vid = f[on].ravel()
        vlab = np.repeat(lab[on], 3)
        vid, first = np.unique(vid, return_index=True)
        vlab = vlab[first]
        err = np.abs(np.einsum("ij,ij->i", v[vid], eq[vlab, :3]) + eq[vlab, 3])
        cons = np.abs(np.einsum("ij,ij->i", unit[on], eq[lab[on], :3]))
        out.update(
            {
                "planar_vertices": int(vid.size),
                "planar_rms": float(np.sqrt(np.mean(err**2))) if err.size else 0.0,
                "planar_max": float(err.max()) if err.size else 0.0,
                "normal_consistency": float(np.average(cons, weights=area2[on])) if on.any() else 1.0,
            }
        )
    return out


def planar_reference(
    vertices,
    faces,
    face_labels,
    planes: PlaneSet,
    *,
    n_samples: int = 200_000,
    margin: float = 0.02,
    max_distance: float | None = None,
) -> tuple:
    """Samples of the interiors of labelled planar regions, for :func:`mesh_quality` ``gt_planar``.

    Samples on faces with ``face_labels >= 0``, less those within ``margin`` of another
    surface (and, with ``max_distance``, those farther than it from their plane).
    With a GT mesh and GT planes this measures planarity against the truth;
    with an input mesh and the planes it was refined with (``RefineResult.input_vertex_plane``
    turned into face labels) it measures every output, a peer's too, against those planes.
    """
    pts, lab = sample_labelled(vertices, faces, face_labels, n_samples, seed=1)
    if len(pts) == 0:
        return pts, lab, planes
    core = _plane_interiors(vertices, faces, face_labels, pts, lab, margin=margin)
    if max_distance is not None:
        eq = planes.as_array()
        core &= np.abs(np.einsum("ij,ij->i", pts, eq[lab, :3]) + eq[lab, 3]) <= max_distance
    return pts[core], lab[core], planes


def _plane_interiors(vertices, faces, labels, pts, pts_labels, *, margin: float, k: int = 64) -> np.ndarray:
    """Mask of planar samples farther than ``margin`` from any sample of another surface.

    The other surfaces are area-uniform samples of every face, thinned to one per label and
    voxel of ``margin / 4`` (so a small, densely sampled mesh is not checked over a smaller radius
    than a large one: every surface within the margin is seen, to a quarter of it).  Each sample
    looks at its ``k`` nearest; where all of those lie inside the margin it looks at all of them.
    """
    if margin <= 0 or len(pts) == 0:
        return np.ones(len(pts), dtype=bool)
    # every face sampled (labels shifted so that -1, "no plane", is sampled too)
    all_pts, all_lab = sample_labelled(vertices, faces, labels + 1, 4 * len(pts), seed=7)
    all_lab -= 1
    key = np.floor(all_pts / (margin / 4)).astype(np.int64)
    _, first = np.unique(np.c_[key, all_lab], axis=0, return_index=True)
    all_pts, all_lab = all_pts[first], all_lab[first]
    if len(all_pts) == 0:  # a mesh without area: no other surface anywhere
        return np.ones(len(pts), dtype=bool)
    tree = cKDTree(all_pts)
    k = min(k, len(all_pts))
    d, j = tree.query(pts, k=k, distance_upper_bound=margin)
    d, j = d.reshape(len(pts), k), j.reshape(len(pts), k)
    inside = np.isfinite(d)
    other = inside & (all_lab[np.minimum(j, len(all_lab) - 1)] != pts_labels[:, None])
    keep = ~other.any(axis=1)
    full = np.flatnonzero(keep & inside[:, -1])  # the k nearest are all inside: there may be more
    for i, near in zip(full, tree.query_ball_point(pts[full], margin)):
        keep[i] = bool(np.all(all_lab[near] == pts_labels[i]))
    return keep


def planes_only_mesh(vertices, faces, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The faces with a plane label, split per plane (no vertex shared by two planes).

    Returns ``(vertices, faces, vertex_colors (N,4) uint8, face_labels)`` with one
    distinct colour per plane, as the planar protocol needs.
    """
    from .render import plane_colors

    out_v, out_f, out_c, out_l = [], [], [], []
    offset = 0
    for k in np.unique(labels[labels >= 0]):
        fk = faces[labels == k]
        ids, inv = np.unique(fk.ravel(), return_inverse=True)
        out_v.append(vertices[ids])
        out_f.append(inv.reshape(-1, 3) + offset)
        rgb = plane_colors(np.array([k]))[0]
        out_c.append(np.tile(np.r_[rgb, 255].astype(np.uint8), (ids.size, 1)))
        out_l.append(np.full(len(fk), k, dtype=np.int64))
        offset += ids.size
    if not out_v:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 4), np.uint8), np.zeros(0, np.int64)
    return np.vstack(out_v), np.vstack(out_f), np.vstack(out_c), np.concatenate(out_l)


def evaluate(
    pred,
    gt,
    *,
    gt_planes: PlaneSet | None = None,
    pred_planes: PlaneSet | None = None,
    k: tuple = (20, 30),
    plane_tol: float = 0.01,
    planar_margin: float = 0.02,
    planar_radius: float = 0.01,
    n_planar_samples: int = 200_000,
    sampling: str = "surface",
    thresholds: tuple = (0.05, 0.02),
) -> dict:
    """All metrics of a prediction against a GT mesh (see the module docstring for protocols).

    Parameters
    ----------
    pred, gt : mesh-like
    gt_planes : PlaneSet, optional
        Planes of the GT mesh; GT faces within ``plane_tol`` of one form the planes-only GT.
        Enables planar-wise metrics (with ``pred_planes``) and planarity in mesh quality.
    pred_planes : PlaneSet, optional
        Planes of the prediction (e.g. the planes.json it was refined with).
    k : tuple of int
        Top-k GT planes for the planar-wise metrics.
    plane_tol : float
        Distance within which a face belongs to a plane (1 cm).
    planar_margin : float
        Mesh quality measures planarity on the GT planes' interiors: GT plane samples
        closer than this to another surface (a seam, an object) are left out, so the
        rounded seams every reconstruction has do not count as planar error.
    planar_radius : float
        A vertex (face centroid) within this distance of such a sample is planar.
    """
    vp, fp = as_mesh_arrays(pred, name="pred")
    vg, fg = as_mesh_arrays(gt, name="gt")
    for name, (v, f) in (("pred", (vp, fp)), ("gt", (vg, fg))):
        if len(f) == 0:
            raise InvalidMeshError(f"{name}: faces: a mesh without triangles cannot be evaluated")
        area = 0.5 * float(np.linalg.norm(face_normals(v, f), axis=1).sum())
        samples = area / 0.01**2 if sampling == "surface" else 0.0
        if not samples <= limit("PLANEMESH_MAX_SAMPLES"):
            raise LimitError(
                f"{name}: {area:.4g} square units of surface need {samples:,.0f} samples at the protocol's 1 cm "
                f"spacing, over the limit of {limit('PLANEMESH_MAX_SAMPLES'):,} (the protocol's lengths are metres: "
                "scale a mesh in other units; or raise PLANEMESH_MAX_SAMPLES=N)"
            )
    out = {
        "scene": scene_metrics((vp, fp), (vg, fg), thresholds=thresholds, sampling=sampling),
        "protocol": {"sampling": sampling, "voxel": 0.02, "plane_tol": plane_tol},
    }
    gt_planar = None
    if gt_planes is not None and len(gt_planes):
        glab = face_plane_labels(vg, fg, gt_planes, tol=plane_tol)
        # the same samples serve both: all of them for AirPlanes, their interiors for mesh quality
        gpts, glab_s = sample_labelled(vg, fg, glab, n_planar_samples, seed=1)
        core = _plane_interiors(vg, fg, glab, gpts, glab_s, margin=planar_margin) if len(gpts) else []
        gt_planar = (gpts[core], glab_s[core], gt_planes)
        if pred_planes is not None and len(pred_planes) and len(gpts):
            plab = face_plane_labels(vp, fp, pred_planes, tol=plane_tol)
            ppts, plab_s = sample_labelled(vp, fp, plab, n_planar_samples, seed=2)
            out["planar"] = {f"k{kk}": planar_metrics(ppts, plab_s, gpts, glab_s, k=kk) for kk in k}
    out["quality"] = {
        "pred": mesh_quality((vp, fp), gt_planar=gt_planar, radius=planar_radius),
        "gt": mesh_quality((vg, fg), gt_planar=gt_planar, radius=planar_radius),
    }
    return out
