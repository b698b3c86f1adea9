"""The old name of :mod:`planemesh.synth`'s benchmark-scene half (rooms, cameras, ray casting, TSDF,
building a scene on disk), kept so that scripts importing ``planemesh.scenes`` go on working.
New code imports :mod:`planemesh.synth`; nothing lives here."""

from .camera import Camera
from .synth import (
    NOISE_PRESETS,
    SCENE_SIZES,
    BuiltScene,
    Scene,
    Solid,
    build_scene,
    gt_mesh,
    make_cameras,
    noise_preset,
    random_room,
    raycast,
    render_view,
    tsdf_mesh,
)

__all__ = [
    "NOISE_PRESETS",
    "SCENE_SIZES",
    "BuiltScene",
    "Camera",
    "Scene",
    "Solid",
    "build_scene",
    "gt_mesh",
    "make_cameras",
    "noise_preset",
    "random_room",
    "raycast",
    "render_view",
    "tsdf_mesh",
]
