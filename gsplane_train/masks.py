"""2D planar priors: normal maps, mask proposals and the paper's 2D Planar Perception (Alg. 1).

Per view, a set of mask proposals (SAM automatic masks in the paper; here files a user provides
or a built-in classical default) is tested against the normal map (Metric3D in the paper; here
files a user provides or normals computed from depth maps):

1. per proposal, the cosine similarity ``d`` of each pixel normal to the proposal's mean normal;
   a plane when at least ``ratio`` (70%) of the pixels have ``d > alpha`` (0.98).  The algorithm
   box writes the same rule for the complement (``ratio(d > alpha) < 0.3`` of the rejected
   pixels).  The agreeing pixels' largest connected region is the plane proposal.
2. otherwise, for proposals larger than ``sigma`` pixels (200), K-means(2) on the normals and the
   rule on each cluster.
3. plane proposals whose mean normals agree (cosine > alpha) and that overlap are merged; the
   result is a per-view instance map with mutually exclusive planes.

Beyond the paper, when a depth map is known (always, with computed normals) each pixel's plane
offset ``-n . p`` must also agree with the proposal's (within ``offset_tol + offset_rel * z``),
K-means clusters on normals and offsets together, and touching proposals merge too.  Parallel
planes (a table top over the floor) that one proposal covers are then told apart, and the
fragments a texture splits a wall into are joined.

The classical default proposals (no network weights needed) are two graph-based segmentations
(Felzenszwalb & Huttenlocher 2004, scikit-image): one of the RGB image, one of the normal map.
They overlap, as SAM's multi-granularity masks do, and step 3 resolves the overlaps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .data import at_scene_depth, check_scene_lengths
from .errors import PriorsError
from .proposals import Proposal
from .segments import fill_unknown, segment_labels

__all__ = [
    "PriorsConfig",
    "PlaneMasks",
    "normals_from_depth",
    "segment_labels",
    "planar_masks",
    "kmeans2",
    "overlay",
]

log = logging.getLogger(__name__)

# scene-relative length defaults, as fractions of the scene depth (data.scene_depth); they give the
# metric values of before in a room seen from 2 m (2 cm, 2 mm)
OFFSET_FRACTION = 0.01
DEPTH_NOISE_FRACTION = 0.001
_SCENE_LENGTHS = {"offset_tol": (OFFSET_FRACTION, 1), "depth_noise": (DEPTH_NOISE_FRACTION, 1)}


def _median_depth(depth) -> float:
    """Median of the known (positive) depths, 1.0 without any."""
    if depth is None:
        return 1.0
    d = np.asarray(depth)
    d = d[d > 0]
    return float(np.median(d)) if len(d) else 1.0


@dataclass(frozen=True)
class PriorsConfig:
    """Options of the 2D planar perception.

    Attributes
    ----------
    alpha
        cosine similarity a pixel normal needs to the mean normal (paper: 0.98).
    ratio
        fraction of a proposal's pixels that must agree for it to be a plane (paper: 0.7).
    sigma
        proposals larger than this many pixels that fail the rule are split by K-means(2) (paper: 200).
    min_pixels
        smallest plane instance kept, in pixels; 0 = 0.1% of the image.
    offset_tol
        how far a pixel's plane offset may differ from the proposal's (with depth only), in
        scene units; None: 1% of the scene depth (:func:`data.scene_depth`; 2 cm in a 2 m room).
    offset_rel
        plus this fraction of the pixel's depth.
    depth_noise
        absolute part of the depth-to-normal fit's residual test, in scene units; None:
        0.1% of the scene depth (2 mm in a 2 m room).
    fill_unknown
        sparse normals (stereo): a proposal's pixels without a normal join the plane
        instance that holds at least ``ratio`` of its known pixels, when it has at least
        ``fill_min_known`` of them known.
    fill_min_known
        see ``fill_unknown``.
    normal_window
        window (pixels) of the depth-to-normal fit; 0 = image height / 32, at least 5.
    felzenszwalb_scale
        scale of the RGB segmentation (larger = fewer, larger segments).
    normal_scale
        scale of the normal-map segmentation.
    """

    alpha: float = 0.98
    ratio: float = 0.7
    sigma: int = 200
    min_pixels: int = 0
    offset_tol: float | None = None
    offset_rel: float = 0.01
    normal_window: int = 0
    felzenszwalb_scale: float = 200.0
    normal_scale: float = 300.0
    depth_noise: float | None = None
    fill_unknown: bool = False
    fill_min_known: float = 0.15

    def __post_init__(self) -> None:
        if not 0 < self.alpha < 1:
            raise PriorsError(f"alpha: expected a value in (0, 1), got {self.alpha}")
        if not 0 < self.ratio <= 1:
            raise PriorsError(f"ratio: expected a value in (0, 1], got {self.ratio}")
        if self.sigma < 0 or self.min_pixels < 0:
            raise PriorsError("sigma, min_pixels: expected non-negative pixel counts")
        check_scene_lengths(self, _SCENE_LENGTHS, PriorsError)

    def at_scale(self, depth: float) -> PriorsConfig:
        """This configuration with its scene-relative lengths (None) fixed for a scene of median view depth ``depth``."""
        return at_scene_depth(self, depth, _SCENE_LENGTHS)


@dataclass(frozen=True, eq=False)
class PlaneMasks:
    """Plane instances of one view.

    Attributes
    ----------
    instance
        ``[H, W]`` int32 instance id per pixel, -1 = not planar.
    normals
        ``[K, 3]`` camera-frame unit normals facing the camera.
    offsets
        ``[K]`` plane offsets ``d`` (``n . x + d = 0`` in the camera frame), NaN without depth.
    n_proposals
        proposals examined.
    """

    instance: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    n_proposals: int = 0

    @property
    def n_planes(self) -> int:
        return len(self.normals)


# ---------------------------------------------------------------------------------------------
# normals


def normals_from_depth(
    depth: np.ndarray, rays: np.ndarray, *, window: int = 0, noise: float | None = None
) -> np.ndarray:
    """Camera-frame unit normals ``[H, W, 3]`` from a depth map by a windowed plane fit (PCA).

    Parameters
    ----------
    depth
        ``[H, W]`` depth along z in metres, 0 = unknown.
    rays
        ``[H, W, 3]`` camera rays with z = 1 (``View.rays()``).
    window
        fit window in pixels; 0 = ``max(5, H // 32)``.
    noise
        absolute part of the residual test, in the depth's units; None: 0.1% of the map's
        median depth (2 mm at 2 m).

    Returns
    -------
    normals : [H, W, 3] float64
        Normals facing the camera; 0 where the depth is unknown, the window is mostly empty or its
        points are not a plane within 0.5% of the depth + ``noise`` (RMS) (depth jumps, creases).
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    if rays.shape[:2] != (h, w):
        raise PriorsError(f"depth: shape {depth.shape} does not match the camera's {rays.shape[:2]}")
    win = window or max(5, h // 32)
    valid = (depth > 0).astype(np.float64)
    p = rays * depth[..., None]

    def box(a):
        return ndimage.uniform_filter(a, size=win, mode="nearest")

    s0 = box(valid)
    mean = np.stack([box(p[..., i] * valid) for i in range(3)], axis=-1) / np.maximum(s0, 1e-12)[..., None]
    cov = np.empty((h, w, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            c = box(p[..., i] * p[..., j] * valid) / np.maximum(s0, 1e-12) - mean[..., i] * mean[..., j]
            cov[..., i, j] = cov[..., j, i] = c
    # smallest eigenvector of each window's covariance: start from the cross product of the mean
    # surface's image gradients, then power iterations on (trace I - C), whose top eigenvector it is
    # (a batched eigh costs several times more)
    du = np.gradient(mean, axis=1)
    dv = np.gradient(mean, axis=0)
    n = np.cross(du, dv)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    shifted = -cov
    tr = np.trace(cov, axis1=2, axis2=3)
    for i in range(3):
        shifted[..., i, i] += tr
    for _ in range(4):
        n = np.einsum("hwij,hwj->hwi", shifted, n)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    resid = np.sqrt(np.maximum(np.einsum("hwi,hwij,hwj->hw", n, cov, n), 0.0))
    noise = DEPTH_NOISE_FRACTION * _median_depth(depth) if noise is None else noise
    ok = (depth > 0) & (s0 > 0.5) & (resid < 0.005 * depth + noise)
    n[~ok] = 0.0
    flip = np.einsum("hwc,hwc->hw", n, rays) > 0
    n[flip] *= -1
    # one mask-aware smoothing pass over the valid normals (sensor noise; creases are already invalid)
    okf = ok.astype(np.float64)
    sm = np.stack([box(n[..., i]) for i in range(3)], axis=-1) / np.maximum(box(okf), 1e-12)[..., None]
    length = np.linalg.norm(sm, axis=-1, keepdims=True)
    n = np.where(ok[..., None] & (length > 0.5), sm / np.maximum(length, 1e-12), 0.0)
    return n


# ---------------------------------------------------------------------------------------------
# Algorithm 1


def kmeans2(x: np.ndarray, *, iterations: int = 20) -> np.ndarray:
    """Deterministic K-means with K = 2 on ``[N, D]`` rows; returns ``[N]`` labels 0/1."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        return np.zeros(len(x), dtype=np.int64)
    a = x[np.argmax(np.linalg.norm(x - x.mean(axis=0), axis=1))]
    b = x[np.argmax(np.linalg.norm(x - a, axis=1))]
    c = np.stack([a, b])
    lab = np.zeros(len(x), dtype=np.int64)
    for _ in range(iterations):
        d = ((x[:, None, :] - c[None]) ** 2).sum(axis=2)
        new = np.argmin(d, axis=1)
        if (new == lab).all() and _ > 0:
            break
        lab = new
        for k in range(2):
            if (lab == k).any():
                c[k] = x[lab == k].mean(axis=0)
    return lab


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


@dataclass
class _Cand:
    y0: int
    x0: int
    mask: np.ndarray  # crop, bool
    normal: np.ndarray
    offset: float
    depth: float
    centroid: np.ndarray  # camera-frame mean point (NaN without depth)
    count: int = field(init=False)

    def __post_init__(self):
        self.count = int(self.mask.sum())

    @property
    def box(self):
        return self.y0, self.x0, self.y0 + self.mask.shape[0], self.x0 + self.mask.shape[1]


def _largest_component(mask: np.ndarray) -> np.ndarray:
    lab, n = ndimage.label(mask)
    if n <= 1:
        return mask
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


class _ProposalTest:
    """Alg. 1's rule on the pixels of one view's proposals (normals, and with depth the pixels' points)."""

    def __init__(self, normals, pts, cfg: PriorsConfig, min_px: int):
        self.normals, self.pts, self.cfg, self.min_px = normals, pts, cfg, min_px

    def features(self, sel, width, y0, x0):
        """K-means features: normals in units of the alpha cone, with depth also offsets in units of the tolerance."""
        cfg = self.cfg
        ys, xs = np.divmod(sel, width)
        feat = self.normals[ys + y0, xs + x0]
        if self.pts is None:
            return feat
        p = self.pts[ys + y0, xs + x0]
        o = -(p @ _unit(feat.mean(axis=0)))
        tol = cfg.offset_tol + cfg.offset_rel * np.median(p[:, 2])
        return np.c_[feat / np.sqrt(2 * (1 - cfg.alpha)), (o - np.median(o)) / tol]

    def test(self, y0, x0, crop, sel):
        """Alg. 1 steps 2-5 on the pixels ``sel`` (flat indices into the crop); a _Cand or None."""
        cfg, normals, pts, min_px = self.cfg, self.normals, self.pts, self.min_px
        if len(sel) < max(min_px, 1):  # (an empty cluster: no mean normal to test against)
            return None
        ys, xs = np.divmod(sel, crop.shape[1])
        n = normals[ys + y0, xs + x0]
        mean = _unit(n.mean(axis=0))
        ok = n @ mean > cfg.alpha
        off, z = np.nan, np.nan
        if pts is not None:
            p = pts[ys + y0, xs + x0]
            o = -(p @ mean)
            if ok.any():
                off = float(np.median(o[ok]))
                z = float(np.median(p[ok, 2]))
                ok &= np.abs(o - off) < cfg.offset_tol + cfg.offset_rel * p[:, 2]
        if ok.mean() < cfg.ratio or ok.sum() < min_px:
            return None
        m = np.zeros(crop.shape, dtype=bool)
        m[ys[ok], xs[ok]] = True
        m = _largest_component(m)
        if m.sum() < min_px:
            return None
        yy, xx = np.nonzero(m)
        mean = _unit(normals[yy + y0, xx + x0].mean(axis=0))
        cen = np.full(3, np.nan)
        if pts is not None:
            p = pts[yy + y0, xx + x0]
            off, z, cen = float(np.median(-(p @ mean))), float(np.median(p[:, 2])), p.mean(axis=0)
        crop = m[yy.min() : yy.max() + 1, xx.min() : xx.max() + 1]
        return _Cand(y0 + yy.min(), x0 + xx.min(), crop, mean, off, z, cen)


def planar_masks(
    normals: np.ndarray,
    proposals: list[Proposal],
    *,
    depth: np.ndarray | None = None,
    rays: np.ndarray | None = None,
    config: PriorsConfig | None = None,
) -> PlaneMasks:
    """The paper's Algorithm 1 on one view.

    Parameters
    ----------
    normals
        ``[H, W, 3]`` camera-frame unit normals (0 = unknown).
    proposals
        mask proposals (:func:`classical_proposals`, :func:`load_mask_proposals`).
    depth
        optional ``[H, W]`` depth (metres, 0 = unknown), with ``rays``, for the offset test.
    rays
        ``[H, W, 3]`` camera rays with z = 1.
    config
        thresholds.

    Returns
    -------
    PlaneMasks
        The view's mutually exclusive plane instances.
    """
    cfg = config or PriorsConfig()
    if cfg.offset_tol is None or cfg.depth_noise is None:
        cfg = cfg.at_scale(_median_depth(depth))
    normals = np.asarray(normals, dtype=np.float64)
    h, w = normals.shape[:2]
    min_px = cfg.min_pixels or max(20, h * w // 1000)
    nvalid = np.any(normals != 0, axis=-1)
    use_depth = depth is not None and rays is not None
    if use_depth:
        if depth.shape != (h, w):
            raise PriorsError(f"depth: shape {depth.shape} does not match the normals' {(h, w)}")
        pts = rays * depth[..., None]
        nvalid &= depth > 0

    tester = _ProposalTest(normals, pts if use_depth else None, cfg, min_px)
    cands: list[_Cand] = []
    for y0, x0, crop in proposals:
        valid = crop & nvalid[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]]
        sel = np.flatnonzero(valid)
        if len(sel) < min_px:
            continue
        # the rule on the mask; if it fails and the mask is large, on its two K-means clusters.
        # Beyond the paper: pixels an accepted plane leaves over are tested again when there are
        # more than sigma of them (a table top inside a floor proposal), a few rounds at most.
        queue = [sel]
        for _ in range(6):
            if not queue:
                break
            part = queue.pop(0)
            c = tester.test(y0, x0, valid, part)
            if c is None and len(part) > cfg.sigma:
                lab = kmeans2(tester.features(part, valid.shape[1], y0, x0))
                for k in (0, 1):
                    ck = tester.test(y0, x0, valid, part[lab == k])
                    if ck is not None:
                        cands.append(ck)
                continue
            if c is None:
                continue
            cands.append(c)
            taken = np.zeros(valid.shape, dtype=bool)
            cy0, cx0, cy1, cx1 = c.box
            taken[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0] = c.mask
            rest = part[~taken.ravel()[part]]
            if len(rest) > max(cfg.sigma, min_px):
                queue.append(rest)
    merged = _merge(cands, cfg, use_depth, max(2, h // 80))
    pm = _exclusive(merged, normals, nvalid, pts if use_depth else None, cfg, (h, w), min_px, len(proposals))
    if cfg.fill_unknown and pm.n_planes:
        fill_unknown(pm.instance, proposals, nvalid, cfg.ratio, cfg.fill_min_known)
    return pm


def _full(c: _Cand, shape) -> np.ndarray:
    m = np.zeros(shape, dtype=bool)
    y0, x0, y1, x1 = c.box
    m[y0:y1, x0:x1] = c.mask
    return m


def _agree(a: _Cand, b: _Cand, cfg: PriorsConfig, use_depth: bool) -> bool:
    if float(a.normal @ b.normal) <= cfg.alpha:
        return False
    if use_depth:  # each one's centroid on the other's plane
        for p, q in ((a, b), (b, a)):
            if abs(p.normal @ q.centroid + p.offset) >= cfg.offset_tol + cfg.offset_rel * q.depth:
                return False
    return True


def _merge(cands: list[_Cand], cfg: PriorsConfig, use_depth: bool, gap: int) -> list[_Cand]:
    """Alg. 1 lines 12-24: merge overlapping (with depth: also within ``gap`` pixels) proposals whose planes agree."""
    cands = sorted(cands, key=lambda c: -c.count)
    g = gap if use_depth else 0
    grown: dict[int, np.ndarray] = {}  # id(c) -> c's mask padded by g and dilated g times

    def reach(c):
        if id(c) not in grown:
            m = np.pad(c.mask, g)
            grown[id(c)] = ndimage.binary_dilation(m, iterations=g) if g else m
        return grown[id(c)]

    def touches(k, c):
        ky0, kx0, ky1, kx1 = k.box
        y0, x0, y1, x1 = c.box
        y0, x0, y1, x1 = y0 - g, x0 - g, y1 + g, x1 + g
        iy0, ix0, iy1, ix1 = max(y0, ky0), max(x0, kx0), min(y1, ky1), min(x1, kx1)
        if iy0 >= iy1 or ix0 >= ix1:
            return False
        a = k.mask[iy0 - ky0 : iy1 - ky0, ix0 - kx0 : ix1 - kx0]
        b = reach(c)[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
        return bool((a & b).any())

    out = []
    while cands:
        k = cands.pop(0)
        changed = True
        while changed:
            changed = False
            rest = []
            for c in cands:
                if not (_agree(k, c, cfg, use_depth) and touches(k, c)):
                    rest.append(c)
                    continue
                ky0, kx0, ky1, kx1 = k.box
                y0, x0, y1, x1 = c.box
                uy0, ux0, uy1, ux1 = min(y0, ky0), min(x0, kx0), max(y1, ky1), max(x1, kx1)
                u = np.zeros((uy1 - uy0, ux1 - ux0), dtype=bool)
                u[ky0 - uy0 : ky1 - uy0, kx0 - ux0 : kx1 - ux0] = k.mask
                u[y0 - uy0 : y1 - uy0, x0 - ux0 : x1 - ux0] |= c.mask
                wk, wc = k.count, c.count
                normal = _unit(wk * k.normal + wc * c.normal)
                dep = (wk * k.depth + wc * c.depth) / (wk + wc) if use_depth else np.nan
                cen = (wk * k.centroid + wc * c.centroid) / (wk + wc)
                off = -float(normal @ cen) if use_depth else np.nan
                k = _Cand(uy0, ux0, u, normal, off, dep, cen)
                changed = True
            cands = rest
        out.append(k)
    return out


def _exclusive(cands, normals, nvalid, pts, cfg, shape, min_px, n_prop) -> PlaneMasks:
    """Each pixel goes to the covering plane that fits it best; small leftovers are dropped."""
    best = np.full(shape, -np.inf)
    inst = np.full(shape, -1, dtype=np.int64)
    for i, c in enumerate(cands):
        y0, x0, y1, x1 = c.box
        score = normals[y0:y1, x0:x1] @ c.normal
        if pts is not None:
            o = -(pts[y0:y1, x0:x1] @ c.normal)
            score = score - 0.01 * np.abs(o - c.offset) / (cfg.offset_tol + cfg.offset_rel * pts[y0:y1, x0:x1, 2])
        score = np.where(c.mask & nvalid[y0:y1, x0:x1], score, -np.inf)
        sub_best = best[y0:y1, x0:x1]
        better = score > sub_best
        sub_best[better] = score[better]
        inst[y0:y1, x0:x1][better] = i
    counts = np.bincount(inst[inst >= 0], minlength=len(cands))
    keep = np.flatnonzero(counts >= min_px)
    remap = np.full(len(cands) + 1, -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    inst = remap[inst]  # -1 maps through remap[-1] = -1
    normals_k = np.array([cands[i].normal for i in keep]).reshape(-1, 3)
    offsets_k = np.array([cands[i].offset for i in keep], dtype=np.float64)
    return PlaneMasks(inst.astype(np.int32), normals_k, offsets_k, n_prop)


def overlay(rgb: np.ndarray, instance: np.ndarray, *, alpha: float = 0.55) -> np.ndarray:
    """``[H, W, 3]`` uint8: the image with one colour per plane instance and dark instance borders."""
    from planemesh.render import plane_colors

    col = plane_colors(instance.ravel()).reshape(*instance.shape, 3).astype(np.float64)
    out = np.asarray(rgb, dtype=np.float64).copy()
    m = instance >= 0
    out[m] = (1 - alpha) * out[m] + alpha * col[m]
    edge = np.zeros_like(m)
    edge[:, 1:] |= instance[:, 1:] != instance[:, :-1]
    edge[1:, :] |= instance[1:, :] != instance[:-1, :]
    out[edge] *= 0.3
    return np.clip(out, 0, 255).astype(np.uint8)
