"""Supportive Plane Correction (GSPlane Sec. 3.4 and 4.5).

Tables, shelves and floors come out of reconstruction with voids where objects
stand, ragged edges where they were occluded, and the objects welded to them.
:func:`support_correct` runs the mesh layout refinement, then, for each chosen
supportive plane:

1. **Objects** (:mod:`.objects`, :mod:`.completion`).  Faces off the plane that rise above it (all
   vertices no lower than ``contact_tolerance`` below the plane, and the face either above it or
   lying flat) are grouped into edge-connected components; a component touching the plane's patch
   boundary is an *object standing on the plane* when it touches at most ``max_outer_fraction`` of
   the patch's outer loop (walls rising from a floor touch all of it), keeps
   ``min_inside_fraction`` of its vertices over the plane's footprint (the room above a table does
   not), and is higher than ``min_object_height``.
2. **Completion** (:mod:`.completion`).  The plane is re-triangulated on a new polygon: holes whose
   boundary touches only objects or nothing (occlusion voids) are filled, the hole boundary vertices
   are excluded from the triangulation (the paper's rule), and the outer extent grows to the patch's
   convex hull or minimum enclosing rectangle across open edges and object contacts only.  Edges the
   patch shares with the rest of the scene (table sides, walls, a pillar through the floor) stay
   constraint edges with their vertex ids, so nothing kept is cracked.
3. **Detachment** (:mod:`.objects`).  Each object gets its own copies of the vertices it shared
   with anything else, and each open contact loop lying on the plane is sealed with a planar cap
   (constrained Delaunay of the loop projected on the plane), oriented against the object's faces,
   so a closed object stays closed.

Planes are processed from the highest down (:mod:`.correct`), so a table is detached from the
floor with its own objects already detached from it.  The result (:mod:`.types`) can remove or
move objects along their plane (:meth:`SupportResult.remove_object`,
:meth:`SupportResult.move_object`); the plane under them is whole.
"""

from .correct import support_correct
from .types import NoSupportivePlaneError, PatchCompletion, PlaneReport, SupportConfig, SupportObject, SupportResult

__all__ = [
    "NoSupportivePlaneError",
    "PatchCompletion",
    "PlaneReport",
    "SupportConfig",
    "SupportObject",
    "SupportResult",
    "support_correct",
]
