"""The compiled collapse kernel of the seam thinning (planemesh.native) against its numpy rounds."""

import os
import shutil
import stat

import numpy as np
import pytest
from checks import check_refinement

from planemesh import RefineConfig, refine
from planemesh.native import collapse_kernel
from planemesh.synth import room_scene, scene_planes
from planemesh.testing import hausdorff_distance

HAS_CC = any(shutil.which(c) for c in (os.environ.get("CC") or "cc", "cc", "gcc"))


@pytest.fixture(scope="module")
def wavy_room():
    """A room with a voxel of noise and drift of several (the seams are rounded and bumpy)."""
    return room_scene("room", voxel=0.02, noise=0.02, seed=3)


def _refine(scene, monkeypatch, native: bool):
    monkeypatch.setenv("PLANEMESH_NATIVE", "1" if native else "0")
    assert (collapse_kernel() is not None) == (native and HAS_CC)
    return refine((scene.vertices, scene.faces), scene_planes(scene))


@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
def test_kernel_and_rounds_keep_the_same_guarantees(wavy_room, monkeypatch):
    planes = scene_planes(wavy_room)
    mesh, voxel = (wavy_room.vertices, wavy_room.faces), wavy_room.voxel_size
    # the seams as refined, before any thinning: a voxel of white noise alone puts input vertices 4 sigma off
    base = refine(mesh, planes, config=RefineConfig(concise_seams=False))
    h_base = hausdorff_distance(mesh, (base.vertices, base.faces), voxel / 2)
    fast = _refine(wavy_room, monkeypatch, True)
    slow = _refine(wavy_room, monkeypatch, False)
    for res in (fast, slow):
        check_refinement(*mesh, planes, res)
        # the thinning's own bound: within seam_tolerance_factor (1) voxel of the input, on top of the refinement's
        assert hausdorff_distance(mesh, (res.vertices, res.faces), voxel / 2) <= h_base + voxel
    # the kernel goes on until no collapse is allowed; the rounds stop when they barely progress
    assert fast.seam_vertices_removed >= 0.97 * slow.seam_vertices_removed
    assert fast.n_vertices <= 1.02 * slow.n_vertices < base.n_vertices
    q_fast, q_slow = fast.triangle_quality(), slow.triangle_quality()
    assert q_fast["min_angle_p5_deg"] >= q_slow["min_angle_p5_deg"] - 2.0


@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
def test_kernel_result_does_not_depend_on_the_numbering(wavy_room, monkeypatch):
    monkeypatch.setenv("PLANEMESH_NATIVE", "1")
    planes = scene_planes(wavy_room)
    v, f = wavy_room.vertices, wavy_room.faces
    rng = np.random.default_rng(5)
    perm = rng.permutation(len(v))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(v))
    a = refine((v, f), planes)
    b = refine((v[perm], inv[f][rng.permutation(len(f))]), planes)
    assert a.n_vertices == b.n_vertices and len(a.faces) == len(b.faces)
    key = lambda x: x[np.lexsort(x.T[::-1])]  # noqa: E731
    np.testing.assert_array_equal(key(a.vertices), key(b.vertices))


@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
def test_cache_others_may_write_to_is_not_used(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv("PLANEMESH_CACHE", str(shared))
    assert collapse_kernel() is not None  # built in a private temporary directory instead
    assert not list(shared.iterdir())
    own = tmp_path / "own"
    monkeypatch.setenv("PLANEMESH_CACHE", str(own))
    assert collapse_kernel() is not None
    built = list(own.iterdir())
    assert len(built) == 1 and built[0].suffix == ".so"
    assert not own.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def test_a_failed_build_falls_back_to_numpy(tmp_path, monkeypatch, small_scene):
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'broken compiler' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    monkeypatch.setenv("PLANEMESH_CACHE", str(tmp_path / "cache"))
    assert collapse_kernel() is None
    assert not [p for p in (tmp_path / "cache").iterdir()]  # no half-written library left
    res = refine((small_scene.vertices, small_scene.faces), scene_planes(small_scene), config=RefineConfig())
    check_refinement(small_scene.vertices, small_scene.faces, scene_planes(small_scene), res)
    assert res.seam_vertices_removed > 0
