"""Posed-image datasets: COLMAP sparse models (text and binary), NeRF/nerfstudio ``transforms*.json``
and the synthetic scenes of ``planemesh.scenes`` (COLMAP text plus ``scene.json``).

Conventions: a :class:`View` holds a world-to-camera pose ``x_cam = R @ x_world + t`` in OpenCV
axes (x right, y down, z forward), as COLMAP stores it; nerfstudio's camera-to-world OpenGL
matrices are converted on reading.  Per-view depth and normal maps are found next to the images,
by the image's stem, in ``depths/`` and ``normals/``:

- depth: ``.npy`` (metres, float) or 16-bit PNG (value / ``depth_scale`` metres; ``depth_scale``
  is 1000 unless the dataset's ``scene.json`` says otherwise or the caller passes it — TUM RGB-D
  uses 5000).  Zero means no measurement.
- normals: ``.npy`` ``[H, W, 3]`` or an 8/16-bit RGB PNG encoding ``n = 2 v / v_max - 1``; camera
  frame in OpenCV axes, as Metric3D writes them.  Normals are flipped to face the camera on use.

Only pinhole projection is modelled: COLMAP's radial/OpenCV models are read with their
distortion ignored (a warning says so; undistort with ``colmap image_undistorter`` first);
fisheye models are refused.  When the model holds no 3D points they are triangulated from the
2D observations' shared point ids, or back-projected from depth maps, and ``Dataset.notes`` says so.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import DatasetError

__all__ = [
    "Camera",
    "View",
    "Dataset",
    "load_dataset",
    "read_colmap",
    "read_transforms",
    "read_image",
    "read_normal_map",
]

log = logging.getLogger(__name__)

_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".JPG", ".JPEG", ".PNG", ".tif", ".tiff", ".bmp")
# COLMAP camera models: id -> (name, number of parameters)
_COLMAP_MODELS = {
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
_FISHEYE = {"OPENCV_FISHEYE", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE"}


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of one image size."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Camera(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


@dataclass(frozen=True, eq=False)
class View:
    """One posed image.  ``R [3, 3]``, ``t [3]``: world to camera (OpenCV axes)."""

    name: str
    camera: Camera
    R: np.ndarray
    t: np.ndarray
    image_path: Path | None = None
    depth_path: Path | None = None
    normal_path: Path | None = None

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``[N, 3]`` in this camera's frame."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``[N, 2]`` (x right, y down; pixel centres at integers + 0.5) and depths ``[N]``."""
        pc = self.to_camera(points)
        z = pc[:, 2]
        zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
        c = self.camera
        uv = np.stack([c.fx * pc[:, 0] / zs + c.cx, c.fy * pc[:, 1] / zs + c.cy], axis=1)
        return uv, z

    def rays(self) -> np.ndarray:
        """Camera-frame ray directions ``[H, W, 3]`` with z = 1, through the pixel centres."""
        c = self.camera
        u, v = np.meshgrid(np.arange(c.width) + 0.5, np.arange(c.height) + 0.5)
        return np.stack([(u - c.cx) / c.fx, (v - c.cy) / c.fy, np.ones_like(u)], axis=-1)


@dataclass(eq=False)
class Dataset:
    """A posed-image dataset and its sparse points.

    Attributes:
        root: the dataset folder.
        views: the posed images, in file order.
        points: ``[N, 3]`` float64 sparse 3D points (world frame).
        colors: ``[N, 3]`` uint8 point colours (grey when unknown).
        source: ``"colmap-text"``, ``"colmap-binary"``, ``"transforms"``.
        depth_scale: PNG depth units per metre.
        notes: what the reader had to make up (triangulated points, rescaled intrinsics, ...).
    """

    root: Path
    views: list[View]
    points: np.ndarray
    colors: np.ndarray
    source: str
    depth_scale: float = 1000.0
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.views)

    def image(self, k: int) -> np.ndarray:
        """RGB image ``[H, W, 3]`` uint8 of view ``k``."""
        v = self.views[k]
        if v.image_path is None:
            raise DatasetError(f"{self.root}: view {v.name} has no image file")
        img = read_image(v.image_path)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        img = img[..., :3]
        if img.dtype != np.uint8:
            img = (img.astype(np.float64) * (255.0 / max(float(img.max()), 1.0))).astype(np.uint8)
        _check_size(v, img.shape, v.image_path)
        return img

    def depth(self, k: int) -> np.ndarray | None:
        """Depth along the camera z axis ``[H, W]`` float64 metres (0 = unknown), or None."""
        v = self.views[k]
        if v.depth_path is None:
            return None
        if v.depth_path.suffix == ".npy":
            d = np.load(v.depth_path).astype(np.float64)
        else:
            d = read_image(v.depth_path).astype(np.float64) / self.depth_scale
        d = np.squeeze(d)
        if d.ndim != 2:
            raise DatasetError(f"{v.depth_path}: expected a [H, W] depth map, got shape {d.shape}")
        _check_size(v, d.shape, v.depth_path)
        d[~np.isfinite(d) | (d < 0)] = 0.0
        return d

    def normals(self, k: int) -> np.ndarray | None:
        """Unit camera-frame normals ``[H, W, 3]`` float64 facing the camera (0 = unknown), or None."""
        v = self.views[k]
        if v.normal_path is None:
            return None
        n = read_normal_map(v.normal_path)
        _check_size(v, n.shape, v.normal_path)
        return orient_normals(n, v.rays())


