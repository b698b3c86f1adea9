"""The viser server of ``planemesh view``: the scene's layers as nodes, the GUI that switches them.

Each layer is sent once per colour mode as compact buffers (float32 vertices, uint32 faces; one node per
face group for the per-face modes, one GLB with vertex colours for the per-vertex ones), decimated for
display only above ``max_faces`` (the GUI says so).  The server holds the layers' arrays (memory in
proportion to the meshes) and serves any number of browser tabs.
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
from pathlib import Path

import numpy as np

from ..errors import PlaneMeshError
from .layers import DEFAULT_MAX_FACES, MODES, Layer, colours, display_mesh, legend, split_by_label, up_direction
from .panel import plane_rows, rows_markdown
from .sources import Scene

__all__ = ["Viewer", "PortInUseError", "free_port", "display_layer", "move_along", "export_glb"]


class PortInUseError(PlaneMeshError, OSError):
    """The port asked for is taken (``--port 0`` picks a free one)."""


def free_port(host: str, port: int) -> int:
    """``port`` if it can be bound on ``host`` (0: a free one, chosen by the system), else PortInUseError."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise PortInUseError(
                f"--port {port}: cannot listen on {host}:{port} ({exc.strerror}); --port 0 picks a free one"
            ) from None
        return s.getsockname()[1]


def display_layer(layer: Layer, max_faces: int) -> tuple[Layer, str | None]:
    """The layer as shown: itself, or decimated for display (labels and colours carried over) with a note."""
    vid, faces, kept = display_mesh(layer.vertices, layer.faces, max_faces)
    if kept is None:
        return layer, None
    shown = Layer(
        layer.name,
        layer.vertices[vid],
        faces,
        layer.face_plane[kept],
        layer.refined[kept],
        vertex_colors=None if layer.vertex_colors is None else layer.vertex_colors[vid],
        group=layer.group,
        up=layer.up,
        extra=layer.extra,
    )
    note = f"{layer.name}: shown at {len(faces):,} of {len(layer.faces):,} faces (decimated for display only)"
    return shown, note


def move_along(offset, up) -> np.ndarray:
    """An object's move: ``offset`` projected onto its plane (the rule of ``SupportResult.move_object``)."""
    from ..support.types import along_plane

    return along_plane(offset, up)


def export_glb(layers: list[Layer], offsets: dict[str, np.ndarray], hidden: set[str], target: Path) -> Path:
    """The shown scene as GLB at ``target`` (or ``<stem>_2.glb``, ...: never over a file), named nodes, written
    atomically; objects moved by their offsets, hidden layers left out."""
    import trimesh

    from ..io import atomic_write

    scene = trimesh.Scene()
    for layer in layers:
        if layer.name in hidden or len(layer.faces) == 0:
            continue
        v = layer.vertices + offsets.get(layer.name, 0.0)
        node = layer.name.split("/")[-1]
        scene.add_geometry(trimesh.Trimesh(v, layer.faces, process=False), node_name=node, geom_name=node)
    path, k = target, 2
    while path.exists():
        path = target.with_name(f"{target.stem}_{k}{target.suffix}")
        k += 1
    data = scene.export(file_type="glb")
    atomic_write(path, lambda fh: fh.write(data))
    return path


