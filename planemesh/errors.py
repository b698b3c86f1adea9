"""Exception hierarchy of planemesh.

Every error raised on bad input derives from :class:`PlaneMeshError`; the two
input-validation errors also derive from :class:`ValueError` so that generic
callers can catch them as such.  Messages name the offending field (a JSON path
such as ``planes[3].normal`` or an array element such as ``vertices[12]``),
what was expected and what was found.
"""

from __future__ import annotations

__all__ = [
    "PlaneMeshError",
    "InvalidMeshError",
    "PlanesSchemaError",
    "PatchError",
    "MissingDependencyError",
    "OutputError",
    "LimitError",
    "ConfigError",
]


class PlaneMeshError(Exception):
    """Base class of all planemesh errors."""


class InvalidMeshError(PlaneMeshError, ValueError):
    """The mesh is unreadable or breaks the array conventions (NaN, bad index, no faces)."""


class PlanesSchemaError(PlaneMeshError, ValueError):
    """A planes.json document (or a PlaneSet built in code) breaks the v1 schema."""


class PatchError(PlaneMeshError):
    """A planar patch could not be re-triangulated safely (raised only with ``strict=True``)."""


class MissingDependencyError(PlaneMeshError, ImportError):
    """An optional dependency is needed for this call; the message holds the install command."""


class OutputError(PlaneMeshError):
    """An output cannot be written where asked (a read-only folder, a device or folder in the way,
    two outputs on one path)."""


class LimitError(PlaneMeshError, ValueError):
    """The work an input asks for exceeds a budget of :mod:`planemesh.limits` (the message says
    which, and the environment variable that raises it)."""


class ConfigError(PlaneMeshError, ValueError):
    """An option of a config dataclass is out of range or of the wrong type."""
