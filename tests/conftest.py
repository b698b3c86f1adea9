"""Shared fixtures: generated scenes with known planes (seeded) and invariant checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planemesh.synth import room_scene

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = REPO.parent / "shared" / "data" / "real"

_CACHE: dict = {}


def scene(kind: str, voxel: float):
    key = (kind, voxel)
    if key not in _CACHE:
        _CACHE[key] = room_scene(kind, voxel=voxel, seed=0)
    return _CACHE[key]


@pytest.fixture(scope="session")
def room():
    """Dense noisy room with furniture (~120k vertices)."""
    return scene("room", 0.015)


@pytest.fixture(scope="session")
def l_shape():
    return scene("l_shape", 0.02)


@pytest.fixture(scope="session")
def pillar():
    return scene("pillar", 0.02)


@pytest.fixture(scope="session")
def two_tables():
    return scene("two_tables", 0.02)


@pytest.fixture(scope="session")
def small_scene():
    """A small scene for property-based tests (~10k vertices)."""
    return scene("l_shape", 0.04)


def real_path(name: str) -> Path:
    path = SHARED_REAL / name
    if not path.exists():
        pytest.skip(f"real sample {path} not available")
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(0)
