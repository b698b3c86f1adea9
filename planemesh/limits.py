"""Budgets on the work an input may ask for, so a small hostile file cannot ask for hours or terabytes.

Each budget has a default that fits a large real scene on a 24 GB machine and can be raised with an
environment variable:

=============================  ===========  =====================================================
variable                       default      what it bounds
=============================  ===========  =====================================================
``PLANEMESH_MAX_POINTS``       50,000,000   member points of a planes.json (inline and in npz files)
``PLANEMESH_MAX_GRID_POINTS``  20,000,000   interior grid points a refinement places (``--grid-spacing``)
``PLANEMESH_MAX_SAMPLES``      40,000,000   surface samples of an evaluation (mesh size / 2 cm voxels)
``PLANEMESH_MAX_JSON_BYTES``   200,000,000  size of a planes.json or other JSON input
``PLANEMESH_MAX_ARRAY_BYTES``  2e9          one array read from a .npy/.npz file (depth, normals, masks)
=============================  ===========  =====================================================

Exceeding one raises :class:`~planemesh.errors.LimitError` (exit code 2 from the command line) before
the work starts.
"""

from __future__ import annotations

import os

from .errors import LimitError

__all__ = ["limit", "check_limit", "DEFAULTS"]

DEFAULTS = {
    "PLANEMESH_MAX_POINTS": 50_000_000,
    "PLANEMESH_MAX_GRID_POINTS": 20_000_000,
    "PLANEMESH_MAX_SAMPLES": 40_000_000,
    "PLANEMESH_MAX_JSON_BYTES": 200_000_000,
    "PLANEMESH_MAX_ARRAY_BYTES": 2_000_000_000,
}


def limit(name: str) -> int:
    """The budget ``name`` (its environment variable when set to a positive integer, else the default)."""
    text = os.environ.get(name, "").strip().replace("_", "")
    if text.isdigit() and int(text) > 0:
        return int(text)
    return DEFAULTS[name]


def check_limit(amount: float, name: str, what: str) -> None:
    """Raise :class:`LimitError` when ``amount`` exceeds the budget ``name``; ``what`` names the input."""
    cap = limit(name)
    if not amount <= cap:  # NaN fails too
        shown = f"{amount:,.0f}" if amount == amount else "an unbounded number of"
        raise LimitError(f"{what}: {shown} exceed the limit of {cap:,} (raise it with {name}=N)")
