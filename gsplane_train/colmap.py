"""COLMAP sparse models (text and binary) as datasets: cameras, posed images and 3D points.

Only pinhole projection is modelled: COLMAP's radial/OpenCV models are read with their
distortion ignored (a warning says so; undistort with ``colmap image_undistorter`` first);
fisheye models are refused.  When the model holds no 3D points they are triangulated from the
2D observations' shared point ids, or back-projected from depth maps, and ``Dataset.notes`` says so.
The writer of the synthetic scenes' models is ``planemesh.synth.colmap``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from planemesh.camera import rotation_from_quaternion

from .data import Dataset, View, attach_files, backproject_depths, check_points, pinhole_camera, scene_depth_scale
from .errors import DatasetError

__all__ = ["read_colmap", "COLMAP_MODELS"]

# COLMAP camera models: id -> (name, number of parameters)
COLMAP_MODELS = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
}


def _text_lines(path: Path) -> list[str]:
    """The lines of a COLMAP text file (a regular UTF-8 file), or a DatasetError naming it."""
    if not path.is_file():
        raise DatasetError(f"{path}: not a regular file")
    try:
        return path.read_bytes().decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a COLMAP text file (byte {exc.start} is not UTF-8 text)") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from None


def _pose(q, t, where: str) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` of a COLMAP pose; a zero or non-finite quaternion or translation is refused."""
    q = np.asarray(q, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-6:
        raise DatasetError(f"{where}: quaternion {q.tolist()} is zero or not finite")
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise DatasetError(f"{where}: translation {t.tolist()} is not finite")
    return rotation_from_quaternion(q), t


def _read_colmap_text(sparse: Path):
    cams, images, points = {}, [], {}
    for ln, line in enumerate(_text_lines(sparse / "cameras.txt"), 1):
        if not line.strip() or line.startswith("#"):
            continue
        f = line.split()
        where = f"{sparse / 'cameras.txt'}:{ln}"
        try:
            cams[int(f[0])] = pinhole_camera(f[1], int(f[2]), int(f[3]), f[4:], where)
        except (IndexError, ValueError) as exc:
            if isinstance(exc, DatasetError):
                raise
            raise DatasetError(f"{where}: cannot parse camera line: {exc}") from None
    lines = [ln for ln in _text_lines(sparse / "images.txt") if not ln.startswith("#")]
    for k in range(0, len(lines), 2):
        if not lines[k].strip():
            continue
        f = lines[k].split()
        where = f"{sparse / 'images.txt'}: image line {k // 2 + 1}"
        try:
            q, t, cam_id, name = [float(x) for x in f[1:5]], [float(x) for x in f[5:8]], int(f[8]), " ".join(f[9:])
            obs = lines[k + 1].split() if k + 1 < len(lines) else []
            xy = np.array(obs, dtype=np.float64).reshape(-1, 3) if obs else np.zeros((0, 3))
        except (IndexError, ValueError) as exc:
            raise DatasetError(f"{where}: cannot parse: {exc}") from None
        images.append((name, q, t, cam_id, xy[:, :2], xy[:, 2].astype(np.int64)))
    pts_file = sparse / "points3D.txt"
    if pts_file.exists():
        for ln, line in enumerate(_text_lines(pts_file), 1):
            if not line.strip() or line.startswith("#"):
                continue
            f = line.split()
            try:
                if len(f) < 8:
                    raise ValueError(f"{len(f)} values, expected ID X Y Z R G B ERROR [TRACK]")
                xyz, rgb = [float(x) for x in f[1:4]], [int(x) for x in f[4:7]]
                if not all(0 <= c <= 255 for c in rgb):
                    raise ValueError(f"colour {rgb} out of 0..255")
                points[int(f[0])] = (xyz, rgb)
            except (IndexError, ValueError) as exc:
                raise DatasetError(f"{pts_file}:{ln}: cannot parse point line: {exc}") from None
    return cams, images, points


class _Binary:
    """A little-endian reader over one COLMAP binary file that refuses counts the file cannot hold."""

    def __init__(self, path: Path):
        if not path.is_file():
            raise DatasetError(f"{path}: not a regular file")
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def take(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise DatasetError(f"{self.path}: truncated COLMAP binary model")
        vals = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return vals

    def count(self, record_size: int) -> int:
        """A record count, checked against the bytes left (each record at least ``record_size``)."""
        (n,) = self.take("Q")
        if n * record_size > len(self.data) - self.pos:
            raise DatasetError(f"{self.path}: {n} records cannot fit in the file (truncated or not a COLMAP model)")
        return n

    def array(self, dtype, n: int) -> np.ndarray:
        dt = np.dtype(dtype)
        if n * dt.itemsize > len(self.data) - self.pos:
            raise DatasetError(f"{self.path}: truncated COLMAP binary model")
        out = np.frombuffer(self.data, dt, n, self.pos)
        self.pos += n * dt.itemsize
        return out

    def name(self) -> str:
        end = self.data.find(b"\x00", self.pos)
        if end < 0:
            raise DatasetError(f"{self.path}: truncated COLMAP binary model (unterminated image name)")
        try:
            s = self.data[self.pos : end].decode("utf-8")
        except UnicodeDecodeError:
            raise DatasetError(f"{self.path}: image name is not UTF-8") from None
        self.pos = end + 1
        return s


def _read_colmap_binary(sparse: Path):
    cams, images, points = {}, [], {}
    f = _Binary(sparse / "cameras.bin")
    for _ in range(f.count(24)):
        cam_id, model_id, w, h = f.take("iiQQ")
        if model_id not in COLMAP_MODELS:
            raise DatasetError(f"{f.path}: unknown camera model id {model_id}")
        model, n = COLMAP_MODELS[model_id]
        cams[cam_id] = pinhole_camera(model, w, h, f.take("d" * n), str(f.path))
    f = _Binary(sparse / "images.bin")
    for _ in range(f.count(73)):
        vals = f.take("i" + "d" * 7 + "i")
        nm = f.name()
        (n2,) = f.take("Q")
        obs = f.array([("x", "<f8"), ("y", "<f8"), ("id", "<i8")], n2)
        xy = np.stack([obs["x"], obs["y"]], axis=1) if n2 else np.zeros((0, 2))
        images.append((nm, vals[1:5], vals[5:8], vals[8], xy, obs["id"].astype(np.int64)))
    if (sparse / "points3D.bin").exists():
        f = _Binary(sparse / "points3D.bin")
        for _ in range(f.count(43)):
            pid, x, y, z, r, g, b, _err, n_track = f.take("QdddBBBdQ")
            f.array("<i4", 2 * n_track)
            points[pid] = ([x, y, z], [r, g, b])
    return cams, images, points


def read_colmap(root: str | Path, *, depth_scale: float | None = None) -> Dataset:
    """Read a COLMAP dataset: ``root/sparse/0`` (or ``root/sparse``) text or binary, images in ``root/images``."""
    root = Path(root)
    sparse = next((s for s in (root / "sparse" / "0", root / "sparse", root) if _has_model(s)), None)
    if sparse is None:
        raise DatasetError(f"{root}: no COLMAP model (sparse/0/cameras.txt|bin, images.txt|bin)")
    binary = not (sparse / "cameras.txt").exists()
    cams, images, points = _read_colmap_binary(sparse) if binary else _read_colmap_text(sparse)
    if not images:
        raise DatasetError(f"{sparse}: the model lists no images")
    notes: list[str] = []
    image_dir = root / "images"
    views = []
    for name, q, t, cam_id, _xy, _ids in sorted(images, key=lambda im: im[0]):
        if cam_id not in cams:
            raise DatasetError(f"{sparse}: image {name} refers to camera {cam_id}, which is not in the model")
        cam, ip, dp, np_ = attach_files(root, image_dir, name, cams[cam_id], notes)
        R, t_ = _pose(q, t, f"{sparse}: image {name}")
        views.append(View(name, cam, R, t_, ip, dp, np_))
    scale = depth_scale or scene_depth_scale(root)
    if points:
        ids = sorted(points)
        xyz = np.array([points[i][0] for i in ids], dtype=np.float64)
        rgb = np.array([points[i][1] for i in ids], dtype=np.uint8)
    else:
        xyz, rgb = _points_without_model(root, views, images, cams, scale, notes)
    ds = Dataset(root, views, xyz, rgb, "colmap-binary" if binary else "colmap-text", scale, notes)
    check_points(ds)
    return ds


def _has_model(folder: Path) -> bool:
    return any((folder / f"cameras{e}").exists() and (folder / f"images{e}").exists() for e in (".txt", ".bin"))


def _points_without_model(root, views, images, cams, depth_scale, notes):
    """Triangulate shared 2D observations (DLT), else back-project depth maps."""
    tracks: dict[int, list[tuple[int, np.ndarray]]] = {}
    by_name = {v.name: k for k, v in enumerate(views)}
    for name, _q, _t, _c, xy, ids in images:
        for p, i in zip(xy, ids):
            if i >= 0:
                tracks.setdefault(int(i), []).append((by_name[name], p))
    multi = {i: tr for i, tr in tracks.items() if len(tr) >= 2}
    if multi:
        xyz = _triangulate(views, multi)
        notes.append(f"no 3D points in the model: {len(xyz)} triangulated from shared 2D observations")
        return xyz, np.full((len(xyz), 3), 128, dtype=np.uint8)
    if any(v.depth_path is not None for v in views):
        ds = Dataset(root, views, np.zeros((0, 3)), np.zeros((0, 3), np.uint8), "", depth_scale)
        xyz, rgb = backproject_depths(ds)
        notes.append(f"no 3D points in the model: {len(xyz)} back-projected from depth maps")
        return xyz, rgb
    return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)


def _triangulate(views, tracks) -> np.ndarray:
    out = []
    for _pid, tr in sorted(tracks.items()):
        rows = []
        for k, (u, v) in tr:
            vw = views[k]
            P = vw.camera.K @ np.c_[vw.R, vw.t]
            rows += [u * P[2] - P[0], v * P[2] - P[1]]
        _, _, vt = np.linalg.svd(np.array(rows))
        X = vt[-1]
        if abs(X[3]) > 1e-12:
            out.append(X[:3] / X[3])
    return np.array(out, dtype=np.float64).reshape(-1, 3)
