"""NeRF / nerfstudio ``transforms*.json`` datasets (camera-to-world, OpenGL axes, converted to OpenCV)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from planemesh.io import read_json

from .data import (
    IMAGE_EXTENSIONS,
    Dataset,
    View,
    attach_files,
    backproject_depths,
    check_points,
    find_map,
    image_size,
    pinhole_camera,
    scene_depth_scale,
)
from .errors import DatasetError

__all__ = ["read_transforms"]


def read_transforms(path: str | Path, *, depth_scale: float | None = None) -> Dataset:
    """Read NeRF / nerfstudio ``transforms*.json`` (camera-to-world, OpenGL axes); several splits are joined."""
    path = Path(path)
    files = [path] if path.is_file() else sorted(path.glob("transforms*.json"))
    if not files:
        raise DatasetError(f"{path}: no transforms*.json")
    root = files[0].parent
    views, notes, ply = [], [], None
    gl_to_cv = np.diag([1.0, -1.0, -1.0])
    for f in files:
        doc = read_json(f, DatasetError)
        if not isinstance(doc, dict):
            raise DatasetError(f"{f}: expected a JSON object")
        ply = ply or doc.get("ply_file_path")
        frames = doc.get("frames")
        if not isinstance(frames, list):
            raise DatasetError(f"{f}: frames: expected a list")
        for i, fr in enumerate(frames):
            where = f"{f}: frames[{i}]"
            meta = {**doc, **fr}
            fp = fr.get("file_path")
            if not isinstance(fp, str):
                raise DatasetError(f"{where}.file_path: expected a string")
            ip = root / fp
            if not ip.suffix:
                ip = next((ip.with_suffix(e) for e in IMAGE_EXTENSIONS if ip.with_suffix(e).exists()), ip)
            if not ip.exists():
                raise DatasetError(f"{ip}: image listed in {where} is missing")
            size = image_size(ip)
            w = int(meta.get("w", size[0] if size else 0))
            h = int(meta.get("h", size[1] if size else 0))
            if "fl_x" in meta:
                fx = float(meta["fl_x"])
                fy = float(meta.get("fl_y", fx))
            elif "camera_angle_x" in meta:
                fx = fy = 0.5 * w / math.tan(0.5 * float(meta["camera_angle_x"]))
            else:
                raise DatasetError(f"{where}: no intrinsics (fl_x or camera_angle_x)")
            cam = pinhole_camera("PINHOLE", w, h, [fx, fy, meta.get("cx", w / 2), meta.get("cy", h / 2)], where)
            if size is not None and size != (w, h):
                cam, *_ = attach_files(root, ip.parent, ip.name, cam, notes)
            try:
                c2w = np.asarray(fr["transform_matrix"], dtype=np.float64)
            except (KeyError, ValueError, TypeError) as exc:
                raise DatasetError(f"{where}.transform_matrix: expected a 4x4 matrix ({exc})") from None
            if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)):
                raise DatasetError(f"{where}.transform_matrix: expected a 4x4 matrix of finite numbers")
            c2w = c2w[:3, :4]
            rc = c2w[:, :3] @ gl_to_cv  # camera-to-world rotation, OpenCV camera axes
            R = rc.T
            t = -R @ c2w[:, 3]
            stem = ip.stem
            dp = (
                root / fr["depth_file_path"]
                if "depth_file_path" in fr
                else find_map(root / "depths", stem, (".npy", ".png"))
            )
            npth = find_map(root / "normals", stem, (".npy", ".png"))
            views.append(View(ip.name, cam, R, t, ip, dp, npth))
    scale = depth_scale or scene_depth_scale(root)
    ds = Dataset(root, views, np.zeros((0, 3)), np.zeros((0, 3), np.uint8), "transforms", scale, notes)
    if ply:
        import trimesh

        pc = trimesh.load(root / ply, process=False)
        ds.points = np.asarray(pc.vertices, dtype=np.float64)
        col = getattr(getattr(pc, "visual", None), "vertex_colors", None)
        ds.colors = (
            np.asarray(col)[:, :3].astype(np.uint8)
            if col is not None and len(col) == len(ds.points)
            else np.full((len(ds.points), 3), 128, np.uint8)
        )
    elif any(v.depth_path is not None for v in views):
        ds.points, ds.colors = backproject_depths(ds)
        notes.append(f"no point cloud: {len(ds.points)} points back-projected from depth maps")
    check_points(ds)
    return ds
