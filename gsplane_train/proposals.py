"""Mask proposals for the planar priors: regions of a view that may each be one plane, as ``(y0, x0, crop)``
(the proposal's bounding box corner and its bool mask inside the box).

Without network weights they come from graph-based segmentations of the RGB image and of the normal map
(:func:`classical_proposals`); with a segmentation model's masks (SAM's automatic masks, stacked or as a label
map), from a file (:func:`load_mask_proposals`).
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from planemesh.io import read_array

from .errors import DatasetError, PriorsError
from .segments import segment_labels

if TYPE_CHECKING:
    from .masks import PriorsConfig

__all__ = ["Proposal", "classical_proposals", "load_mask_proposals"]

Proposal = tuple[int, int, np.ndarray]


def _from_labels(labels: np.ndarray, min_pixels: int) -> list[Proposal]:
    """Proposals of a label map whose labels are >= 1 (0 and below: no proposal)."""
    lab = np.maximum(np.asarray(labels, dtype=np.int64), 0)
    out = []
    for k, sl in enumerate(ndimage.find_objects(lab), 1):
        if sl is None:
            continue
        crop = lab[sl] == k
        if crop.sum() >= min_pixels:
            out.append((sl[0].start, sl[1].start, crop))
    return out


def _from_stack(masks: np.ndarray, min_pixels: int) -> list[Proposal]:
    out = []
    for m in masks:
        ys, xs = np.nonzero(m)
        if len(ys) < min_pixels:
            continue
        y0, x0 = ys.min(), xs.min()
        out.append((int(y0), int(x0), np.asarray(m[y0 : ys.max() + 1, x0 : xs.max() + 1], dtype=bool)))
    return out


def classical_proposals(
    rgb: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    config: PriorsConfig | None = None,
    rgb_labels: np.ndarray | None = None,
) -> list[Proposal]:
    """Mask proposals without network weights: graph-based segmentations of the RGB image and of the normals.

    ``rgb_labels``: the RGB segmentation (:func:`segment_labels` at ``felzenszwalb_scale``) when the
    caller has it already."""
    from .masks import PriorsConfig  # the options of the priors, which import this module

    cfg = config or PriorsConfig()
    h, w = rgb.shape[:2]
    min_size = max(20, h * w // 2000)
    if rgb_labels is None:
        rgb_labels = segment_labels(np.asarray(rgb, dtype=np.float64) / 255.0, cfg.felzenszwalb_scale)
    out = _from_labels(rgb_labels, min_size)
    if normals is not None:
        lab = segment_labels((np.asarray(normals, dtype=np.float64) + 1.0) * 127.5, cfg.normal_scale)
        lab = np.where(np.any(normals != 0, axis=-1), lab, 0)
        out += _from_labels(lab, min_size)
    return out


def load_mask_proposals(path: str | Path, shape: tuple[int, int]) -> list[Proposal]:
    """Mask proposals from a file.

    Accepted: ``.npz`` with ``masks`` (or ``segmentation``) ``[M, H, W]`` bool (SAM's automatic
    masks stacked), or ``labels`` ``[H, W]`` int; ``.npy`` of either shape; a PNG label map
    (8/16-bit, 0 = no proposal).
    """
    from .data import read_image

    path = Path(path)
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                key = next((k for k in ("masks", "segmentation", "labels") if k in z.files), None)
            if key is None:
                raise PriorsError(f"{path}: expected an array named masks, segmentation or labels")
            arr = read_array(path, PriorsError, key=key)
        elif path.suffix == ".npy":
            arr = read_array(path, PriorsError)
        else:
            arr = read_image(path)
            arr = arr.astype(np.int64)
            if arr.ndim == 3:
                arr = arr[..., 0] * 65536 + arr[..., 1] * 256 + arr[..., 2]
            arr = np.where(arr > 0, arr, -1)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, DatasetError) as exc:
        if isinstance(exc, PriorsError):
            raise
        raise PriorsError(f"{path}: cannot read mask proposals: {exc}") from None
    if arr.shape[-2:] != tuple(shape):
        raise PriorsError(f"{path}: masks are {arr.shape[-1]}x{arr.shape[-2]}, the image is {shape[1]}x{shape[0]}")
    if arr.ndim == 3:
        return _from_stack(arr.astype(bool), 1)
    if arr.ndim == 2:
        lab = np.asarray(arr, dtype=np.int64)
        return _from_labels(np.where(lab >= 0, lab + 1, 0), 1)
    raise PriorsError(f"{path}: expected [M, H, W] masks or an [H, W] label map, got shape {arr.shape}")
