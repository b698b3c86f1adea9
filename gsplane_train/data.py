"""Posed-image datasets: the views, their images, depth and normal maps, and the sparse points.

Readers: COLMAP sparse models, text or binary (:mod:`gsplane_train.colmap`), NeRF/nerfstudio
``transforms*.json`` (:mod:`gsplane_train.transforms`) and the synthetic scenes of ``planemesh.synth``
(COLMAP text plus ``scene.json``); :func:`load_dataset` picks the one a path holds.

Conventions: a :class:`View` holds a world-to-camera pose ``x_cam = R @ x_world + t`` in OpenCV
axes (x right, y down, z forward), as COLMAP stores it (``planemesh.camera``, the one camera model
of both packages); nerfstudio's camera-to-world OpenGL matrices are converted on reading.  Per-view
depth and normal maps are found next to the images, by the image's stem, in ``depths/`` and ``normals/``:

- depth: ``.npy`` (metres, float) or 16-bit PNG (value / ``depth_scale`` metres; ``depth_scale``
  is 1000 unless the dataset's ``scene.json`` says otherwise or the caller passes it — TUM RGB-D
  uses 5000).  Zero means no measurement.
- normals: ``.npy`` ``[H, W, 3]`` or an 8/16-bit RGB PNG encoding ``n = 2 v / v_max - 1``; camera
  frame in OpenCV axes, as Metric3D writes them.  Normals are flipped to face the camera on use.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from planemesh.camera import Camera, Posed
from planemesh.io import read_array, read_json

from .errors import DatasetError

__all__ = [
    "Camera",
    "View",
    "Dataset",
    "load_dataset",
    "read_image",
    "read_normal_map",
    "orient_normals",
    "backproject_depths",
    "scene_depth",
    "check_scene_lengths",
    "at_scene_depth",
]

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".JPG", ".JPEG", ".PNG", ".tif", ".tiff", ".bmp")
# camera models without a pinhole approximation
FISHEYE_MODELS = {"OPENCV_FISHEYE", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE"}


@dataclass(frozen=True, eq=False)
class View(Posed):
    """One posed image.  ``R [3, 3]``, ``t [3]``: world to camera (OpenCV axes); see
    :class:`planemesh.camera.Posed` for ``centre``, ``to_camera``, ``project`` and ``rays``."""

    name: str
    camera: Camera
    R: np.ndarray
    t: np.ndarray
    image_path: Path | None = None
    depth_path: Path | None = None
    normal_path: Path | None = None


@dataclass(eq=False)
class Dataset:
    """A posed-image dataset and its sparse points.

    Attributes
    ----------
    root
        the dataset folder.
    views
        the posed images, in file order.
    points
        ``[N, 3]`` float64 sparse 3D points (world frame).
    colors
        ``[N, 3]`` uint8 point colours (grey when unknown).
    source
        ``"colmap-text"``, ``"colmap-binary"``, ``"transforms"``.
    depth_scale
        PNG depth units per metre.
    notes
        what the reader had to make up (triangulated points, rescaled intrinsics, ...).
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
            # rounded, not truncated: a float image of k/255 values times 255 is k plus or minus an ulp
            img = np.rint(img.astype(np.float64) * (255.0 / max(float(img.max()), 1.0))).astype(np.uint8)
        check_size(v, img.shape, v.image_path)
        return img

    def depth(self, k: int) -> np.ndarray | None:
        """Depth along the camera z axis ``[H, W]`` float64 metres (0 = unknown), or None."""
        v = self.views[k]
        if v.depth_path is None:
            return None
        if v.depth_path.suffix == ".npy":
            d = read_array(v.depth_path, DatasetError).astype(np.float64)
        else:
            d = read_image(v.depth_path).astype(np.float64) / self.depth_scale
        d = np.squeeze(d)
        if d.ndim != 2:
            raise DatasetError(f"{v.depth_path}: expected a [H, W] depth map, got shape {d.shape}")
        check_size(v, d.shape, v.depth_path)
        d[~np.isfinite(d) | (d < 0)] = 0.0
        return d

    def normals(self, k: int) -> np.ndarray | None:
        """Unit camera-frame normals ``[H, W, 3]`` float64 facing the camera (0 = unknown), or None."""
        v = self.views[k]
        if v.normal_path is None:
            return None
        n = read_normal_map(v.normal_path)
        check_size(v, n.shape, v.normal_path)
        return orient_normals(n, v.rays())


def read_normal_map(path: str | Path) -> np.ndarray:
    """A normal map ``[H, W, 3]`` float64 as stored: ``.npy``, or an 8/16-bit RGB PNG encoding ``2 v / v_max - 1``."""
    path = Path(path)
    if path.suffix == ".npy":
        n = read_array(path, DatasetError).astype(np.float64)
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


def check_size(view: View, shape, path) -> None:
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
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: not a regular file" if path.exists() else f"{path}: no such file")
    try:
        with Image.open(path) as im:
            if im.mode in ("I;16", "I;16B", "I;16L"):
                return np.array(im, dtype=np.uint16)
            if im.mode == "I":
                return np.array(im).astype(np.uint16)
            if im.mode not in ("RGB", "RGBA", "L"):
                im = im.convert("RGB")
            return np.array(im)
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError, EOFError) as exc:
        raise DatasetError(f"{path}: cannot read image: {exc}") from None


