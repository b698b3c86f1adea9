"""``planemesh view`` on a big mesh: how long until the browser shows it, and the server's memory.

    python bench/view_bench.py MESH [--planes planes.json] [--max-faces 300000 ...] [--runs 3] [--budget 8000]

For each ``--max-faces`` value, ``--runs`` times: starts ``planemesh view MESH --port 0``, reads its URL line
(the server's "ready" time), then has headless Chromium (software WebGL: swiftshader) take a screenshot with
``--virtual-time-budget`` and measures the wall time from the server's start to the screenshot, and the share
of the 3D view drawn (pixels off the background).  A screenshot is taken again, a second budget later, until
the drawn share stops growing; "shown" is the first time within 2% of the final share.  Also the server's
resident memory once ready.  Prints medians.  Make a 1.36M-vertex room with::

    python -c "from planemesh.synth import room_scene, scene_planes; from planemesh.io import save_mesh;
    from planemesh.planes import write_planes; sc = room_scene('room', voxel=0.0045, seed=3);
    save_mesh('big.ply', sc.vertices, sc.faces); write_planes(scene_planes(sc, seed=3), 'big.planes.json')"
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FLAGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=1280,800",
         "--hide-scrollbars"]  # fmt: skip


def drawn_share(png: Path) -> float:
    """Share of the 3D view's pixels that differ from its corner (the background)."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    h, w, _ = img.shape
    # the background: the commonest colour on the image's border (a corner may sit in a notice's shadow)
    edge = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
    colours, counts = np.unique(edge, axis=0, return_counts=True)
    bg = colours[counts.argmax()]
    canvas = img[h // 5 : h - h // 10, w // 6 : w - w // 3]  # the 3D view, clear of the notices and the panel
    return float((np.abs(canvas - bg).sum(axis=2) > 30).mean())


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def one_run(chrome: str, mesh: str, planes: str | None, max_faces: int, budget: int, tmp: Path) -> dict:
    argv = [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "view", mesh, "--port", "0", "--max-faces",
            str(max_faces)] + (["--planes", planes] if planes else [])  # fmt: skip
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        line = proc.stdout.readline()
        m = re.search(r"http://\S+:(\d+)", line)
        if not m:
            raise SystemExit(f"the viewer did not start: {line}{proc.stderr.read()}")
        ready = time.monotonic() - t0
        rss = rss_mb(proc.pid)
        url = f"http://127.0.0.1:{m.group(1)}"
        shots = []
        for k in range(12):
            png = tmp / f"shot{k}.png"
            subprocess.run([chrome, *FLAGS, f"--screenshot={png}", f"--virtual-time-budget={budget}", url],
                           capture_output=True, timeout=300)  # fmt: skip
            shots.append((time.monotonic() - t0, drawn_share(png)))
            if k >= 1 and shots[-1][1] <= shots[-2][1] + 0.005:
                break
        final = max(s for _, s in shots)
        shown = next(t for t, s in shots if s >= final - 0.02)
        print("  shots (s, drawn):", [(round(t, 1), round(s, 3)) for t, s in shots], file=sys.stderr)
        return {"ready_s": ready, "rss_mb": rss, "shown_s": shown, "drawn": final}
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mesh")
    ap.add_argument("--planes")
    ap.add_argument("--max-faces", type=int, nargs="+", default=[300_000])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--budget", type=int, default=8000, help="Chromium's --virtual-time-budget (ms)")
    args = ap.parse_args()
    chrome = shutil.which("chromium-headless-shell")
    if chrome is None:
        raise SystemExit("needs chromium-headless-shell (apt-get install chromium-headless-shell)")
    with tempfile.TemporaryDirectory() as tmp:
        for mf in args.max_faces:
            runs = [one_run(chrome, args.mesh, args.planes, mf, args.budget, Path(tmp)) for _ in range(args.runs)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            each = ", ".join(f"{r['shown_s']:.1f}" for r in runs)
            print(f"--max-faces {mf:>9,}: server ready {med['ready_s']:.1f} s, RSS {med['rss_mb']:.0f} MB, "
                  f"shown {med['shown_s']:.1f} s after start ({med['drawn']:.0%} of the view drawn); runs: {each} s",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
