"""The old name of :mod:`planemesh.synth`'s test-mesh half (flat sheets, marching cubes of exact signed
distances, their planes), kept so that scripts importing ``planemesh.synthetic`` go on working.
New code imports :mod:`planemesh.synth`; nothing lives here."""

from .synth import Box, Cylinder, SceneSpec, SyntheticScene, grid_plane, room_scene, scene_planes, sdf_scene

__all__ = ["Box", "Cylinder", "SceneSpec", "SyntheticScene", "grid_plane", "room_scene", "scene_planes", "sdf_scene"]
