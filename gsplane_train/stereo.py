"""Weight-free depth and normals for RGB-only captures: plane-sweep multi-view stereo on the CPU.

What a view gets when it brings neither a depth map nor a normal map (an ordinary COLMAP model:
images, poses, sparse points).  Per reference view, at a working resolution of ``max_size`` pixels:

1. sources: the ``n_sources`` other views that see most of the same sparse points from a useful
   angle (the sparse points projected into both; no tracks needed);
2. depth range: the sparse points' depths in the view (2nd-98th percentile, widened by 30%),
   swept in ``n_depths`` fronto-parallel planes uniform in inverse depth;
3. cost: ZNCC over a ``window`` x ``window`` patch between the reference and each source warped
   onto the plane; per pixel the mean of the ``best_of`` best sources (occlusion), winner takes
   all, sub-plane refinement by a parabola through the neighbouring scores;
4. filtering: too little texture or too low a score drops the pixel, a 3x3 median removes speckle,
   and a depth survives only where at least ``min_consistent`` sources' depth maps agree with it
   (reprojected depth within ``consistency`` of theirs: geometric consistency between views);
5. normals from the filtered depth by the windowed plane fit of :func:`masks.normals_from_depth`.

Everything is relative to the scene's own depths (no length in metres), so an SfM model in any
unit gives the same maps.  Maps come back at the image resolution (nearest upsampling).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from planemesh.camera import Camera, PosedCamera
from planemesh.progress import progress_bar

from .errors import PriorsError

__all__ = ["StereoConfig", "StereoMaps", "stereo_maps", "plane_points", "select_sources", "segment_planes"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StereoConfig:
    """Options of the plane-sweep stereo.

    Attributes
    ----------
    max_size
        working resolution, longest image side in pixels.
    n_sources
        source views per reference view.
    n_depths
        fronto-parallel planes swept.
    window
        ZNCC patch side in pixels (odd).
    best_of
        per pixel, the score is the mean of this many best sources.
    min_score
        smallest aggregated ZNCC kept.
    min_texture
        smallest patch standard deviation of the grey image (0..1) kept.
    consistency
        relative depth difference two views may have and still agree.
    min_consistent
        sources that must agree with a pixel's depth.
    """

    max_size: int = 400
    n_sources: int = 4
    n_depths: int = 64
    window: int = 11
    best_of: int = 2
    min_score: float = 0.3
    min_texture: float = 0.01
    consistency: float = 0.03
    min_consistent: int = 1

    def __post_init__(self) -> None:
        if self.max_size < 32 or self.n_depths < 8 or self.n_sources < 1:
            raise PriorsError("stereo: max_size >= 32, n_depths >= 8 and n_sources >= 1 expected")
        if self.window < 3 or self.window % 2 == 0:
            raise PriorsError(f"stereo: window: expected an odd size >= 3, got {self.window}")
        if not 1 <= self.best_of <= self.n_sources:
            raise PriorsError(f"stereo: best_of: expected 1..n_sources, got {self.best_of}")


@dataclass(frozen=True, eq=False)
class StereoMaps:
    """Per view: ``depth [H, W]`` (0 = unknown) at the image resolution, and which views were its sources."""

    depth: list[np.ndarray]
    sources: list[list[int]]


def select_sources(views, points: np.ndarray, k: int, n: int) -> list[int]:
    """The ``n`` views that best see view ``k``'s sparse points: shared points weighted by their
    triangulation angle (full weight from 5 degrees, none past 60)."""
    idx = np.flatnonzero(views[k].project_in_image(points)[2])
    if not len(idx):
        return []
    p = points[idx]
    ray_k = p - views[k].centre
    ray_k /= np.maximum(np.linalg.norm(ray_k, axis=1, keepdims=True), 1e-300)
    scores = []
    for s, v in enumerate(views):
        if s == k:
            continue
        ok_s = v.project_in_image(p)[2]
        if ok_s.sum() < 3:
            continue
        ray_s = p[ok_s] - v.centre
        ray_s /= np.maximum(np.linalg.norm(ray_s, axis=1, keepdims=True), 1e-300)
        ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ray_k[ok_s], ray_s), -1, 1)))
        w = np.clip(ang / 5.0, 0, 1) * (ang < 60)
        if w.sum() > 0:
            scores.append((float(w.sum()), s))
    scores.sort(reverse=True)
    return [s for _, s in scores[:n]]


def _grey(ds, k: int, cam: Camera) -> np.ndarray:
    from PIL import Image

    img = ds.image(k)
    im = Image.fromarray(img).convert("L")
    if (cam.width, cam.height) != im.size:
        im = im.resize((cam.width, cam.height), Image.BOX)
    return np.asarray(im, dtype=np.float32) / 255.0


def _working_camera(cam: Camera, max_size: int) -> Camera:
    s = min(1.0, max_size / max(cam.width, cam.height))
    return cam.scaled(max(8, round(cam.width * s)), max(8, round(cam.height * s)))


def _depth_range(view, points: np.ndarray) -> tuple[float, float] | None:
    _, z, ok = view.project_in_image(points)
    z = z[ok]
    if len(z) < 5:
        return None
    lo, hi = np.percentile(z, [2, 98])
    return 0.7 * float(lo), 1.3 * float(hi)


class _Sweep:
    """The cost volume of one reference view."""

    def __init__(self, ref_img: np.ndarray, cam: Camera, cfg: StereoConfig):
        self.cfg, self.cam = cfg, cam
        self.box = lambda a: ndimage.uniform_filter(a, size=cfg.window, mode="nearest")
        self.ref = ref_img
        self.mu = self.box(ref_img)
        self.sd = np.sqrt(np.maximum(self.box(ref_img * ref_img) - self.mu * self.mu, 0.0))
        self.rays = cam.pixel_rays().astype(np.float64)

    def scores(self, R_rel, t_rel, src_img, src_cam: Camera, depths: np.ndarray) -> np.ndarray:
        """``[D, H, W]`` ZNCC of the source warped on each depth plane (-1 where it does not see the pixel)."""
        h, w = self.ref.shape
        ar = (self.rays.reshape(-1, 3) @ R_rel.T).astype(np.float64)
        out = np.full((len(depths), h, w), -1.0, dtype=np.float32)
        for i, d in enumerate(depths):
            x = ar * d + t_rel
            z = x[:, 2]
            zs = np.where(z > 1e-12, z, 1e-12)
            u = src_cam.fx * x[:, 0] / zs + src_cam.cx - 0.5
            v = src_cam.fy * x[:, 1] / zs + src_cam.cy - 0.5
            inside = (z > 1e-12) & (u >= 0) & (u <= src_cam.width - 1) & (v >= 0) & (v <= src_cam.height - 1)
            s = ndimage.map_coordinates(src_img, [v, u], order=1, mode="nearest").reshape(h, w)
            valid = inside.reshape(h, w).astype(np.float32)
            s = s * valid
            cover = self.box(valid)
            mu_s = self.box(s)
            sd_s = np.sqrt(np.maximum(self.box(s * s) - mu_s * mu_s, 0.0))
            ncc = (self.box(self.ref * s) - self.mu * mu_s) / np.maximum(self.sd * sd_s, 1e-6)
            out[i] = np.where((cover > 0.999) & (sd_s > 0.5 * self.cfg.min_texture), np.clip(ncc, -1, 1), -1.0)
        return out


def _sweep_view(ds, k: int, sources: list[int], cams: list[Camera], greys: dict, depth_range, cfg: StereoConfig):
    views = ds.views
    near, far = depth_range
    inv = np.linspace(1.0 / near, 1.0 / far, cfg.n_depths)
    depths = 1.0 / inv
    sweep = _Sweep(greys[k], cams[k], cfg)
    vol = []
    for s in sources:
        R_rel = views[s].R @ views[k].R.T
        t_rel = views[s].t - R_rel @ views[k].t
        vol.append(sweep.scores(R_rel, t_rel, greys[s], cams[s], depths))
    vol = np.stack(vol)  # [S, D, H, W]
    b = min(cfg.best_of, len(sources))
    agg = np.sort(vol, axis=0)[-b:].mean(axis=0)  # [D, H, W]
    best = np.argmax(agg, axis=0)
    score = np.take_along_axis(agg, best[None], axis=0)[0]
    # parabola through the neighbouring scores, in inverse depth
    i0 = np.clip(best - 1, 0, cfg.n_depths - 1)
    i2 = np.clip(best + 1, 0, cfg.n_depths - 1)
    s0 = np.take_along_axis(agg, i0[None], axis=0)[0]
    s2 = np.take_along_axis(agg, i2[None], axis=0)[0]
    denom = s0 - 2 * score + s2
    curved = (denom < -1e-6) & (best > 0) & (best < cfg.n_depths - 1)
    shift = np.divide(0.5 * (s0 - s2), denom, out=np.zeros_like(denom), where=curved)
    step = inv[1] - inv[0]
    inv_best = inv[best] + np.clip(shift, -0.5, 0.5) * step
    depth = 1.0 / inv_best
    ok = (score >= cfg.min_score) & (sweep.sd >= cfg.min_texture) & (best > 0) & (best < cfg.n_depths - 1)
    depth = np.where(ok, depth, 0.0)
    med = ndimage.median_filter(depth, size=3, mode="nearest")
    depth = np.where((depth > 0) & (np.abs(med - depth) < cfg.consistency * depth), depth, 0.0)
    return depth


def _consistent(views, cams, depths: list[np.ndarray], k: int, sources: list[int], cfg: StereoConfig) -> np.ndarray:
    """Pixels of view ``k`` whose depth at least ``min_consistent`` sources' depth maps confirm."""
    d = depths[k]
    valid = d > 0
    if not valid.any():
        return valid
    rays = cams[k].pixel_rays()[valid]
    pc = rays * d[valid][:, None]
    pw = (pc - views[k].t) @ views[k].R
    votes = np.zeros(int(valid.sum()), dtype=np.int32)
    for s in sources:
        uv, z, inside = PosedCamera(cams[s], views[s].R, views[s].t).project_in_image(pw, min_depth=1e-12)
        u, v = np.floor(uv[inside]).astype(np.int64).T
        other = np.zeros(len(z))
        other[inside] = depths[s][v, u]
        votes += (other > 0) & (np.abs(other - z) < cfg.consistency * np.maximum(z, 1e-12))
    out = np.zeros_like(valid)
    out[valid] = votes >= min(cfg.min_consistent, len(sources))
    return out


