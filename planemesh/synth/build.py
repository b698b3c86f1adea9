"""Building a benchmark scene: GT mesh and planes, the TSDF reconstruction, sparse points and the
posed-image dataset (COLMAP text, RGB, depth and normal maps)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..planes import Plane, PlaneSet, spread_basis
from ..topology import compact_vertices
from .colmap import write_colmap_text
from .gt import gt_mesh
from .room import NOISE_PRESETS, Scene, plane_table
from .tsdf import tsdf_mesh
from .views import make_cameras, render_view, shade, visible

__all__ = ["BuiltScene", "build_scene"]


@dataclass
class BuiltScene:
    """Everything :func:`build_scene` made (also written to disk when ``out`` is given)."""

    scene: Scene
    cameras: list
    gt_vertices: np.ndarray
    gt_faces: np.ndarray
    gt_face_plane: np.ndarray
    gt_planes: PlaneSet
    recon_vertices: np.ndarray
    recon_faces: np.ndarray
    points: np.ndarray
    point_plane: np.ndarray
    meta: dict = field(default_factory=dict)


def _sparse_points(cams, views, rng, points_per_view: int):
    """SfM-like points: random pixels per view, kept where another view sees them too (depth test).

    Returns ``(points (P, 3), plane table index (P,), observed (P, V), uv (P, V, 2))``.
    """
    pts, pplane = [], []
    for cam, (depth, _n, _s, plane) in zip(cams, views):
        pix = rng.choice(depth.size, points_per_view, replace=False)
        dirs, zc = cam.world_rays()
        p = cam.centre + (depth.ravel()[pix] / zc[pix])[:, None] * dirs[pix]
        p = p + rng.normal(0, 0.002, p.shape)
        pts.append(p)
        pplane.append(plane.ravel()[pix])
    pts = np.vstack(pts)
    pplane = np.concatenate(pplane)
    seen_by = np.zeros((len(pts), len(cams)), dtype=bool)
    uv_all = np.zeros((len(pts), len(cams), 2))
    for k, (cam, (depth, *_)) in enumerate(zip(cams, views)):
        pc = pts @ cam.R.T + cam.t
        zc = pc[:, 2]
        u = cam.fx * pc[:, 0] / np.maximum(zc, 1e-9) + cam.cx
        v = cam.fy * pc[:, 1] / np.maximum(zc, 1e-9) + cam.cy
        inside = (zc > 0.1) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        ui = np.clip(u.astype(np.int64), 0, cam.width - 1)
        vi = np.clip(v.astype(np.int64), 0, cam.height - 1)
        seen_by[:, k] = inside & (np.abs(depth[vi, ui] - zc) < 0.01 + 0.01 * zc)
        uv_all[:, k] = np.stack([u, v], axis=1)
    keep = seen_by.sum(axis=1) >= 2
    return pts[keep], pplane[keep], seen_by[keep], uv_all[keep]


def _gt_planes(planes, gv, gf, gfp, pts, pplane, voxel):
    """GT planes: the planar faces present in the GT mesh, member points the sparse points on them.
    Returns ``(PlaneSet, face plane ids, point plane ids)`` in the new ids (-1 none)."""
    present = np.unique(gfp[gfp >= 0])
    plane_list, id_of = [], {}
    for new_id, k in enumerate(present):
        p = planes[k]
        member = pts[pplane == k]
        basis = spread_basis(gv[gf[gfp == k][:, 0]])
        plane_list.append(
            Plane(
                id=new_id,
                normal=p["normal"],
                offset=float(p["offset"]),
                basis=basis,
                points=member if len(member) else None,
                label=p["label"],
                supportive=bool(p["supportive"]),
            )
        )
        id_of[k] = new_id
    remap = np.full(len(planes), -1, dtype=np.int64)
    for k, i in id_of.items():
        remap[k] = i
    gfp = np.where(gfp >= 0, remap[np.maximum(gfp, 0)], -1)
    point_plane = np.where(pplane >= 0, remap[np.maximum(pplane, 0)], -1)
    return PlaneSet(plane_list, voxel_size=voxel), gfp, point_plane


def present_table_ids(gfp_table: np.ndarray) -> np.ndarray:
    """Plane-table indices that have faces in the GT mesh."""
    return np.unique(gfp_table[gfp_table >= 0])


def twin_planes(table: list[dict], gt_planes: PlaneSet, present: np.ndarray, *, angle_deg: float = 0.5) -> list[dict]:
    """The hidden planar faces coplanar with a visible GT plane and facing the other way, as plane
    records (``normal``, ``offset``, ``label``, and ``twin_of``: the visible plane's GT id)."""
    visible = {int(k): i for i, k in enumerate(present.tolist())}
    out = []
    cos = np.cos(np.radians(angle_deg))
    for k, rec in enumerate(table):
        if k in visible:
            continue
        n, d = np.asarray(rec["normal"], float), float(rec["offset"])
        for kv, gid in visible.items():
            nv, dv = np.asarray(table[kv]["normal"], float), float(table[kv]["offset"])
            if n @ nv <= -cos and abs(d + dv) <= 1e-6:
                out.append({"normal": n.tolist(), "offset": d, "label": f"{rec['label']}_hidden", "twin_of": gid})
                break
    return out


def build_scene(
    scene: Scene,
    *,
    voxel: float,
    n_views: int,
    out: str | Path | None = None,
    width: int = 320,
    height: int = 240,
    gt_res: float | None = None,
    points_per_view: int = 400,
    images: bool = True,
    seed: int = 0,
    noise: dict | None = None,
    twins: bool = False,
    maps: bool = True,
) -> BuiltScene:
    """Make the GT mesh and planes, the TSDF reconstruction and (with ``out``) the posed-image dataset.

    ``noise``: the reconstruction's depth noise, ``white`` (m), ``quad`` (per m², grows with depth
    squared) and ``bias`` (amplitude of the smooth per-view bias, m); 2 mm, 0 and 2 mm by default;
    ``warp`` and ``scale`` as :func:`~planemesh.synth.tsdf.tsdf_mesh` takes them (see
    :func:`~planemesh.synth.room.noise_preset`).  ``twins``: also ``gt_planes_twins.json``, the GT
    planes plus the hidden faces that are coplanar with a visible one and face the other way (a box's
    bottom on the table, a cabinet's on the floor, the legs' tops under a table top): a planes file
    that lists both sides of a surface, as real ones do.  ``maps=False``: an RGB-only export (images,
    COLMAP text with the sparse points, no ``depths/`` or ``normals/``), as an ordinary COLMAP run gives.
    """
    rng = np.random.default_rng(seed + 99)
    planes = plane_table(scene)
    cams = make_cameras(scene, n_views, width=width, height=height, seed=seed)
    views = [render_view(scene, c, planes) for c in cams]
    noise = NOISE_PRESETS["default"] | (noise or {})
    rv, rf = tsdf_mesh(scene, cams, voxel=voxel, seed=seed, depths=[v[0] for v in views], **noise)
    gv, gf, gfp = gt_mesh(scene, res=gt_res or max(voxel, 0.01), planes=planes)
    # visibility culling (as NeuralRecon's evaluation): keep GT faces some camera saw
    tri = gv[gf]
    seen = visible(tri.mean(axis=1), np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), cams, views)
    gf, gfp = gf[seen], gfp[seen]
    gv, gf, _ = compact_vertices(gv, gf)
    pts, pplane, seen_by, uv_all = _sparse_points(cams, views, rng, points_per_view)
    gfp_table = gfp.copy()
    gt_planes, gfp, point_plane = _gt_planes(planes, gv, gf, gfp, pts, pplane, voxel)
    meta = {
        "scene": scene.to_dict(),
        "voxel": voxel,
        "n_views": n_views,
        "width": width,
        "height": height,
        "noise": noise,
        "gt_vertices": int(len(gv)),
        "recon_vertices": int(len(rv)),
        "points": int(len(pts)),
        "depth_png_scale": 1000.0,
        "normals": "float16 .npy, camera frame, OpenCV axes (x right, y down, z forward), unit, facing the camera",
    }
    built = BuiltScene(scene, cams, gv, gf, gfp, gt_planes, rv, rf, pts, point_plane, meta)
    if twins:
        built.meta["twin_planes"] = twin_planes(planes, gt_planes, present_table_ids(gfp_table))
    if out is not None:
        _write_dataset(Path(out), built, views, seen_by, uv_all, images=images, maps=maps)
    return built