def pinhole_camera(model: str, width: int, height: int, params, where: str) -> Camera:
    """The pinhole camera of a COLMAP camera model (distortion ignored with a warning, fisheyes refused)."""
    try:
        p = [float(x) for x in params]
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: camera parameters are not numbers: {list(params)[:12]}") from None
    need = {"SIMPLE_PINHOLE": 3, "SIMPLE_RADIAL": 4, "RADIAL": 5, "PINHOLE": 4, "OPENCV": 8, "FULL_OPENCV": 12}
    if model in need and len(p) < need[model]:
        raise DatasetError(f"{where}: camera model {model} needs {need[model]} parameters, got {len(p)}")
    if not (0 < int(width) <= 65536 and 0 < int(height) <= 65536):
        raise DatasetError(f"{where}: image size {width}x{height} out of range (1..65536)")
    if model in FISHEYE_MODELS:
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


def find_map(folder: Path, stem: str, exts) -> Path | None:
    """``folder/<stem><ext>`` for the first of ``exts`` that exists, else None."""
    for ext in exts:
        p = folder / f"{stem}{ext}"
        if p.exists():
            return p
    return None


def image_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` of an image file, None when unreadable (reported when it is read)."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            return im.size
    except Exception:  # noqa: BLE001 - unreadable images are reported when read
        return None


def attach_files(root: Path, image_dir: Path, name: str, camera: Camera, notes: list[str]):
    """The image of a view and its depth and normal maps: ``(camera, image, depth, normals)``, the camera
    rescaled to the image's size when only the resolution differs (noted once in ``notes``)."""
    image_path = image_dir / name
    if not image_path.exists():
        raise DatasetError(f"{image_path}: image listed in the model is missing")
    size = image_size(image_path)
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
    depth = find_map(root / "depths", stem, (".npy", ".png"))
    normal = find_map(root / "normals", stem, (".npy", ".png"))
    return camera, image_path, depth, normal


def scene_depth_scale(root: Path) -> float:
    """PNG depth units per metre from the dataset's ``scene.json``, else 1000."""
    meta = root / "scene.json"
    if not meta.exists():
        return 1000.0
    doc = read_json(meta, DatasetError)
    value = doc.get("depth_png_scale", 1000.0) if isinstance(doc, dict) else None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise DatasetError(f"{meta}: depth_png_scale: expected a positive number, got {value!r}")
    return float(value)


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
        pts.append(v.to_world(pc))
        try:
            cols.append(ds.image(k).reshape(-1, 3)[pick])
        except DatasetError:
            cols.append(np.full((len(pick), 3), 128, dtype=np.uint8))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
    return np.vstack(pts), np.vstack(cols).astype(np.uint8)


def scene_depth(points: np.ndarray, views) -> float:
    """The scene's own length scale: the median, over (up to 40 of) the views, of the median depth of
    the points each one sees.  Every length default of the priors and the lifting is a fraction of it,
    so an SfM model in any unit gives the same planes; 1.0 when no view sees a point."""
    pts = np.asarray(points, dtype=np.float64)
    if not len(pts) or not len(views):
        return 1.0
    step = max(1, len(views) // 40)
    med = []
    for v in list(views)[::step]:
        _, z, ok = v.project_in_image(pts)
        ok &= np.isfinite(z)
        if ok.any():
            med.append(float(np.median(z[ok])))
    value = float(np.median(med)) if med else 0.0
    return value if math.isfinite(value) and value > 0 else 1.0


def check_scene_lengths(config, names, error) -> None:
    """Refuse a length field of ``config`` that is neither None (scene-relative) nor a finite
    non-negative number; ``error``: the exception class to raise."""
    for name in names:
        value = getattr(config, name)
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise error(f"{name}: expected a non-negative number or None (scene-relative), got {value}")


def at_scene_depth(config, depth: float, rules: dict):
    """``config`` with each field of ``rules`` that is None (scene-relative) fixed to
    ``fraction * depth ** power``, ``rules = {name: (fraction, power)}``; given values are kept."""
    return replace(config, **{k: f * depth**p for k, (f, p) in rules.items() if getattr(config, k) is None})


def check_points(ds: Dataset) -> None:
    """Refuse a dataset without points or with non-finite ones."""
    if len(ds.points) == 0:
        raise DatasetError(
            f"{ds.root}: empty point cloud: the model has no 3D points, no shared 2D observations to "
            "triangulate and no depth maps to back-project (give transforms.json a ply_file_path of sparse "
            "points, or run gsplane-train colmap on the images)"
        )
    if not np.isfinite(ds.points).all():
        bad = int(np.flatnonzero(~np.isfinite(ds.points).all(axis=1))[0])
        raise DatasetError(f"{ds.root}: points[{bad}] is not finite")


def load_dataset(path: str | Path, *, depth_scale: float | None = None) -> Dataset:
    """Read whichever format ``path`` holds (COLMAP, transforms.json, synthetic scene)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix == ".json" or (path.is_dir() and list(path.glob("transforms*.json"))):
        from .transforms import read_transforms

        return read_transforms(path, depth_scale=depth_scale)
    from .colmap import read_colmap

    return read_colmap(path, depth_scale=depth_scale)
