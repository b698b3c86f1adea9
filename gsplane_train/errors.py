"""Errors of gsplane_train; all derive from planemesh's base so one ``except`` catches both packages."""

from __future__ import annotations

from planemesh.errors import MissingDependencyError, PlaneMeshError

__all__ = ["DatasetError", "PriorsError", "CheckpointError", "MissingDependencyError", "Interrupted"]


class DatasetError(PlaneMeshError, ValueError):
    """A posed-image dataset is unreadable or inconsistent (missing images, bad intrinsics, no points)."""


class PriorsError(PlaneMeshError, ValueError):
    """Planar priors cannot be computed from the given inputs (shape mismatch, bad mask file)."""


class CheckpointError(PlaneMeshError, ValueError):
    """A checkpoint cannot be resumed from (corrupt, foreign, or from another dataset or model)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with a note of what was kept (the command line prints it on its one line)."""
