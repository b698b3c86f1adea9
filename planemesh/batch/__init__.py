"""A dataset of scenes through planemesh's commands, on Dask distributed (``planemesh batch``).

::

    import planemesh.batch
    rows = planemesh.batch.run("scenes.csv", "out", steps="detect,refine,evaluate",
                               step_args={"refine": "--voxel-size 0.02"})

- :mod:`~planemesh.batch.manifest`: the scenes (a CSV or a folder), checked before anything runs.
- :mod:`~planemesh.batch.scene`: the steps and their flags, a scene's content key, the task a worker runs.
- :mod:`~planemesh.batch.engine`: the Dask client (a local cluster, or any scheduler), progress, interrupts.
- :mod:`~planemesh.batch.summary`: ``summary.json``, ``summary.csv`` and the printed table.

Needs the extra ``[batch]`` (``pip install 'gsplane[batch]'``: dask and distributed).
"""

from .engine import local_client, run
from .manifest import ManifestError, Scene, read_manifest
from .scene import STEPS, BatchError, make_plan, run_scene, scene_key
from .summary import write_summary

__all__ = [
    "run",
    "local_client",
    "Scene",
    "read_manifest",
    "ManifestError",
    "BatchError",
    "STEPS",
    "make_plan",
    "run_scene",
    "scene_key",
    "write_summary",
]