def read_normal_map(path: str | Path) -> np.ndarray:
    """A normal map ``[H, W, 3]`` float64 as stored: ``.npy``, or an 8/16-bit RGB PNG encoding ``2 v / v_max - 1``."""
    path = Path(path)
    if path.suffix == ".npy":
        n = np.load(path).astype(np.float64)
    else:
        raw = read_image(path)
        top = 65535.0 if raw.dtype == np.uint16 else 255.0
        n = raw[..., :3].astype(np.float64) * (2.0 / top) - 1.0
    if n.ndim != 3 or n.shape[2] != 3:
        raise DatasetError(f"{path}: expected a [H, W, 3] normal map, got shape {n.shape}")
    return n


def orient_normals(normals: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Unit normals ``[H, W, 3]`` flipped to face the camera; invalid (zero, NaN) ones set to 0."""
    n = np.where(np.isfinite(normals), normals, 0.0)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = length > 0.5
    n = np.where(ok, n / np.maximum(length, 1e-12), 0.0)
    flip = np.einsum("hwc,hwc->hw", n, rays) > 0
    n[flip] *= -1
    return n


def _check_size(view: View, shape, path) -> None:
    c = view.camera
    if tuple(shape[:2]) != (c.height, c.width):
        raise DatasetError(
            f"{path}: image is {shape[1]}x{shape[0]} but the camera of view {view.name} is {c.width}x{c.height}"
        )


def read_image(path: str | Path) -> np.ndarray:
    """An image file as an array (8- or 16-bit, as stored)."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - pillow comes with the train extra
        from planemesh.errors import MissingDependencyError

        raise MissingDependencyError('reading images needs pillow: pip install "gsplane[train]"') from None
    try:
        with Image.open(path) as im:
            if im.mode in ("I;16", "I;16B", "I;16L"):
                return np.array(im, dtype=np.uint16)
            if im.mode == "I":
                return np.array(im).astype(np.uint16)
            if im.mode not in ("RGB", "RGBA", "L"):
                im = im.convert("RGB")
            return np.array(im)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read image: {exc}") from None


# ---------------------------------------------------------------------------------------------
# COLMAP


def _qvec_to_rot(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / max(np.linalg.norm(q), 1e-300)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _pinhole(model: str, width: int, height: int, params, where: str) -> Camera:
    p = [float(x) for x in params]
    if model in _FISHEYE:
        raise DatasetError(f"{where}: camera model {model} is a fisheye; undistort the images first")
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    elif model in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
        fx, fy, cx, cy = p[:4]
    else:
        raise DatasetError(f"{where}: unknown camera model {model!r}")
    if model not in ("SIMPLE_PINHOLE", "PINHOLE") and any(abs(x) > 0 for x in p[3 if model.startswith("S") else 4 :]):
        log.warning("%s: camera model %s: distortion ignored (undistort the images for exact results)", where, model)
    if not all(math.isfinite(x) for x in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0 or width <= 0 or height <= 0:
        raise DatasetError(f"{where}: invalid intrinsics {model} {width}x{height} {p}")
    return Camera(int(width), int(height), fx, fy, cx, cy)


def _read_colmap_text(sparse: Path):
    cams, images, points = {}, [], {}
    for ln, line in enumerate((sparse / "cameras.txt").read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        f = line.split()
        where = f"{sparse / 'cameras.txt'}:{ln}"
        try:
            cams[int(f[0])] = _pinhole(f[1], int(f[2]), int(f[3]), f[4:], where)
        except (IndexError, ValueError) as exc:
            if isinstance(exc, DatasetError):
                raise
            raise DatasetError(f"{where}: cannot parse camera line: {exc}") from None
    lines = [ln for ln in (sparse / "images.txt").read_text().splitlines() if not ln.startswith("#")]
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
        for ln, line in enumerate(pts_file.read_text().splitlines(), 1):
            if not line.strip() or line.startswith("#"):
                continue
            f = line.split()
            try:
                points[int(f[0])] = ([float(x) for x in f[1:4]], [int(x) for x in f[4:7]])
            except (IndexError, ValueError) as exc:
                raise DatasetError(f"{pts_file}:{ln}: cannot parse point line: {exc}") from None
    return cams, images, points


def _read_colmap_binary(sparse: Path):
    def reader(path):
        data = path.read_bytes()
        pos = 0

        def take(fmt):
            nonlocal pos
            vals = struct.unpack_from("<" + fmt, data, pos)
            pos += struct.calcsize("<" + fmt)
            return vals

        def name():
            nonlocal pos
            end = data.index(b"\x00", pos)
            s = data[pos:end].decode("utf-8")
            pos = end + 1
            return s

        return take, name

    cams, images, points = {}, [], {}
    try:
        take, _ = reader(sparse / "cameras.bin")
        for _ in range(take("Q")[0]):
            cam_id, model_id, w, h = take("iiQQ")
            if model_id not in _COLMAP_MODELS:
                raise DatasetError(f"{sparse / 'cameras.bin'}: unknown camera model id {model_id}")
            model, n = _COLMAP_MODELS[model_id]
            cams[cam_id] = _pinhole(model, w, h, take("d" * n), str(sparse / "cameras.bin"))
        take, name = reader(sparse / "images.bin")
        for _ in range(take("Q")[0]):
            vals = take("i" + "d" * 7 + "i")
            nm = name()
            n2 = take("Q")[0]
            obs = np.array(take("ddq" * n2), dtype=np.float64).reshape(-1, 3) if n2 else np.zeros((0, 3))
            images.append((nm, vals[1:5], vals[5:8], vals[8], obs[:, :2], obs[:, 2].astype(np.int64)))
        if (sparse / "points3D.bin").exists():
            take, _ = reader(sparse / "points3D.bin")
            for _ in range(take("Q")[0]):
                pid, x, y, z, r, g, b, _err, n_track = take("QdddBBBdQ")
                take("ii" * n_track)
                points[pid] = ([x, y, z], [r, g, b])
    except struct.error as exc:
        raise DatasetError(f"{sparse}: truncated COLMAP binary model: {exc}") from None
    return cams, images, points


def _find_map(folder: Path, stem: str, exts) -> Path | None:
    for ext in exts:
        p = folder / f"{stem}{ext}"
        if p.exists():
            return p
    return None


def _image_size(path: Path) -> tuple[int, int] | None:
    try:
        from PIL import Image

        with Image.open(path) as im:
            return im.size
    except Exception:  # noqa: BLE001 - unreadable images are reported when read
        return None


def _attach_files(root: Path, image_dir: Path, name: str, camera: Camera, notes: list[str]):
    image_path = image_dir / name
    if not image_path.exists():
        raise DatasetError(f"{image_path}: image listed in the model is missing")
    size = _image_size(image_path)
    if size is not None and size != (camera.width, camera.height):
        w, h = size
        if abs(w / camera.width - h / camera.height) * max(w, h) > 1.0:
            raise DatasetError(
                f"{image_path}: image is {w}x{h} but its camera is {camera.width}x{camera.height} "
                "(different aspect ratio: intrinsics do not match the images)"
            )
        msg = f"intrinsics rescaled from {camera.width}x{camera.height} to the images' {w}x{h}"
        if msg not in notes:
            notes.append(msg)
        camera = camera.scaled(w, h)
    stem = str(Path(name).with_suffix(""))
    depth = _find_map(root / "depths", stem, (".npy", ".png"))
    normal = _find_map(root / "normals", stem, (".npy", ".png"))
    return camera, image_path, depth, normal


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
        cam, ip, dp, np_ = _attach_files(root, image_dir, name, cams[cam_id], notes)
        views.append(View(name, cam, _qvec_to_rot(q), np.asarray(t, dtype=np.float64), ip, dp, np_))
    scale = depth_scale or _scene_depth_scale(root)
    if points:
        ids = sorted(points)
        xyz = np.array([points[i][0] for i in ids], dtype=np.float64)
        rgb = np.array([points[i][1] for i in ids], dtype=np.uint8)
    else:
        xyz, rgb = _points_without_model(root, views, images, cams, scale, notes)
    ds = Dataset(root, views, xyz, rgb, "colmap-binary" if binary else "colmap-text", scale, notes)
    _check_points(ds)
    return ds


def _has_model(folder: Path) -> bool:
    return any((folder / f"cameras{e}").exists() and (folder / f"images{e}").exists() for e in (".txt", ".bin"))


def _scene_depth_scale(root: Path) -> float:
    meta = root / "scene.json"
    if meta.exists():
        try:
            return float(json.loads(meta.read_text()).get("depth_png_scale", 1000.0))
        except (ValueError, TypeError, AttributeError):
            pass
    return 1000.0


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


def backproject_depths(ds: Dataset, *, per_view: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points ``[N, 3]`` and colours sampled from every view's depth map (``per_view`` pixels each)."""
    rng = np.random.default_rng(seed)
    pts, cols = [], []
    for k, v in enumerate(ds.views):
        d = ds.depth(k)
        if d is None:
            continue
        valid = np.flatnonzero(d.ravel() > 0)
        if not len(valid):
            continue
        pick = rng.choice(valid, min(per_view, len(valid)), replace=False)
        rays = v.rays().reshape(-1, 3)[pick]
        pc = rays * d.ravel()[pick, None]
        pts.append((pc - v.t) @ v.R)
        try:
            cols.append(ds.image(k).reshape(-1, 3)[pick])
        except DatasetError:
            cols.append(np.full((len(pick), 3), 128, dtype=np.uint8))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
    return np.vstack(pts), np.vstack(cols).astype(np.uint8)


def _check_points(ds: Dataset) -> None:
    if len(ds.points) == 0:
        raise DatasetError(
            f"{ds.root}: empty point cloud: the model has no 3D points, no shared 2D observations to "
            "triangulate and no depth maps to back-project"
        )
    if not np.isfinite(ds.points).all():
        bad = int(np.flatnonzero(~np.isfinite(ds.points).all(axis=1))[0])
        raise DatasetError(f"{ds.root}: points[{bad}] is not finite")


# ---------------------------------------------------------------------------------------------
# NeRF / nerfstudio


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
        try:
            doc = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{f}: cannot read: {exc}") from None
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
                ip = next((ip.with_suffix(e) for e in _IMAGE_EXT if ip.with_suffix(e).exists()), ip)
            if not ip.exists():
                raise DatasetError(f"{ip}: image listed in {where} is missing")
            size = _image_size(ip)
            w = int(meta.get("w", size[0] if size else 0))
            h = int(meta.get("h", size[1] if size else 0))
            if "fl_x" in meta:
                fx = float(meta["fl_x"])
                fy = float(meta.get("fl_y", fx))
            elif "camera_angle_x" in meta:
                fx = fy = 0.5 * w / math.tan(0.5 * float(meta["camera_angle_x"]))
            else:
                raise DatasetError(f"{where}: no intrinsics (fl_x or camera_angle_x)")
            cam = _pinhole("PINHOLE", w, h, [fx, fy, meta.get("cx", w / 2), meta.get("cy", h / 2)], where)
            if size is not None and size != (w, h):
                cam, *_ = _attach_files(root, ip.parent, ip.name, cam, notes)
            try:
                c2w = np.asarray(fr["transform_matrix"], dtype=np.float64)[:3, :4]
            except (KeyError, ValueError) as exc:
                raise DatasetError(f"{where}.transform_matrix: expected a 4x4 matrix ({exc})") from None
            rc = c2w[:, :3] @ gl_to_cv  # camera-to-world rotation, OpenCV camera axes
            R = rc.T
            t = -R @ c2w[:, 3]
            stem = ip.stem
            dp = (
                root / fr["depth_file_path"]
                if "depth_file_path" in fr
                else _find_map(root / "depths", stem, (".npy", ".png"))
            )
            npth = _find_map(root / "normals", stem, (".npy", ".png"))
            views.append(View(ip.name, cam, R, t, ip, dp, npth))
    scale = depth_scale or _scene_depth_scale(root)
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
    _check_points(ds)
    return ds


def load_dataset(path: str | Path, *, depth_scale: float | None = None) -> Dataset:
    """Read whichever format ``path`` holds (COLMAP, transforms.json, synthetic scene)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix == ".json" or (path.is_dir() and list(path.glob("transforms*.json"))):
        return read_transforms(path, depth_scale=depth_scale)
    return read_colmap(path, depth_scale=depth_scale)
