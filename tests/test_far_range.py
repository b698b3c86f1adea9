"""Far-range depth: a room seen as one depth frame with Kinect-type quantisation (steps of about 2.85e-3 z²)
and noise, meshed as sensor frames are; the depth quantisation law read from it, the big planes found on
terraces, labels from the camera's up, and the refined terraces flat."""

from __future__ import annotations

import numpy as np
import pytest

import planemesh
from planemesh.noise import depth_quantisation, vertex_tolerance

W, H, F = 320, 240, 262.5  # a Kinect's field of view at half resolution
# GT planes in camera coordinates (x right, y down, z forward), n·p + d = 0, and their extents
FLOOR = (np.array([0.0, -1.0, 0.0]), 1.3)  # 1.3 m below the sensor
BACK = (np.array([0.0, 0.0, -1.0]), 7.0)  # 7 m away
LEFT = (np.array([1.0, 0.0, 0.0]), 1.8)
RIGHT = (np.array([-1.0, 0.0, 0.0]), 2.2)
CEIL = (np.array([0.0, 1.0, 0.0]), 1.4)
TABLE = (np.array([0.0, -1.0, 0.0]), 0.55)  # a table top 75 cm above the floor, 2-2.8 m away


PEOPLE = [(-0.5, 2.6), (0.9, 5.0)]  # (x, z) of two standing people (cylinders 0.25 m across, 1.75 m tall)


def _people(rays, best, label):
    """Two people in front of the back wall, labelled 6 and 7: curved, and nearly as flat as the wall's noise
    over a hand's width, so a detector that takes any band of points for a plane flattens them."""
    for k, (cx, cz) in enumerate(PEOPLE):
        a = rays[:, 0] ** 2 + rays[:, 2] ** 2
        b = -2.0 * (rays[:, 0] * cx + rays[:, 2] * cz)
        c = cx * cx + cz * cz - 0.25**2
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        y = t * rays[:, 1]
        on = (disc > 0) & (t > 0) & (t < best) & (y > -0.45) & (y < 1.3)
        best[on], label[on] = t[on], 6 + k


def _rays():
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    return np.stack([(u - W / 2) / F, (v - H / 2) / F, np.ones_like(u)], -1).reshape(-1, 3)


def _hit(rays, best, label, k, n, d, inside=None):
    """Rays that meet the plane ``n . p + d = 0`` (where ``inside(points)``) nearer than ``best``: label ``k``."""
    den = rays @ n
    t = np.where(np.abs(den) > 1e-9, -d / np.where(np.abs(den) > 1e-9, den, 1.0), np.inf)
    ok = (t > 0) & (t < best)
    if inside is not None:
        ok &= inside(rays * np.where(np.isfinite(t), t, 0.0)[:, None])
    best[ok], label[ok] = t[ok], k


def _sensor(rays, best, rng, a, noise, flicker):
    """The frame a Kinect-type sensor makes of the true depths ``best``: noise of ``noise`` per metre plus
    ``flicker`` quantisation steps (its depth flickers between levels at range), a smooth warp of a few mm, the
    quantisation in inverse depth (steps of ``a z²``), and the usual organized meshing."""
    z = best + rng.normal(0, noise, len(best)) * best
    z += rng.normal(0, flicker, len(best)) * a * best**2
    z *= 1 + 0.002 * np.sin(rays[:, 0] * 2.0) * np.cos(rays[:, 1] * 1.5)
    zq = 1.0 / (a * np.round(1.0 / (a * z)))
    idx = np.arange(W * H).reshape(H, W)
    q00, q01, q10, q11 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    quad = np.stack([zq[q00], zq[q01], zq[q10], zq[q11]], 1)
    keep = np.isfinite(quad).all(1) & (quad.max(1) <= 1.05 * quad.min(1))  # no edge over a 5% depth jump
    faces = np.r_[np.c_[q00, q10, q01][keep], np.c_[q01, q10, q11][keep]]
    return rays * zq[:, None], faces