def _upsample(a: np.ndarray, width: int, height: int) -> np.ndarray:
    h, w = a.shape[:2]
    ys = np.minimum(((np.arange(height) + 0.5) * h / height).astype(np.int64), h - 1)
    xs = np.minimum(((np.arange(width) + 0.5) * w / width).astype(np.int64), w - 1)
    return a[ys][:, xs]


def plane_points(view, masks, depth: np.ndarray, *, per_view: int = 1500) -> np.ndarray:
    """``[M, 3]`` world points of a view's planar pixels (``masks.instance >= 0`` with known ``depth``,
    the segment planes' depth of :func:`segment_planes`) on a regular lattice of about
    ``2 * per_view`` pixels: dense points where SfM left none (cobblestones, plaster, surfaces seen at
    a grazing angle), for the lifting.  A fixed lattice, so a pixel that one run keeps and another
    drops changes one point, not the sample."""
    h, w = depth.shape
    step = max(1, int(round(np.sqrt(h * w / (2.0 * per_view)))))
    ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
    pick = (ys * w + xs).ravel()
    pick = pick[(depth.ravel()[pick] > 0) & (masks.instance.ravel()[pick] >= 0)]
    return view.to_world(view.rays().reshape(-1, 3)[pick] * depth.ravel()[pick, None])