class Viewer:
    """A running ``planemesh view`` server: ``url``, ``close()``; the GUI state is per server."""

    def __init__(self, scene: Scene, *, host: str = "127.0.0.1", port: int = 8080, max_faces: int = DEFAULT_MAX_FACES):
        import viser

        port = free_port(host, port)
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: the command prints its own line
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host, self.port = host, port
        self.url = f"http://{'localhost' if host in ('127.0.0.1', '::1') else host}:{port}"
        self.scene = scene
        self.lock = threading.Lock()
        self.shown: list[Layer] = []
        self.notes = list(scene.notes)
        for layer in scene.layers:
            shown, note = display_layer(layer, max_faces)
            self.shown.append(shown)
            if note:
                self.notes.append(note)
        self.mode = "plane id" if any((la.face_plane >= 0).any() for la in scene.layers) else "normals"
        self.wireframe = False
        self.highlight: int | None = None
        self.visible = {la.name: True for la in scene.layers}
        self.offsets: dict[str, np.ndarray] = {}  # objects moved along their planes
        self.handles: dict[str, list] = {}
        self.frames = {}
        self.up, self.up_reason = up_direction(scene.planes)
        side = np.cross(self.up, [1.0, 0.0, 0.0] if abs(self.up[0]) < 0.9 else [0.0, 1.0, 0.0])
        self.side = side / np.linalg.norm(side)
        sources = {la.source for la in scene.layers} | {p.source for p in scene.points}
        self.layout = "side by side" if len(sources) > 1 else "overlaid"
        self.server.gui.configure_theme(control_width="large", show_logo=False)
        self.server.scene.set_up_direction(tuple(float(x) for x in self.up))
        for i, layer in enumerate(self.shown):
            self.frames[layer.name] = self.server.scene.add_frame(f"/layer_{i}", show_axes=False)
            self._draw(i)
        self._draw_extras()
        self._place()
        self._gui()

    # -- scene -------------------------------------------------------------------------------------------------
    def _source_offsets(self) -> dict[int, np.ndarray]:
        """Where each input goes: side by side along one horizontal axis (a tenth of a width apart), or all at
        their own coordinates."""
        spans: dict[int, list] = {}
        for la in self.scene.layers:
            if len(la.vertices):
                spans.setdefault(la.source, []).append(la.vertices @ self.side)
        for pc in self.scene.points:
            if len(pc.points):
                spans.setdefault(pc.source, []).append(pc.points @ self.side)
        out, at = {}, None
        for src in sorted(spans):
            s = np.concatenate(spans[src])
            lo, hi = float(s.min()), float(s.max())
            if self.layout != "side by side" or at is None:
                out[src] = np.zeros(3)
                at = hi
            else:
                shift = at + 0.1 * (hi - lo) - lo
                out[src] = shift * self.side
                at = hi + shift
        return out

    def _place(self) -> None:
        """Move every node to its input's place (objects also by their moves), then frame the camera on it all."""
        self.source_offset = off = self._source_offsets()
        zero = np.zeros(3)
        for la in self.scene.layers:
            self.frames[la.name].position = tuple(off.get(la.source, zero) + self.offsets.get(la.name, zero))
        for h, item in self.extra_handles:
            base = getattr(item, "centre", zero)
            h.position = tuple(np.asarray(base) + off.get(item.source, zero))
        pts = [la.vertices + off.get(la.source, zero) for la in self.scene.layers if len(la.vertices)]
        pts += [p.points + off.get(p.source, zero) for p in self.scene.points if len(p.points)]
        allp = np.concatenate(pts) if pts else np.zeros((1, 3))
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        centre, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) or 1.0
        up, side = self.up, self.side
        eye = centre + diag * (0.85 * up - 0.3 * side - 0.7 * np.cross(up, side))
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up = tuple(eye), tuple(centre), tuple(up)
        for client in self.server.get_clients().values():
            client.camera.position, client.camera.look_at = tuple(eye), tuple(centre)

    def _draw(self, i: int) -> None:
        layer, name = self.shown[i], self.shown[i].name
        for h in self.handles.pop(name, []):
            h.remove()
        handles = []
        if len(layer.faces):
            kind, *data = colours(layer, self.mode, highlight=self.highlight)
            if kind == "vertices" and not self.wireframe:
                handles.append(self._vertex_coloured(f"/layer_{i}/all", layer, data[0]))
            else:
                labels, rgb = data if kind == "faces" else (np.zeros(len(layer.faces), np.int64), {0: (150,) * 3})
                for lab, (v, f) in split_by_label(layer.vertices, layer.faces, labels).items():
                    handles.append(
                        self.server.scene.add_mesh_simple(
                            f"/layer_{i}/g{lab + 1}",
                            v.astype(np.float32),
                            f.astype(np.uint32),
                            color=rgb.get(lab, (150, 150, 150)),
                            wireframe=self.wireframe,
                            side="double",
                            cast_shadow=False,  # no shadow pass: half the drawing, and software WebGL keeps up
                            receive_shadow=False,
                        )
                    )
        self.handles[name] = handles
        self.frames[name].visible = self.visible[name]

    def _vertex_coloured(self, node: str, layer: Layer, rgb: np.ndarray):
        import trimesh

        mesh = trimesh.Trimesh(layer.vertices.astype(np.float32), layer.faces, vertex_colors=rgb, process=False)
        return self.server.scene.add_mesh_trimesh(node, mesh, cast_shadow=False, receive_shadow=False)

    def _draw_extras(self) -> None:
        """The Gaussians as point clouds, the training cameras as frusta with their images."""
        from ..camera import quaternion_from_rotation

        self.extra_handles = []
        pts = [la.vertices for la in self.scene.layers if len(la.vertices)] + [p.points for p in self.scene.points]
        allp = np.concatenate(pts) if pts else np.zeros((1, 3))
        diag = float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0))) or 1.0
        for k, pc in enumerate(self.scene.points):
            h = self.server.scene.add_point_cloud(
                f"/points_{k}", pc.points.astype(np.float32), pc.colors, point_size=0.003 * diag
            )
            self.extra_handles.append((h, pc))
        for k, cam in enumerate(self.scene.cameras):
            h = self.server.scene.add_camera_frustum(
                f"/cameras/{k}",
                fov=cam.fov_y,
                aspect=cam.aspect,
                scale=0.04 * diag,
                image=cam.image,
                wxyz=tuple(quaternion_from_rotation(cam.rotation)),
                position=tuple(cam.centre),
            )
            self.extra_handles.append((h, cam))

    # -- GUI ---------------------------------------------------------------------------------------------------
    def _gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown("**planemesh view**")
        with gui.add_folder("Meshes"):
            # the names as plain text too (the checkboxes' labels break long names with <wbr> tags)
            gui.add_markdown("  \n".join(f"`{layer.name}` ({len(layer.faces):,} faces)" for layer in self.scene.layers))
            for i, layer in enumerate(self.scene.layers):
                box = gui.add_checkbox(layer.name, initial_value=True)
                box.on_update(lambda ev, i=i, box=box: self._set_visible(i, box.value))
        with gui.add_folder("Display"):
            mode = gui.add_dropdown("colour", options=MODES, initial_value=self.mode)
            mode.on_update(lambda ev: self._set(mode=mode.value))
            wire = gui.add_checkbox("wireframe", initial_value=False)
            wire.on_update(lambda ev: self._set(wireframe=wire.value))
            layout = gui.add_dropdown("layout", options=("side by side", "overlaid"), initial_value=self.layout)
            layout.on_update(lambda ev: self._relayout(layout.value))
            gui.add_markdown(f"up: {self.up_reason}")
            for note in self.notes:
                gui.add_markdown(f"*{note}*")
        self._planes_gui()
        self._objects_gui()

    def _planes_gui(self) -> None:
        gui, planes = self.server.gui, self.scene.planes
        entries = legend(planes, [la.face_plane for la in self.scene.layers])
        if not entries:
            return
        colour_of = {pid: c for pid, _, c in entries}
        with self.server.gui.add_folder("Planes"):
            gui.add_markdown(
                "  \n".join(f"<span style='color:{c}'>■</span> plane {pid} {lab}" for pid, lab, c in entries)
            )
            index_of = {int(p.id): k for k, p in enumerate(planes)}
            options = ["none"] + [f"{pid} {lab}".strip() for pid, lab, _ in entries]
            pick = gui.add_dropdown("highlight", options=options, initial_value="none")
            pick.on_update(
                lambda ev: self._set(
                    highlight=None if pick.value == "none" else index_of[int(pick.value.split()[0])], mode="plane id"
                )
            )
            gui.add_markdown(rows_markdown(plane_rows(planes, self.scene.report, self.scene.layers), colour_of))

    def _objects_gui(self) -> None:
        objects = [(i, la) for i, la in enumerate(self.scene.layers) if la.group == "object"]
        if not objects:
            return
        gui = self.server.gui
        with gui.add_folder("Objects"):
            for i, layer in objects:
                node = layer.name.split("/")[-1]
                move = gui.add_vector3(f"move {node}", initial_value=(0.0, 0.0, 0.0), step=0.01)
                move.on_update(lambda ev, i=i, move=move: self._move(i, move.value))
            button = gui.add_button("export GLB")
            status = gui.add_markdown(" ")
            button.on_click(lambda ev: setattr(status, "content", f"written: {self.export()}"))

    # -- state -------------------------------------------------------------------------------------------------
    def _set(self, **changes) -> None:
        with self.lock:
            for k, v in changes.items():
                setattr(self, k, v)
            for i in range(len(self.shown)):
                self._draw(i)

    def _relayout(self, layout: str) -> None:
        with self.lock:
            self.layout = layout
            self._place()

    def _set_visible(self, i: int, on: bool) -> None:
        name = self.shown[i].name
        self.visible[name] = on
        self.frames[name].visible = on

    def _move(self, i: int, offset) -> None:
        layer = self.scene.layers[i]
        along = move_along(offset, layer.up)
        self.offsets[layer.name] = along
        base = self.source_offset.get(layer.source, np.zeros(3))
        self.frames[layer.name].position = tuple(float(x) for x in base + along)

    def export(self) -> Path:
        """Write the scene as shown (objects moved, hidden layers left out) as ``scene_edited.glb`` in the
        support-correct folder (or the working folder), never over a file."""
        folder = self.scene.support_folder or Path.cwd()
        hidden = {name for name, on in self.visible.items() if not on}
        return export_glb(self.scene.layers, self.offsets, hidden, folder / "scene_edited.glb")

    def close(self) -> None:
        self.server.stop()