def _frame(seed=0, a=2.85e-3, noise=0.0015, flicker=0.5):
    """Vertices, faces and the GT plane of each vertex (0 floor, 1 back, 2 left, 3 right, 4 ceiling, 5 table;
    6 and 7 two people), through :func:`_sensor`."""
    rng = np.random.default_rng(seed)
    rays = _rays()
    best = np.full(len(rays), np.inf)
    label = np.full(len(rays), -1)
    for k, (n, d) in enumerate([FLOOR, BACK, LEFT, RIGHT, CEIL]):
        _hit(rays, best, label, k, n, d)
    _hit(rays, best, label, 5, *TABLE, inside=lambda p: (np.abs(p[:, 0]) < 0.6) & (p[:, 2] > 2.0) & (p[:, 2] < 2.8))
    _people(rays, best, label)
    pts, faces = _sensor(rays, best, rng, a, noise, flicker)
    return pts, faces, label


def _match(planes, n, d):
    for p in planes:
        if abs(p.normal @ n) > np.cos(np.radians(4)) and abs(p.offset * np.sign(p.normal @ n) - d) < 0.1:
            return p
    return None


def test_the_quantisation_law_is_read_from_the_frame_and_nothing_else():
    v, f, _ = _frame()
    q = depth_quantisation(v)
    assert q is not None and abs(q.power - 2.0) < 0.1 and abs(q.a / 2.85e-3 - 1) < 0.1
    # the noise read from local residuals: the frame's own (1.5 mm per metre, half a step of flicker, and a
    # uniform error over a step)
    for z in (3.0, 5.0, 7.0):
        step = 2.85e-3 * z * z
        truth = np.sqrt((0.0015 * z) ** 2 + (0.5 * step) ** 2 + step**2 / 12.0)
        assert 0.8 * truth < float(q.noise(z)) < 1.5 * truth, z
    tol = vertex_tolerance(v, 0.01, q)
    far = v[:, 2] > 6.5
    assert tol[far].min() > 0.1 and tol[v[:, 2] < 3].max() < 0.06 and tol[far].min() > 3 * tol[v[:, 2] < 3].max()
    # not a sensor frame: a generated room mesh, the frame moved behind the camera, the frame unquantised
    sc = planemesh.synth.room_scene("room", voxel=0.02, seed=0)
    assert depth_quantisation(sc.vertices) is None
    found = planemesh.detect_planes((sc.vertices, sc.faces))
    assert "depth_frame" not in planemesh.refine((sc.vertices, sc.faces), found.planes).summary()
    assert depth_quantisation(v - [0, 0, 3.0]) is None
    v2, _, _ = _frame(a=1e-9)
    assert depth_quantisation(v2) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_terraced_far_walls_are_found_labelled_and_refined_flat(seed):
    v, f, label = _frame(seed)
    res = planemesh.detect_planes((v, f))
    assert res.extra["depth_quantisation"]["power"] == pytest.approx(2.0, abs=0.1)
    # up from the camera frame: -y (the floor's normal), the evidence named
    assert res.up @ np.array([0, -1.0, 0]) > 0.99 and "camera" in res.extra["up_from"]
    for name, (n, d) in {"floor": FLOOR, "back wall": BACK, "left wall": LEFT, "right wall": RIGHT}.items():
        p = _match(res.planes, n, d)
        assert p is not None, f"{name} not found"
        if name != "floor":
            assert p.label == "wall", (name, p.label)
    assert _match(res.planes, *FLOOR).label == "floor"
    # without the far-range pass the flickering terraces of the back wall, 7 m away, are not found, and the
    # camera never decides up
    off = planemesh.detect_planes((v, f), config=planemesh.DetectConfig(far_range=False))
    assert _match(off.planes, *BACK) is None and "camera" not in off.extra["up_from"]
    ref = planemesh.refine((v, f), res.planes)
    assert ref.summary()["depth_frame"]["noise_steps"] > 0.4  # the report says what refine read from the frame
    src = ref.vertex_source >= 0
    left_where_they_were = np.zeros(len(v), bool)  # input vertices kept as they were, on no plane
    left_where_they_were[ref.vertex_source[src & (ref.vertex_plane < 0)]] = True
    # the far person is not a plane: nothing of them moves (the floor and wall around their feet and edges may);
    # before the far-range handling strips of them were taken for planes and flattened.  The near one, 2.6 m
    # away, is not asserted: smoothed normals work there, and growing on them takes strips of a 25 cm cylinder
    # whose sagitta is under the noise, as it did before.
    assert left_where_they_were[label == 7].mean() > 0.9, left_where_they_were[label == 7].mean()
    # the terraced floor, back wall and side walls (seen at grazing incidence: their vertices go onto the plane
    # along their rays, where the depth error is, so the projected patches cannot fold)
    for k, (n, d) in enumerate([FLOOR, BACK, LEFT, RIGHT]):
        p = _match(res.planes, n, d)
        pid = [q.id for q in res.planes].index(p.id)
        # refined: few of each wall's vertices are left where they were ...
        assert left_where_they_were[label == k].mean() < 0.15, (k, left_where_they_were[label == k].mean())
        # ... and its plane's vertices in the output are flat against the true wall, to within a fraction of the
        # 14 cm terraces at 7 m
        dist = np.abs(ref.vertices[ref.vertex_plane == pid] @ n + d)
        assert np.sqrt(np.mean(dist**2)) < 0.03, (k, np.sqrt(np.mean(dist**2)))
    from planemesh.testing import check_refinement

    check_refinement(v, f, res.planes, ref)