def stereo_maps(ds, *, config: StereoConfig | None = None, views=None, progress: bool = False) -> StereoMaps:
    """Plane-sweep depth maps of the views ``views`` (indices; default all) from the images, poses and
    sparse points of ``ds`` (a :class:`gsplane_train.data.Dataset`).  Views that no other view sees
    with parallax get an all-zero map (logged)."""
    cfg = config or StereoConfig()
    n = len(ds)
    want = list(range(n)) if views is None else sorted(set(views))
    if not len(ds.points):
        raise PriorsError(f"{ds.root}: stereo needs the model's sparse points (none)")
    cams = [_working_camera(v.camera, cfg.max_size) for v in ds.views]
    sources = {k: select_sources(ds.views, ds.points, k, cfg.n_sources) for k in want}
    need = sorted(set(want) | {s for k in want for s in sources[k]})  # the consistency check reads the sources' maps
    for k in need:
        if k not in sources:
            sources[k] = select_sources(ds.views, ds.points, k, cfg.n_sources)
    greys: dict[int, np.ndarray] = {}
    work: list[np.ndarray] = [np.zeros((c.height, c.width)) for c in cams]
    bar = progress_bar(enabled=progress, total=len(need), desc="stereo depth", unit="view")
    try:
        for k in need:
            src = sources[k]
            for j in (k, *src):
                if j not in greys:
                    greys[j] = _grey(ds, j, cams[j])
            rng = _depth_range(ds.views[k], ds.points)
            if not src or rng is None:
                log.warning("view %s: no source view or sparse points to sweep; no stereo depth", ds.views[k].name)
            else:
                work[k] = _sweep_view(ds, k, src, cams, greys, rng, cfg)
            bar.update()
    finally:
        bar.close()
    out = []
    for k in range(n):
        if k not in want:
            out.append(np.zeros((ds.views[k].camera.height, ds.views[k].camera.width)))
            continue
        d = np.where(_consistent(ds.views, cams, work, k, sources[k], cfg), work[k], 0.0)
        c = ds.views[k].camera
        frac = float((d > 0).mean())
        log.info("view %s: stereo depth on %.0f%% of the pixels", ds.views[k].name, 100 * frac)
        out.append(_upsample(d, c.width, c.height))
    return StereoMaps(out, [sources.get(k, []) for k in range(n)])


