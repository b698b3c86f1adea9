"""A COLMAP text model writer (``cameras.txt``, ``images.txt``, ``points3D.txt``), the format the
synthetic datasets ship in; ``gsplane_train.colmap`` reads it back (and COLMAP's other forms)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import PosedCamera, quaternion_from_rotation

__all__ = ["write_colmap_text"]


def write_colmap_text(
    folder: str | Path,
    cameras: list[PosedCamera],
    names: list[str],
    points: np.ndarray,
    colors: np.ndarray,
    observed: np.ndarray,
    uv: np.ndarray,
) -> None:
    """Write a PINHOLE COLMAP text model into ``folder``.

    Parameters
    ----------
    cameras : list of PosedCamera
        One per image; images with equal intrinsics share a camera entry.
    names : list of str
        Image file names, one per camera.
    points : (P, 3) float64
    colors : (P, 3) int
    observed : (P, V) bool
        Which images see each point (its track).
    uv : (P, V, 2) float64
        Pixel position of each point in each image (read where ``observed``).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cam_ids: dict = {}
    cam_lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    for cam in cameras:
        if cam.camera not in cam_ids:
            cam_ids[cam.camera] = len(cam_ids) + 1
            c = cam.camera
            cam_lines.append(
                f"{cam_ids[c]} PINHOLE {c.width} {c.height} {c.fx:.10g} {c.fy:.10g} {c.cx:.10g} {c.cy:.10g}"
            )
    (folder / "cameras.txt").write_text("\n".join(cam_lines) + "\n")
    # 2D observations per image, indexed for the tracks
    obs_index = {}
    img_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    for k, (cam, name) in enumerate(zip(cameras, names)):
        q = quaternion_from_rotation(cam.R)
        img_lines.append(
            f"{k + 1} {q[0]:.12g} {q[1]:.12g} {q[2]:.12g} {q[3]:.12g} {cam.t[0]:.12g} {cam.t[1]:.12g} "
            f"{cam.t[2]:.12g} {cam_ids[cam.camera]} {name}"
        )
        ids = np.flatnonzero(observed[:, k])
        obs_index.update({(int(i), k): j for j, i in enumerate(ids)})
        img_lines.append(" ".join(f"{uv[i, k, 0]:.3f} {uv[i, k, 1]:.3f} {i + 1}" for i in ids))
    (folder / "images.txt").write_text("\n".join(img_lines) + "\n")
    pt_lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    for i, p in enumerate(points):
        track = " ".join(f"{k + 1} {obs_index[(i, k)]}" for k in np.flatnonzero(observed[i]))
        pt_lines.append(
            f"{i + 1} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {colors[i, 0]} {colors[i, 1]} {colors[i, 2]} 0.5 {track}"
        )
    (folder / "points3D.txt").write_text("\n".join(pt_lines) + "\n")