def test_real_kinect_five_people_wall_and_floor_found_and_refined():
    """The real far-range frame: the wall at 6 m and the floor found, up from the camera, and refine takes most of
    both (of the vertices within 1 cm plus 2.5 sigma of the depth noise of their planes, 10% and 12% left here;
    33% and 16% before normals were let go where the noise passes the pixel spacing and the vertices two planes
    reached went by their neighbourhood)."""
    from conftest import real_path

    m = planemesh.load_mesh(real_path("kinect_five_people.ply"))
    v, f = m.vertices, m.faces
    res = planemesh.detect_planes((v, f))
    assert res.up @ np.array([0, -1.0, 0]) > 0.99 and "camera" in res.extra["up_from"]
    wall = [p for p in res.planes if abs(p.normal[2]) > 0.97 and 5.5 < abs(p.offset) < 6.5]
    floor = [p for p in res.planes if p.normal @ np.array([0, -1.0, 0]) > 0.98 and 1.2 < abs(p.offset) < 1.45]
    assert wall and floor, [(np.round(p.normal, 2), round(p.offset, 2)) for p in res.planes]
    ref = planemesh.refine((v, f), res.planes)
    src = ref.vertex_source >= 0
    left = np.zeros(len(v), bool)
    left[ref.vertex_source[src & (ref.vertex_plane < 0)]] = True
    tol = vertex_tolerance(v, 0.01, depth_quantisation(v))
    for name, group in (("wall", wall), ("floor", floor)):  # the wall comes in two or three pieces: it bends
        near = np.any([np.abs(v @ p.normal + p.offset) < tol for p in group], axis=0)
        assert near.sum() > 15_000 and left[near].mean() < 0.25, (name, near.sum(), left[near].mean())
    from planemesh.testing import check_refinement

    check_refinement(v, f, res.planes, ref)


