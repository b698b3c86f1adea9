"""Look at meshes, planes and objects in the browser (``planemesh view``; viser, extra ``[view]``).

::

    import planemesh
    result = planemesh.refine(mesh, planes)
    viewer = planemesh.view(result, planes)   # prints nothing; viewer.url is the address
    ...
    viewer.close()

- :mod:`~planemesh.viewer.layers`: what is shown, as arrays: face planes, colour modes, legend, display
  decimation (no viser, no browser);
- :mod:`~planemesh.viewer.sources`: the inputs (meshes, support-correct and fit folders), checked first;
- :mod:`~planemesh.viewer.panel`: the planes panel's rows, from a refine report;
- :mod:`~planemesh.viewer.server`: the viser server and its GUI.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import MissingDependencyError
from .layers import DEFAULT_MAX_FACES, Layer
from .sources import Scene, ViewerInputError, layer_of_mesh, read_inputs

__all__ = ["view", "scene_of", "read_inputs", "Scene", "Layer", "ViewerInputError"]


def _planes(planes):
    if planes is None:
        return None
    from ..planes import PlaneSet, read_planes

    return planes if isinstance(planes, PlaneSet) else read_planes(planes)


def scene_of(items, planes=None) -> Scene:
    """The :class:`Scene` of Python objects: ``RefineResult``, ``SupportResult``, ``MeshData``, ``(vertices,
    faces)``, or paths (as the command line takes them); one item or a list."""
    from ..io import MeshData
    from ..refine import RefineResult
    from ..refine.regions import planar_face_labels
    from ..support import SupportResult

    items = list(items) if isinstance(items, (list, tuple)) and not _is_arrays(items) else [items]
    plane_set = _planes(planes)
    paths = [p for p in items if isinstance(p, (str, os.PathLike))]
    scene = read_inputs(paths, planes=None) if paths else Scene()
    scene.planes = plane_set if plane_set is not None else scene.planes
    sources = 1 + max((la.source for la in scene.layers), default=-1)
    for k, it in enumerate(x for x in items if not isinstance(x, (str, os.PathLike))):
        name = f"mesh_{k}"
        first = len(scene.layers)
        if isinstance(it, RefineResult):
            fp = planar_face_labels(it.faces, it.vertex_plane)
            scene.layers.append(Layer(f"refined_{k}", it.vertices, it.faces, fp, fp >= 0))
        elif isinstance(it, SupportResult):
            ups = {f"object_{o.index}": np.asarray(o.up, dtype=np.float64) for o in it.objects}
            for part, v, f in it.scene_parts():
                layer = layer_of_mesh(part, v, f, scene.planes, group=part.split("_")[0])
                layer.up = ups.get(part)
                scene.layers.append(layer)
        elif isinstance(it, MeshData):
            scene.layers.append(
                layer_of_mesh(name, it.vertices, it.faces, scene.planes, vertex_colors=it.vertex_colors)
            )
        elif _is_arrays(it):
            scene.layers.append(layer_of_mesh(name, np.asarray(it[0]), np.asarray(it[1]), scene.planes))
        else:
            raise ViewerInputError(f"view: cannot show a {type(it).__name__}")
        for layer in scene.layers[first:]:
            layer.source = sources + k
    return scene


def _is_arrays(x) -> bool:
    return isinstance(x, tuple) and len(x) == 2 and all(isinstance(a, np.ndarray) for a in x)


def view(items, planes=None, *, host: str = "127.0.0.1", port: int = 0, max_faces: int = DEFAULT_MAX_FACES):
    """Serve ``items`` (see :func:`scene_of`) and return the running :class:`~planemesh.viewer.server.Viewer`
    (``.url``, ``.close()``); ``port=0`` picks a free port."""
    try:
        import viser  # noqa: F401
    except ImportError:
        raise MissingDependencyError("planemesh view needs viser: pip install 'gsplane[view]'") from None
    from .server import Viewer

    return Viewer(scene_of(items, planes), host=host, port=port, max_faces=max_faces)
