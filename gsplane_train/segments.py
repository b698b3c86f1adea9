"""Image segments for sparse normals: the graph-based segmentation the classical proposals use, and
the filling of a plane instance over the pixels of its segment that carry no normal (stereo)."""

from __future__ import annotations

import numpy as np

__all__ = ["segment_labels", "fill_unknown"]


def quantized(values: np.ndarray, span: float, levels: float = 255.0 * 64) -> np.ndarray:
    """``values`` rounded to a grid of about ``span / levels`` (a power of two, so the grid itself does not
    move with the last bits of ``span``): the same floats for inputs that differ by a few ulps, unless one
    lies within those ulps of a grid midpoint (about one value in 10^10)."""
    span = span if span > 0 and np.isfinite(span) else 1.0
    step = 2.0 ** np.floor(np.log2(span / levels))
    return np.round(np.asarray(values, dtype=np.float64) / step) * step


def segment_labels(img: np.ndarray, scale: float) -> np.ndarray:
    """``[H, W]`` labels >= 1 of a graph-based segmentation (Felzenszwalb & Huttenlocher) of ``img``
    ``[H, W, C]``; images over 200 px are segmented at half resolution (no fine detail is needed)."""
    try:
        from skimage.segmentation import felzenszwalb
    except ImportError:  # pragma: no cover - scikit-image comes with the train extra
        from planemesh.errors import MissingDependencyError

        raise MissingDependencyError(
            'classical segmentations need scikit-image: pip install "gsplane[train]"'
        ) from None
    h, w = img.shape[:2]
    f = 2 if max(h, w) > 200 else 1
    small = img[: h - h % f, : w - w % f].reshape(h // f, f, w // f, f, -1).mean(axis=(1, 3))
    # the segmentation sorts and compares its edge weights: values a few ulps apart (a normal map from
    # another CPU's BLAS, a model in other units) would reorder them and move segment borders, so its input
    # goes onto a grid of 1/64 of an 8-bit level first (far below any colour or normal difference it keys on)
    small = quantized(small, float(np.max(np.abs(small))) if small.size else 1.0)
    lab = felzenszwalb(small, scale=scale, sigma=0.8, min_size=max(20, h * w // (2000 * f * f)))
    full = np.repeat(np.repeat(lab, f, axis=0), f, axis=1)
    return np.pad(full, ((0, h - full.shape[0]), (0, w - full.shape[1])), mode="edge") + 1


def fill_unknown(inst: np.ndarray, proposals: list, nvalid: np.ndarray, ratio: float, min_known: float) -> None:
    """In place: the pixels without a normal of each proposal whose known pixels mostly (``ratio``)
    carry one instance take that instance (proposals: ``(y0, x0, crop mask)``) (largest proposals first, so smaller ones refine them)."""
    order = sorted(range(len(proposals)), key=lambda i: -int(proposals[i][2].sum()))
    for i in order:
        y0, x0, crop = proposals[i]
        sub = inst[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]]
        known = crop & nvalid[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]]
        n_known = int(known.sum())
        if n_known < min_known * crop.sum() or n_known == 0:
            continue
        lab = sub[known]
        lab = lab[lab >= 0]
        if not len(lab):
            continue
        top = np.bincount(lab).argmax()
        if (lab == top).sum() < ratio * n_known:
            continue
        sub[crop & ~nvalid[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]] & (sub < 0)] = top