def test_a_door_frame_proud_of_a_near_wall_stays_a_step():
    """A wall 1.1-2 m away at 25 degrees to the view, with a door-frame panel 3 cm proud of it, seen by the same
    sensor: two planes, 3 cm apart, and refine keeps them so (the tolerances there are about 1.4 cm)."""
    rng = np.random.default_rng(3)
    rays = _rays()
    best = np.full(len(rays), np.inf)
    label = np.full(len(rays), -1)
    n = np.array([np.sin(np.radians(25)), 0.0, -np.cos(np.radians(25))])
    d = np.cos(np.radians(25)) * 1.4
    _hit(rays, best, label, 0, n, d)
    inside = lambda p: (p[:, 0] > -0.25) & (p[:, 0] < 0.15) & (p[:, 1] > -0.6) & (p[:, 1] < 0.75)  # noqa: E731
    _hit(rays, best, label, 1, n, d - 0.03, inside=inside)
    v, f = _sensor(rays, best, rng, 2.85e-3, 0.0015, 0.5)
    res = planemesh.detect_planes((v, f))
    assert res.extra.get("depth_quantisation") is not None

    def near(off):  # a plane within 4 degrees and 1.2 cm of n . p + off = 0
        found = [p for p in res.planes if abs(p.normal @ n) > np.cos(np.radians(4))]
        found = [p for p in found if abs(p.offset * np.sign(p.normal @ n) - off) < 0.012]
        return found[0] if found else None

    wall, panel = near(d), near(d - 0.03)
    assert wall is not None and panel is not None and wall.id != panel.id, [(p.normal, p.offset) for p in res.planes]
    ref = planemesh.refine((v, f), res.planes)
    ids = [p.id for p in res.planes]
    for p, k, off in ((wall, 0, d), (panel, 1, d - 0.03)):
        out = ref.vertices[ref.vertex_plane == ids.index(p.id)]
        assert len(out) > 50
        assert np.median(np.abs(out @ n + off)) < 0.01, k  # on its own surface, 3 cm from the other


def _rot_x(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def test_up_from_walls_when_the_camera_looks_down():
    """A camera pitched 35 degrees down at a room (y down, z forward): the small floor in view and the walls
    are all perpendicular to or along the true up, which is 35 degrees off the image's -y.  The walls decide,
    the report says so, and the three axes of the box, which the walls and floors score alike, are told apart
    by the camera's up.  One wall direction alone does not decide (a circle of axes is perpendicular to it)."""
    from planemesh.terraces import camera_up, walls_up

    r = _rot_x(-35.0)
    true_up = r @ np.array([0, -1.0, 0])
    # back wall, two side walls, a cupboard front parallel to the back wall, a small floor, a tilted board
    normals = [r @ np.array(n, float) for n in ([0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 0, -1], [0, -1, 0])]
    normals.append(r @ (np.array([0.3, -1.0, -1.0]) / np.linalg.norm([0.3, -1.0, -1.0])))
    areas = [6.0, 2.0, 1.5, 0.8, 0.5, 0.6]
    up, evidence = camera_up(None, "none", normals, areas)
    assert up @ true_up > 0.999 and evidence.startswith("walls and floors") and "camera" in evidence
    axis, share = walls_up(normals, areas, [0, -1.0, 0])
    assert abs(axis @ true_up) > 0.999 and share == pytest.approx(10.8 / 11.4, abs=1e-6)
    # the back wall's normal is an axis of the box as well, but 55 degrees from the camera's up
    assert abs(walls_up(normals, areas, r @ np.array([0, 0, -1.0]))[0] @ (r @ np.array([0, 0, -1.0]))) > 0.999
    # only the back wall and its cupboard: no axis; the largest plane within 45 degrees of -y decides
    up, evidence = camera_up(None, "none", [normals[0], normals[3], normals[4]], [6.0, 0.8, 1.0])
    assert walls_up([normals[0], normals[3]], [6.0, 0.8], [0, -1.0, 0])[0] is None
    assert up @ true_up > 0.999 and evidence.startswith("the largest plane")


def test_normals_are_lost_where_the_depth_noise_exceeds_the_pixel_spacing():
    """Kinect-type steps with half a step of noise and a 1.6 mrad pixel pitch: the noise (0.5 * 2.85e-3 z²)
    passes the spacing (1.6e-3 z) at z = 1.12 m; nothing is lost without a model or a pitch."""
    from planemesh.noise import DepthQuantisation, normals_lost

    model = DepthQuantisation(2.85e-3, 2.0, 10, (0.5, 8.0), 0.01, noise_steps=0.5)
    z = np.array([0.5, 1.0, 1.1, 1.15, 2.0, 6.0])
    pts = np.c_[np.zeros((len(z), 2)), z]
    assert normals_lost(pts, model, 1.6e-3).tolist() == [False, False, False, True, True, True]
    assert normals_lost(pts, model, 1.6e-3, over=2.0).tolist() == [False, False, False, False, False, True]
    assert not normals_lost(pts, None, 1.6e-3).any() and not normals_lost(pts, model, 0.0).any()
