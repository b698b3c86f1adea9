"""``planemesh view``: meshes, planes and objects in the browser (viser)."""

from __future__ import annotations

import signal
import sys
import threading
import time

from .common import EXIT_OK, BadInput, add_common_options, at_least_one, count

__all__ = ["add_view", "cmd_view"]


def add_view(sub) -> None:
    from planemesh.viewer.layers import DEFAULT_MAX_FACES

    v = sub.add_parser(
        "view",
        help="look at meshes, planes and objects in the browser (viser)",
        description="Serve PATHs to a browser: meshes (input and refined side by side, toggled by name), "
        "support-correct folders (planes, rest and each object; objects can be hidden, moved along their plane and "
        "the scene exported as GLB) and gsplane-train fit folders (refined and TSDF meshes, the Gaussians, the "
        "training cameras).  Colour by plane id (with a legend), refined vs kept faces, normals or vertex colours.",
    )
    v.add_argument("paths", nargs="+", metavar="PATH", help="a mesh, a support-correct folder or a fit folder")
    v.add_argument("--planes", metavar="JSON", help="planes.json: plane colours, legend, up axis (the floor)")
    v.add_argument("--report", metavar="JSON", help="refine's --report: the planes panel's areas, counts, reasons")
    v.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default: %(default)s, this machine only; 0.0.0.0 opens it to the network)",
    )
    v.add_argument("--port", type=count, default=8080, help="port (default: %(default)s; 0 picks a free one)")
    v.add_argument(
        "--max-faces",
        type=at_least_one,
        default=DEFAULT_MAX_FACES,
        metavar="N",
        help="faces sent per mesh; bigger meshes are decimated for display only (default: %(default)s)",
    )
    add_common_options(v)


def cmd_view(args) -> int:
    from planemesh.viewer import read_inputs
    from planemesh.viewer.server import Viewer

    if args.port > 65535:
        raise BadInput(f"--port: expected 0..65535, got {args.port}")
    try:
        import viser  # noqa: F401
    except ImportError:
        raise BadInput("planemesh view needs viser: pip install 'gsplane[view]'") from None
    t0 = time.perf_counter()
    scene = read_inputs(args.paths, planes=args.planes, report=args.report)
    viewer = Viewer(scene, host=args.host, port=args.port, max_faces=args.max_faces)
    names = ", ".join(layer.name for layer in scene.layers)
    print(f"planemesh view: {viewer.url} ({names}; ready in {time.perf_counter() - t0:.1f} s; Ctrl-C stops)")
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"planemesh view: listening on {args.host}: anyone who can reach this machine can look", file=sys.stderr)
    sys.stdout.flush()
    stop = threading.Event()  # Ctrl-C or SIGTERM: the usual way to end a server, so exit 0
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop.wait(0.5):
            pass
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        viewer.close()
    print("planemesh view: stopped")
    return EXIT_OK