def _with_twins(gt_planes: PlaneSet, twins: list[dict]) -> PlaneSet:
    """The GT planes plus the hidden twins (no member points: nothing of them is seen)."""
    first = int(gt_planes.ids.max()) + 1 if len(gt_planes) else 0
    extra = [Plane(id=first + i, normal=t["normal"], offset=t["offset"], label=t["label"]) for i, t in enumerate(twins)]
    return PlaneSet(list(gt_planes.planes) + extra, voxel_size=gt_planes.voxel_size)


def _write_dataset(out: Path, built: BuiltScene, views, seen_by, uv_all, *, images: bool, maps: bool = True) -> None:
    """The scene on disk: meshes, planes, per-view images and maps, the COLMAP model, ``scene.json``."""
    from ..io import save_mesh
    from ..planes import write_planes
    from ..render import write_png

    out.mkdir(parents=True, exist_ok=True)
    cams, pts = built.cameras, built.points
    save_mesh(out / "gt_mesh.ply", built.gt_vertices, built.gt_faces)
    save_mesh(out / "recon_mesh.ply", built.recon_vertices, built.recon_faces)
    write_planes(built.gt_planes, out / "gt_planes.json")
    if "twin_planes" in built.meta:
        write_planes(_with_twins(built.gt_planes, built.meta["twin_planes"]), out / "gt_planes_twins.json")
    np.save(out / "gt_face_plane.npy", built.gt_face_plane.astype(np.int32))
    colors = np.full((len(pts), 3), 128, dtype=np.int64)
    if images:
        for k, (cam, (depth, normal, solid, _plane)) in enumerate(zip(cams, views)):
            rgb = shade(built.scene, cam, depth, normal, solid)
            write_png(out / "images" / f"{k:04d}.png", rgb)
            if maps:
                mm = np.clip(np.round(depth * 1000), 0, 65535).astype(np.uint16)
                write_png(out / "depths" / f"{k:04d}.png", mm)
                n_cam = normal.reshape(-1, 3) @ cam.R.T
                (out / "normals").mkdir(exist_ok=True)
                np.save(out / "normals" / f"{k:04d}.npy", n_cam.reshape(cam.height, cam.width, 3).astype(np.float16))
            ids = np.flatnonzero(seen_by[:, k])
            ui = np.clip(uv_all[ids, k, 0].astype(np.int64), 0, cam.width - 1)
            vi = np.clip(uv_all[ids, k, 1].astype(np.int64), 0, cam.height - 1)
            colors[ids] = rgb[vi, ui]
    names = [f"{k:04d}.png" for k in range(len(cams))]
    write_colmap_text(out / "sparse" / "0", cams, names, pts, colors, seen_by, uv_all)
    np.save(out / "points_plane.npy", built.point_plane.astype(np.int32))
    (out / "scene.json").write_text(json.dumps(built.meta, indent=1) + "\n")
