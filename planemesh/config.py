"""Configuration of the refinement pipeline.

Every length is either absolute (metres, or the mesh's units) or, where the name
ends in ``_factor``, a multiple of the voxel size δ.  δ is taken from
``voxel_size``, else from the planes.json ``voxel_size``, else from the mesh's
median edge length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .errors import ConfigError

__all__ = ["RefineConfig", "RunOptions"]


@dataclass(frozen=True)
class RefineConfig:
    """Options of :func:`planemesh.refine`.

    Attributes
    ----------
    voxel_size : float or None
        δ.  None: planes.json ``voxel_size``, else the mesh's median edge length.
    seed_radius_factor : float
        A vertex is seeded to plane A when one of A's member points lies within
        ``seed_radius_factor * δ`` (the paper's 1.5δ) ...
    exclusion_radius_factor : float
        ... and no other plane's member point lies within ``exclusion_radius_factor * δ``
        (the paper's 0.5δ).  Vertices near points of two planes stay unassigned.
    max_distance : float or None
        Largest distance of an assigned vertex to its plane (τ).  None: per plane,
        ``clip(3 * robust_sigma, δ, max_distance_factor * δ)`` where robust_sigma
        is 1.4826 x the median absolute residual of the seed vertices.
    max_distance_factor : float
        Upper bound of the automatic τ, in δ.
    follow_drift : bool
        Measure vertices against each plane's *surface*: the plane plus a smooth offset fitted to the
        mesh around it (:mod:`planemesh.refine.drift`), so a reconstruction that sits off its plane or bows
        away from it over metres stays one region; τ is then the noise around that surface.  False:
        against the plane itself (a band of ±τ).
    max_drift_factor : float
        Farthest the surface may drift from the plane's offset, in δ (at least 6 sigma of the seeds).
    drift_cell_factor : float
        Smallest cell of the drift grid, in δ (cells are a sixth of the region's extent otherwise):
        drift shorter than about two cells, such as relief, stays in the residual.
    close_pinches : bool
        Where a region's boundary touches itself at a vertex, its unassigned neighbours near the
        plane's surface join it (a pinch otherwise costs a ring of faces left unrefined).
    twin_angle_deg : float
        Planes whose normals lie within this angle (either way round) and whose surfaces coincide
        within their tolerances are twins: each connected part they reach goes whole to one of them.
    grow : bool
        Grow the seed assignment over mesh edges to vertices within τ of the plane
        whose normal agrees (see ``normal_angle_deg``).  Needed when member points
        are sparser than the mesh (SfM points, Gaussian centres).
    normal_angle_deg : float
        Largest angle between a vertex normal (smoothed over ``normal_smoothing``
        rings, orientation ignored) and the plane normal for geometric assignment.
        Generous on purpose: per-vertex normals of reconstructed meshes are noisy.
    normal_smoothing : int
        Rings of neighbour averaging applied to vertex normals before the test.
    max_island_vertices : int
        Unassigned islands of at most this many vertices, enclosed by one plane's
        vertices and within 2τ of it, are absorbed into that plane (noise bumps).
        0 turns islands (and flaps) off.
    max_island_area_factor : float
        Larger islands are absorbed too when their area is at most this times τ² of the
        plane: on a dense mesh a bump of a given size has many more vertices (on the Kinect
        table 64 vertices cover under 2 cm²).  0: the vertex count only.
    open_regions : bool
        Morphological opening (one ring) of each plane's region: drops spurs and
        one-vertex bridges that would pinch the boundary of noisy regions.
    grid_spacing : float or None
        Spacing of the interior grid on each patch.  None: per patch
        ``max(grid_spacing_factor * δ, sqrt(patch area) / grid_cells)``.
        0: no interior points at all (fewest vertices a flat patch needs).
    grid_spacing_factor, grid_cells : float
        Parameters of the automatic spacing.
    grid_margin : float
        Grid points closer than ``grid_margin * spacing`` to the patch boundary are
        dropped (avoids slivers).
    grid_grading : float
        > 0: graded points between a patch's boundary and its grid, the grid's cells quartered
        near the boundary to ``local boundary spacing + grid_grading * distance``
        (:mod:`planemesh.refine.grading`; cells no smaller than 2δ): well-shaped triangles instead of fans of
        slivers from a dense border to the coarse grid, for some more vertices; after the concise-seams stage
        the planes are graded again from their borders after the concise-seams stage.  0: the plain grid (the paper's).
    open_boundary_tolerance_factor : float
        Boundary vertices of a patch that lie on an open boundary of the mesh (holes,
        the scan's border) and belong to no other face are dropped where the
        straightened boundary stays within ``open_boundary_tolerance_factor * δ`` of
        them (Douglas-Peucker, in the plane).  Vertices shared with other faces always
        stay.  0: keep every boundary vertex (the paper's behaviour).
    fill_hole_area_factor : float
        Holes inside a patch, bounded by vertices of no other face, with an area of at most
        ``fill_hole_area_factor * δ²`` (25 δ² by default) and every point within δ of their border are
        closed (pinholes and slits of a reconstruction, which a depth sensor leaves by the hundred on a
        table; the surface added stays within δ of the input).  0: none.
    tile_size : float or None
        A patch of at least ``min_tile_faces`` faces that cannot be refined as a whole
        (pinch, fold) is cut into square tiles of this side on its plane and each tile is
        retried: a defect then costs one tile.  None: ``tile_size_factor * δ``; 0: no tiles.
    tile_size_factor : float
    min_tile_faces : int
    min_subtile_faces : int
        A patch of at least this many faces whose repairs ran out is quartered (tiles of half
        its extent) and each quarter is retried, instead of being kept as it is.
    min_patch_faces : int
        Patches with fewer faces are not re-triangulated (their vertices are still
        moved onto the plane by ``snap_leftovers``).
    repair_iterations : int
        How many times a patch whose boundary pinches or self-intersects when
        projected is shrunk (by ``1 + repairs // 2`` face rings) and retried.
    flip_repair_rounds : int
        How many rounds of shrinking patches whose moved boundary would flip or
        collapse a neighbouring face (one face ring each) before giving up on them.
    snap_creases : bool
        With ``snap_leftovers``: unassigned vertices between two or three planes (where a wall
        meets the floor, a room's corner) move onto the planes' common line or point, where that
        is within the planes' tolerances and flips no face: sharp corners instead of a noisy bevel.
    snap_flaps : bool
        With ``snap_leftovers``: small unassigned islands (as ``max_island_vertices`` and
        ``max_island_area_factor`` say) that touch an open boundary of the mesh and border one
        plane only, within 3τ of it (the curled edge of a scan along a hole or the scan's end),
        move onto that plane where that flips no face.
    plane_bowl : float
        Last, the vertices on each tilted plane go into a paraboloid bowl this fraction of the mesh's extent
        deep (:mod:`planemesh.refine.bowl`; 0: on their planes to the rounding of their coordinates; planes along
        an axis stay exactly flat): the faces of a tilted plane then never look crossed to floating-point
        self-intersection tests (MeshLab's).
    merge_seams : bool
        After stitching, drop the seams between refined patches of one plane (tiles, quarters,
        repaired parts): vertices whose faces are all new faces on their plane are removed and
        those faces re-triangulated, without moving anything.
    concise_seams : bool
        After that, thin the seams where planes meet each other or the rest of the mesh
        (:mod:`planemesh.refine.concise`): vertices of plane borders, creases and the band of unassigned
        vertices next to a plane are removed by collapses into a neighbour (nothing moves, planar
        vertices stay on their planes, a crease vertex only slides along its line), each within
        ``seam_tolerance_factor * δ`` of the refined surface, and the rows of two planes that meet go onto
        their intersection line.  False: every border vertex stays (``--keep-borders``; ``--keep-seams``
        keeps the seams within one plane too).
    seam_tolerance_factor : float
        Bound on how far the concise-seams stage moves the refined surface, in δ (measured from where the
        refinement put each vertex: on top of the refinement's own distance to the input).
    snap_leftovers : bool
        Assigned vertices that no refined patch took (patches skipped, faces shed by
        repairs) are moved onto their plane in place where that flips or collapses
        none of their faces: flat, though not simplified.
    weld_duplicates : bool or None
        Merge vertices with bitwise-equal coordinates before refining (triangle
        soups, meshes split at UV/normal seams).  Output ids then refer to the
        first of each group of duplicates.  None (default): only when at least 1% of
        the vertices are duplicates, so a few stray coincident vertices of a surface
        mesh are not welded into a non-manifold edge.

    far_range : bool
        Where the mesh is a depth sensor's frame in its camera coordinates with quantised depth
        (:func:`planemesh.noise.depth_quantisation`), distances to a plane's surface are measured in units
        of the depth noise at each vertex, so τ is tight near the sensor and wide on a far, terraced wall,
        where the depth noise exceeds the pixel spacing normals are not asked to agree
        (:func:`planemesh.noise.normals_lost`, the test detect seeds its point search by), and planar
        vertices go onto their planes along their rays from the camera (where the depth error is).  Other
        meshes are not affected.

    How the work runs (processes, strictness, progress bars) is not an algorithm setting:
    see :class:`RunOptions`.
    """

    voxel_size: float | None = None
    seed_radius_factor: float = 1.5
    exclusion_radius_factor: float = 0.5
    max_distance: float | None = None
    max_distance_factor: float = 8.0
    follow_drift: bool = True
    max_drift_factor: float = 8.0
    drift_cell_factor: float = 20.0
    twin_angle_deg: float = 2.0
    close_pinches: bool = True
    grow: bool = True
    normal_angle_deg: float = 45.0
    normal_smoothing: int = 2
    max_island_vertices: int = 64
    max_island_area_factor: float = 64.0
    open_regions: bool = True
    grid_spacing: float | None = None
    grid_spacing_factor: float = 10.0
    grid_cells: float = 8.0
    grid_margin: float = 0.5
    grid_grading: float = 1.5
    open_boundary_tolerance_factor: float = 0.5
    fill_hole_area_factor: float = 25.0
    tile_size: float | None = None
    tile_size_factor: float = 150.0
    min_tile_faces: int = 20_000
    min_subtile_faces: int = 200
    min_patch_faces: int = 4
    repair_iterations: int = 6
    flip_repair_rounds: int = 8
    snap_leftovers: bool = True
    snap_creases: bool = True
    snap_flaps: bool = True
    merge_seams: bool = True
    concise_seams: bool = True
    seam_tolerance_factor: float = 1.0
    weld_duplicates: bool | None = None
    plane_bowl: float = 1e-10
    far_range: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("voxel_size", "max_distance"):
                if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                    raise ConfigError(f"RefineConfig.{f.name}: expected a positive number or None, got {value!r}")
            elif f.name == "grid_spacing":
                if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                    raise ConfigError(f"RefineConfig.grid_spacing: expected a number >= 0 or None, got {value!r}")
            elif isinstance(value, bool):
                continue
            elif isinstance(value, (int, float)):
                if not math.isfinite(value) or value < 0:
                    raise ConfigError(f"RefineConfig.{f.name}: expected a finite number >= 0, got {value!r}")
        if self.exclusion_radius_factor > self.seed_radius_factor:
            raise ConfigError("RefineConfig.exclusion_radius_factor: must not exceed seed_radius_factor")
        if not 0 <= self.normal_angle_deg <= 90:
            raise ConfigError(f"RefineConfig.normal_angle_deg: expected 0..90, got {self.normal_angle_deg}")
        if self.plane_bowl > 1e-6:
            raise ConfigError(f"RefineConfig.plane_bowl: expected at most 1e-6 of the extent, got {self.plane_bowl!r}")


@dataclass(frozen=True)
class RunOptions:
    """How a job runs, apart from what it computes (the result never depends on these).

    Attributes
    ----------
    workers : int or None
        Processes that work the queue of patches (forked; Linux and other systems with
        ``fork``).  None: one per core, at most 8, for meshes of 1M faces or more, else 1.
    strict : bool
        Raise :class:`planemesh.errors.PatchError` instead of skipping a patch.
    progress : bool
        Show tqdm progress bars (on stderr, and only when it is a terminal).
    """

    workers: int | None = None
    strict: bool = False
    progress: bool = False

    def __post_init__(self) -> None:
        w = self.workers
        if w is not None and not (isinstance(w, int) and not isinstance(w, bool) and w >= 1):
            raise ConfigError(f"RunOptions.workers: expected an integer >= 1 or None, got {w!r}")
        for name in ("strict", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"RunOptions.{name}: expected True or False, got {getattr(self, name)!r}")