def segment_planes(
    depth: np.ndarray,
    rays: np.ndarray,
    labels: np.ndarray,
    *,
    tol: float = 0.01,
    min_share: float = 0.25,
    fill: float = 0.8,
    hypotheses: int = 64,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-planar normals and depth from sparse stereo depth, per image segment.

    ``labels`` ``[H, W]`` (>= 1; e.g. :func:`masks.segment_labels` of the RGB image).  Per segment with
    30 pixels of depth or more: RANSAC (``hypotheses`` triples, inliers within ``tol`` of the
    segment's median depth), least squares on the inliers; kept when at least ``min_share`` of its
    depth pixels (and 30) are inliers and the inliers span a patch, not a line; then again on the
    rest, up to three planes (a segment that straddles a crease).  The inliers get the plane's normal
    (facing the camera) and depth; when the first plane holds at least ``fill`` of the depth pixels
    the segment's pixels without depth get them too.  Everything else keeps the stereo depth and no
    normal.

    Windowed normals of stereo depth are poor (a few pixels of a noisy depth); a segment pools
    hundreds of them, which is what the planar priors need.
    """
    h, w = depth.shape
    rng = np.random.default_rng(seed)
    lab = np.asarray(labels, dtype=np.int64).ravel()
    d = depth.ravel()
    r = rays.reshape(-1, 3)
    p = r * d[:, None]
    out_d = d.copy()
    nrm = np.zeros((h * w, 3))
    order = np.argsort(lab, kind="stable")
    bounds = np.flatnonzero(np.diff(lab[order])) + 1
    for members in np.split(order, bounds):
        known = members[d[members] > 0]
        first = True
        for _ in range(3):  # a segment that straddles planes (one colour across a crease): a plane each
            if len(known) < 30:
                break
            found = _ransac_plane(p[known], tol * float(np.median(d[known])), hypotheses, rng)
            if found is None:
                break
            normal, offset, inl = found
            frac = inl.mean()
            if frac < min_share or inl.sum() < 30:
                break
            take = known[inl]
            if first and frac >= fill:
                take = np.concatenate([take, members[d[members] <= 0]])
            den = r[take] @ normal
            with np.errstate(divide="ignore", invalid="ignore"):
                z = -offset / den
            good = np.isfinite(z) & (z > 0) & (np.abs(den) > 0.05)
            if good.any():
                out_d[take[good]] = z[good]
                nrm[take[good]] = -normal if float(normal @ r[take[good][0]]) > 0 else normal
            known = known[~inl]
            first = False
    return nrm.reshape(h, w, 3), out_d.reshape(h, w)


def _ransac_plane(q: np.ndarray, thr: float, hypotheses: int, rng):
    """``(normal, offset, inliers)`` of the dominant plane of points ``q`` (RANSAC on triples, least squares
    on the inliers), or None when the inliers are a line rather than a patch."""
    idx = rng.integers(0, len(q), size=(hypotheses, 3))
    a, b, c = q[idx[:, 0]], q[idx[:, 1]], q[idx[:, 2]]
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 1e-12
    if not ok.any():
        return None
    n = n[ok] / ln[ok, None]
    off = -np.einsum("ij,ij->i", n, a[ok])
    sample = q if len(q) <= 400 else q[rng.choice(len(q), 400, replace=False)]
    best = int(np.argmax((np.abs(sample @ n.T + off) < thr).sum(axis=0)))
    inl = np.abs(q @ n[best] + off[best]) < thr
    if inl.sum() < 3:
        return None
    mean = q[inl].mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((q[inl] - mean).T))
    if np.sqrt(max(evals[1], 0.0)) < 5 * np.sqrt(max(evals[0], 0.0)) + 1e-12:
        return None
    normal = evecs[:, 0]
    offset = -float(normal @ mean)
    return normal, offset, np.abs(q @ normal + offset) < thr
