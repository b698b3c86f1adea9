"""Meshes built to fold under refinement: refine (and support-correct) must add no self-intersection.

Each case is noisy at the scale of the voxel, so projecting, snapping and collapsing move vertices by about as
much as the faces around them are wide, the regime where faces fold through their neighbours."""

from __future__ import annotations

import numpy as np
import pytest

from planemesh import Plane, PlaneSet, RunOptions, refine
from planemesh.intersections import new_self_intersections, self_intersecting_pairs
from planemesh.synth import grid_plane
from planemesh.testing import check_refinement

RUN = RunOptions(progress=False, workers=1)


def _sheet(n, spacing, rng, noise):
    v, f = grid_plane(n, n, spacing=spacing)
    v = v.copy()
    v[:, :2] += rng.uniform(-0.3, 0.3, (len(v), 2)) * spacing  # irregular, as marching cubes leaves it
    v[:, 2] = noise * rng.standard_normal(len(v))
    return v, f


def _refined(v, f, planes, voxel):
    res = refine((v, f), PlaneSet(planes, voxel_size=voxel), run=RUN)
    check_refinement(v, f, PlaneSet(planes, voxel_size=voxel), res)  # includes: no new self-intersection
    return res


@pytest.mark.parametrize("seed", range(3))
def test_a_crease_with_slivers_across_it(seed):
    """A floor meeting a wall at a bevelled crease whose vertices wander across the crease line, with slivers
    along it: crease snapping and the concise seams move them onto the line."""
    rng = np.random.default_rng(seed)
    n, h = 24, 0.02
    floor, ff = _sheet(n, h, rng, 0.15 * h)
    wall, wf = _sheet(n, h, rng, 0.15 * h)
    wall = wall[:, [2, 1, 0]]  # x = noise, z along the wall
    wall[:, 2] += 1.5 * h
    v = np.vstack([floor, wall])
    f = np.vstack([ff, wf + len(floor)])
    m = n + 1
    fl, wl = np.arange(m), len(floor) + np.arange(m)  # the floor's row at x = 0 and the wall's at z = 1.5 h, by y
    bevel = [[fl[i], fl[i + 1], wl[i]] for i in range(n)] + [[fl[i + 1], wl[i + 1], wl[i]] for i in range(n)]
    f = np.vstack([f, np.array(bevel)])
    v[fl, 0] = rng.uniform(-0.3, 0.3, m) * h  # across the crease line, both ways
    v[wl, 2] = 1.5 * h + rng.uniform(-0.3, 0.3, m) * h
    v[wl, 0] = rng.uniform(-0.3, 0.3, m) * h
    planes = [Plane(id=0, normal=[0, 0, 1], offset=0.0), Plane(id=1, normal=[1, 0, 0], offset=0.0)]
    assert len(self_intersecting_pairs(v, f)) == 0
    _refined(v, f, planes, h)


@pytest.mark.parametrize("seed", range(3))
def test_a_drifting_wall_with_bumps_on_both_sides(seed):
    """A wall drifting by several voxels, with kept bumps standing out of it on both sides: the new faces of
    the plane must not cut through the bumps' flanks."""
    rng = np.random.default_rng(10 + seed)
    n, h = 48, 0.01
    v, f = _sheet(n, h, rng, 0.4 * h)
    x, y = v[:, 0], v[:, 1]
    v[:, 2] += 1.5 * h * np.sin(2 * np.pi * x / 0.35) * np.cos(2 * np.pi * y / 0.5)  # smooth drift
    for _ in range(12):
        c = rng.uniform(0.05, 0.42, 2)
        r = rng.uniform(0.015, 0.04)
        bump = np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2) / (2 * r * r))
        v[:, 2] += rng.choice([-1, 1]) * rng.uniform(2.5, 5) * h * bump
    assert len(self_intersecting_pairs(v, f)) == 0
    _refined(v, f, [Plane(id=0, normal=[0, 0, 1], offset=0.0)], h)


