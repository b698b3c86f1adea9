"""Strict readers of the plain mesh formats: PLY (ASCII and binary), OBJ and OFF.

They keep vertex ids exactly as the file numbers them, and refuse what a lenient reader would
silently misread: element counts that disagree with the body (face lines read as vertices),
fractional or out-of-range face indices, OBJ index 0, truncated binary data, non-numeric tokens.
Polygons are split into triangle fans.  Every error is an :class:`~planemesh.errors.InvalidMeshError`
naming the file and the element, line or field at fault.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .errors import InvalidMeshError

__all__ = ["read_ply", "read_obj", "read_off", "MeshArrays"]

MeshArrays = tuple  # (vertices (N, 3) float64, faces (M, 3) int64, vertex colours (N, 4) uint8 or None)

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_INT_TOKEN = re.compile(rb"^[-+]?[0-9]+$")
_MAX_HEADER = 1 << 20


def _fail(path, msg) -> InvalidMeshError:
    return InvalidMeshError(f"{path}: {msg}")


def _fan(polys: list[np.ndarray]) -> np.ndarray:
    """Triangle fans of polygons given as index arrays (n >= 3 each)."""
    if not polys:
        return np.zeros((0, 3), dtype=np.int64)
    out = []
    for p in polys:
        out.append(np.stack([np.full(len(p) - 2, p[0]), p[1:-1], p[2:]], axis=1))
    return np.vstack(out).astype(np.int64)


# ----------------------------------------------------------------------------------------------- PLY
def _ply_header(path, data: bytes):
    end = data.find(b"end_header", 0, _MAX_HEADER)
    if not data.startswith(b"ply") or end < 0:
        raise _fail(path, "not a PLY file (no 'ply' magic or no 'end_header' in the first MB)")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    try:
        lines = data[:end].decode("ascii").replace("\r", "").split("\n")
    except UnicodeDecodeError:
        raise _fail(path, "header: not ASCII text") from None
    fmt, elements = None, []
    for i, line in enumerate(lines[1:], 2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        where = f"header line {i}"
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise _fail(path, f"{where}: unknown format {' '.join(tok[1:])!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise _fail(path, f"{where}: expected 'element NAME COUNT', got {line.strip()!r}")
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property":
            if not elements:
                raise _fail(path, f"{where}: property before any element")
            if len(tok) == 5 and tok[1] == "list" and tok[2] in _PLY_TYPES and tok[3] in _PLY_TYPES:
                elements[-1][2].append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]], None))
            else:
                raise _fail(path, f"{where}: cannot parse property {line.strip()!r}")
        else:
            raise _fail(path, f"{where}: unknown header keyword {tok[0]!r}")
    if fmt is None:
        raise _fail(path, "header: no format line")
    return fmt, elements, body_start


def _vertex_arrays(path, props: dict, n: int):
    for name in ("x", "y", "z"):
        if name not in props:
            raise _fail(path, f"vertex: no property {name!r}")
    v = np.stack([np.asarray(props[c], dtype=np.float64) for c in "xyz"], axis=1).reshape(n, 3)
    colors = None
    if all(c in props for c in ("red", "green", "blue")):
        rgb = [np.asarray(props[c]) for c in ("red", "green", "blue")]
        alpha = np.asarray(props["alpha"]) if "alpha" in props else np.full(n, 255)
        cols = np.stack([*rgb, alpha], axis=1)
        if cols.dtype.kind == "f":  # colours stored as floats in 0..1
            cols = np.clip(np.round(cols * 255), 0, 255)
        colors = np.clip(cols, 0, 255).astype(np.uint8)
    return v, colors


def _face_list_name(path, props_spec):
    lists = [p for p in props_spec if p[2] is not None and p[0] in ("vertex_indices", "vertex_index")]
    if not lists:
        raise _fail(path, "face: no 'vertex_indices' list property")
    return lists[0][0]


def _check_indices(path, polys_or_faces, n_vertices: int, what: str = "face") -> None:
    flat = np.concatenate([np.ravel(p) for p in polys_or_faces]) if isinstance(polys_or_faces, list) else None
    arr = polys_or_faces if flat is None else flat
    if arr.size and (arr.min() < 0 or arr.max() >= n_vertices):
        bad = int(arr[(arr < 0) | (arr >= n_vertices)][0])
        raise _fail(path, f"{what}: vertex index {bad} out of range 0..{n_vertices - 1}")


def _read_ply_binary(path, data, fmt, elements, pos):
    order = "<" if fmt == "binary_little_endian" else ">"
    out = {}
    for name, count, spec in elements:
        scalar = all(p[2] is None for p in spec)
        face3 = name == "face" and len(spec) >= 1 and spec[0][2] is not None
        if scalar or face3:
            fields = []
            for pname, t, it in spec:
                if it is None:
                    fields.append((pname, order + t))
                else:
                    fields += [(pname + "#n", order + t), (pname, order + it, (3,))]
            dt = np.dtype(fields)
            if scalar or not any(p[2] is not None for p in spec[1:]):
                need = pos + count * dt.itemsize
                if need <= len(data):
                    rec = np.frombuffer(data, dtype=dt, count=count, offset=pos)
                    if scalar or np.all(rec[spec[0][0] + "#n"] == 3):
                        out[name] = rec
                        pos = need
                        continue
                elif scalar:
                    raise _fail(path, f"{name}: file ends after {(len(data) - pos) // dt.itemsize} of {count} records")
        rows, pos = _read_binary_rows(path, data, order, name, count, spec, pos)
        out[name] = rows
    if pos != len(data):
        raise _fail(
            path, f"{len(data) - pos} bytes after the last element (the header's counts disagree with the body)"
        )
    return out


def _read_binary_rows(path, data, order, name, count, spec, pos):
    """Records with variable-length lists, one by one: a dict of property -> list of values."""
    rows = {p[0]: [] for p in spec}
    try:
        for _ in range(count):
            for pname, t, it in spec:
                dt = np.dtype(order + t)
                if it is None:
                    rows[pname].append(np.frombuffer(data, dt, 1, pos)[0])
                    pos += dt.itemsize
                else:
                    n = int(np.frombuffer(data, dt, 1, pos)[0])
                    pos += dt.itemsize
                    idt = np.dtype(order + it)
                    if n < 0 or pos + n * idt.itemsize > len(data):
                        raise ValueError
                    rows[pname].append(np.frombuffer(data, idt, n, pos).astype(np.int64))
                    pos += n * idt.itemsize
    except (ValueError, IndexError):
        raise _fail(
            path, f"{name}: file ends inside the element (the header's counts disagree with the body)"
        ) from None
    return rows, pos


def _read_ply_ascii(path, data, elements, pos):
    lines = data[pos:].replace(b"\r", b"").split(b"\n")
    while lines and not lines[-1].strip():
        lines.pop()
    out, at = {}, 0
    for name, count, spec in elements:
        block = lines[at : at + count]
        if len(block) < count:
            raise _fail(path, f"{name}: {len(block)} lines in the body for {count} declared in the header")
        at += count
        scalar = all(p[2] is None for p in spec)
        if scalar:
            toks = b" ".join(block).split()
            if len(toks) != count * len(spec) or any(len(b.split()) != len(spec) for b in block):
                bad = next(i for i, b in enumerate(block) if len(b.split()) != len(spec))
                raise _fail(path, f"{name} {bad}: expected {len(spec)} values, got {len(block[bad].split())}")
            try:
                vals = np.array(toks, dtype=np.float64).reshape(count, len(spec))
            except ValueError:
                raise _fail(path, f"{name}: non-numeric value in the body") from None
            # values as the declared type holds them (a 'float' property is float32), like binary files
            out[name] = {p[0]: vals[:, j].astype(p[1]) for j, p in enumerate(spec)}
        else:
            out[name] = _ascii_list_rows(path, name, block, spec)
    if at != len(lines):
        raise _fail(
            path, f"{len(lines) - at} lines after the last element (the header's counts disagree with the body)"
        )
    return out


def _ascii_list_rows(path, name, block, spec):
    if len(spec) == 1 and block:
        # the common case, triangles only: one pass in numpy
        toks = b" ".join(block).split()
        if len(toks) == 4 * len(block) and all(_INT_TOKEN.match(t) for t in toks[::4][:1]):
            try:
                arr = np.array(toks).astype(np.int64).reshape(-1, 4)
            except ValueError:
                arr = None
            if arr is not None and np.all(arr[:, 0] == 3) and all(len(b.split()) == 4 for b in block):
                return {spec[0][0]: arr[:, 1:]}
    rows = {p[0]: [] for p in spec}
    for i, line in enumerate(block):
        tok = line.split()
        j = 0
        for pname, _t, it in spec:
            if it is None:
                if j >= len(tok):
                    raise _fail(path, f"{name} {i}: too few values")
                rows[pname].append(tok[j])
                j += 1
                continue
            if j >= len(tok) or not _INT_TOKEN.match(tok[j]):
                raise _fail(path, f"{name} {i}: expected an integer list length, got {tok[j : j + 1]}")
            n = int(tok[j])
            items = tok[j + 1 : j + 1 + n]
            if n < 0 or len(items) != n:
                raise _fail(path, f"{name} {i}: list of {n} values has {len(items)}")
            if not all(_INT_TOKEN.match(x) for x in items):
                raise _fail(path, f"{name} {i}: vertex indices must be integers, got {b' '.join(items).decode()!r}")
            rows[pname].append(np.array([int(x) for x in items], dtype=np.int64))
            j += 1 + n
        if j != len(tok):
            raise _fail(path, f"{name} {i}: {len(tok) - j} values more than its properties")
    return rows


def read_ply(path: str | Path) -> MeshArrays:
    """Vertices, triangles (polygons fan-split) and vertex colours of a PLY file, ids as in the file."""
    path = Path(path)
    data = path.read_bytes()
    fmt, elements, pos = _ply_header(path, data)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise _fail(path, "header: no vertex element")
    if fmt == "ascii":
        body = _read_ply_ascii(path, data, elements, pos)
    else:
        body = _read_ply_binary(path, data, fmt, elements, pos)
    n = dict((e[0], e[1]) for e in elements)["vertex"]
    vrec = body["vertex"]
    props = {k: vrec[k] for k in vrec.dtype.names} if isinstance(vrec, np.ndarray) else vrec
    v, colors = _vertex_arrays(path, props, n)
    if "face" not in body:
        return v, np.zeros((0, 3), dtype=np.int64), colors
    spec = next(e[2] for e in elements if e[0] == "face")
    lname = _face_list_name(path, spec)
    frec = body["face"]
    if isinstance(frec, np.ndarray) or isinstance(frec[lname], np.ndarray):
        faces = np.asarray(frec[lname], dtype=np.int64).reshape(-1, 3)
    else:
        polys = frec[lname]
        short = [i for i, p in enumerate(polys) if len(p) < 3]
        if short:
            raise _fail(path, f"face {short[0]}: {len(polys[short[0]])} vertices (a face needs 3 or more)")
        faces = _fan(polys)
    _check_indices(path, faces, n)
    return v, faces, colors


# ----------------------------------------------------------------------------------------------- OBJ
def _obj_index(path, tok: bytes, n: int, ln: int) -> int:
    head = tok.split(b"/", 1)[0]
    if not _INT_TOKEN.match(head):
        raise _fail(path, f"line {ln}: face index {tok.decode(errors='replace')!r} is not an integer")
    i = int(head)
    if i == 0:
        raise _fail(path, f"line {ln}: face index 0 (OBJ indices start at 1)")
    k = i - 1 if i > 0 else n + i
    if not 0 <= k < n:
        raise _fail(path, f"line {ln}: face index {i} out of range for {n} vertices defined so far")
    return k


def read_obj(path: str | Path) -> MeshArrays:
    """Vertices (with ``v x y z r g b`` colours when every vertex has them) and triangles of an OBJ file."""
    path = Path(path)
    verts, cols, polys = [], [], []
    for ln, raw in enumerate(path.read_bytes().split(b"\n"), 1):
        tok = raw.split(b"#", 1)[0].split()
        if not tok:
            continue
        if tok[0] == b"v":
            try:
                vals = [float(x) for x in tok[1:]]
            except ValueError:
                raise _fail(path, f"line {ln}: vertex coordinates are not numbers") from None
            if len(vals) not in (3, 4, 6, 7):
                raise _fail(path, f"line {ln}: vertex with {len(vals)} values (expected x y z [w] [r g b])")
            verts.append(vals[:3])
            cols.append(vals[-3:] if len(vals) >= 6 else None)
        elif tok[0] == b"f":
            if len(tok) < 4:
                raise _fail(path, f"line {ln}: face with {len(tok) - 1} vertices (a face needs 3 or more)")
            polys.append(np.array([_obj_index(path, t, len(verts), ln) for t in tok[1:]], dtype=np.int64))
    v = np.array(verts, dtype=np.float64).reshape(-1, 3)
    colors = None
    if verts and all(c is not None for c in cols):
        c = np.asarray(cols, dtype=np.float64)
        scale = 255.0 if c.max() <= 1.0 else 1.0
        colors = np.c_[np.clip(np.round(c * scale), 0, 255), np.full(len(c), 255)].astype(np.uint8)
    return v, _fan(polys), colors


# ----------------------------------------------------------------------------------------------- OFF
def read_off(path: str | Path) -> MeshArrays:
    """Vertices and triangles of an OFF file (``OFF`` / ``COFF``; counts checked against the body)."""
    path = Path(path)
    lines = [ln.split(b"#", 1)[0].split() for ln in path.read_bytes().split(b"\n")]
    lines = [t for t in lines if t]
    if not lines or lines[0][0] not in (b"OFF", b"COFF", b"NOFF", b"CNOFF"):
        raise _fail(path, "not an OFF file (no OFF magic)")
    head = lines[0][1:] or (lines[1] if len(lines) > 1 else [])
    rest = lines[1:] if lines[0][1:] else lines[2:]
    if len(head) < 2 or not all(_INT_TOKEN.match(x) for x in head[:3]):
        raise _fail(path, "header: expected the vertex, face and edge counts")
    nv, nf = int(head[0]), int(head[1])
    if len(rest) != nv + nf:
        raise _fail(path, f"{len(rest)} body lines for {nv} vertices and {nf} faces declared in the header")
    try:
        v = np.array([[float(x) for x in t[:3]] for t in rest[:nv]], dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise _fail(path, "vertex coordinates are not numbers") from None
    if any(len(t) < 3 for t in rest[:nv]):
        raise _fail(path, "a vertex line has fewer than 3 coordinates")
    polys = []
    for i, t in enumerate(rest[nv:]):
        if not _INT_TOKEN.match(t[0]) or int(t[0]) < 3 or len(t) < 1 + int(t[0]):
            raise _fail(path, f"face {i}: expected 'n i1 .. in' with n >= 3")
        items = t[1 : 1 + int(t[0])]
        if not all(_INT_TOKEN.match(x) for x in items):
            raise _fail(path, f"face {i}: vertex indices must be integers")
        polys.append(np.array([int(x) for x in items], dtype=np.int64))
    faces = _fan(polys)
    _check_indices(path, faces, nv)
    return v, faces, None