@pytest.mark.parametrize("gap", [0.3, 0.8])
def test_a_double_layer_of_one_plane(gap):
    """Both faces of a thin wall (a TSDF double layer), ``gap`` voxels apart, facing away from each other and
    joined at their rim: both lie within the plane's tolerance, and their patches overlap on it."""
    rng = np.random.default_rng(int(gap * 10))
    n, h = 30, 0.01
    top, tf = _sheet(n, h, rng, gap * h / 10)  # noise that keeps the layers apart
    bottom, bf = _sheet(n, h, rng, gap * h / 10)
    bottom[:, :2] = top[:, :2]  # the same outline: the rim joins them
    top[:, 2] += 0.5 * gap * h
    bottom[:, 2] -= 0.5 * gap * h
    inner = np.ones(len(top), dtype=bool)
    m = n + 1
    grid = np.arange(m * m).reshape(m, m)
    inner[np.r_[grid[0], grid[-1], grid[:, 0], grid[:, -1]]] = False
    # the rim's vertices are the top's (the bottom's copies are welded away), the bottom faces away
    remap = np.arange(m * m)
    remap[inner] = m * m + np.arange(int(inner.sum()))
    v = np.vstack([top, bottom[inner]])
    bf = bf[inner[bf].any(axis=1)]  # a corner face of the rim's three vertices only would be the top's twin
    f = np.vstack([tf, remap[bf][:, ::-1]])
    assert len(self_intersecting_pairs(v, f)) == 0
    _refined(v, f, [Plane(id=0, normal=[0, 0, 1], offset=0.0)], h)


def test_the_invariant_sees_a_fold():
    """The check itself: a vertex pushed through its neighbours makes new pairs that the input did not have."""
    v, f = grid_plane(8, 8, spacing=0.1)
    w = v.copy()
    w[27, 0] += 0.25
    assert len(new_self_intersections(v, f, w, f)) > 0
    assert len(new_self_intersections(v, f, v.copy(), f[::-1])) == 0


def test_a_tilted_plane_looks_flat_to_floating_point_clients():
    """MeshLab tests faces in floating point: on a refined plane tilted off the axes, its vertices exactly on the
    plane (to rounding), it selects faces that only share the plane; with the bowl of 1e-10 of the extent (the
    default), none, and the vertices stay within 1e-9 of the extent of their plane."""
    ml = pytest.importorskip("pymeshlab")
    from planemesh import RefineConfig

    rng = np.random.default_rng(4)
    v, f = _sheet(60, 0.02, rng, 0.004)
    n = np.array([0.3, -0.2, 1.0])
    n /= np.linalg.norm(n)
    # tilt the sheet onto the plane n . x = 0.4 (a rotation taking z to n), off the origin
    z = np.array([0.0, 0.0, 1.0])
    k = np.cross(z, n)
    s, c = np.linalg.norm(k), float(z @ n)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]]) / s
    rot = np.eye(3) + s * kx + (1 - c) * kx @ kx
    v = v @ rot.T + 0.4 * n + np.array([1.3, -0.7, 0.0]) - (np.array([1.3, -0.7, 0.0]) @ n) * n
    planes = PlaneSet([Plane(id=0, normal=n, offset=-0.4)], voxel_size=0.02)

    def selected(res):
        ms = ml.MeshSet()
        ms.add_mesh(ml.Mesh(vertex_matrix=res.vertices, face_matrix=res.faces.astype(np.int32)))
        ms.compute_selection_by_self_intersections_per_face()
        return int(ms.current_mesh().selected_face_number())

    flat = refine((v, f), planes, config=RefineConfig(plane_bowl=0.0), run=RUN)
    bowl = refine((v, f), planes, run=RUN)
    assert selected(flat) > 0  # rounding noise seen as crossings
    assert selected(bowl) == 0
    check_refinement(v, f, planes, bowl)
    on = bowl.vertex_plane >= 0
    d = np.abs(bowl.vertices[on] @ n - 0.4)
    assert 0 < d.max() <= 1e-9 * np.ptp(v, axis=0).max()
