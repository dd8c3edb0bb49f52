# SPDX-License-Identifier: GPL-3.0-or-later
"""Scan files in and skeleton files out, numpy only (no bpy).

`read_scan(path)` reads the vertices, the normals (when the file has them) and the faces
(when it has them, as triangles) of
- PLY: ascii, binary_little_endian, binary_big_endian; any scalar types; the vertex
  element may come after other elements and carry extra properties (colours, ...); a
  `face` element's vertex lists become triangles, other elements are skipped;
- OFF and its variants (OFF, NOFF, COFF, CNOFF, STOFF, ... and suffixed keywords such
  as `NOFF_SK`); a NOFF file whose lines hold only x y z is read as plain points;
- OBJ: `v` and `f` lines; `vn` lines are taken as normals only when there is exactly
  one per `v`;
- STL: binary and ascii, every triangle's corners (conditioning merges the copies);
- glTF 2.0 (.glb, or .gltf with embedded or same-folder buffers): every mesh primitive's
  triangles in the rest pose (skinned meshes through their joints, as glTF skins them);
- XYZ (also .pts, .txt, .asc): `x y z [nx ny nz ...]` per line, whitespace or commas;
  columns 4-6 are normals only if they are unit vectors (so colours are never mistaken).

Bodies are parsed by numpy in one go (np.frombuffer / np.loadtxt); Python only walks the
header lines. Every problem raises SliceRigError naming the file and what is wrong:
a count the file cannot hold, NaN or infinite coordinates, a pipe or a device instead of
a file, a reference to a file outside the scan's folder (`external_files`). Writers
write to a temporary name beside the target and rename it, so a target is either the
old file or the whole new one.
"""

from __future__ import annotations

import io
import json
import os
import re
import stat
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SliceRigError

SUFFIXES = {".ply": "PLY", ".off": "OFF", ".obj": "OBJ", ".stl": "STL", ".glb": "GLTF", ".gltf": "GLTF",
            ".xyz": "XYZ", ".pts": "XYZ", ".txt": "XYZ", ".asc": "XYZ"}

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
    "int64": "i8", "uint64": "u8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_OFF_KEYWORD = re.compile(r"^(ST)?(C)?(N)?(4)?(n)?OFF(_[A-Za-z0-9]+)?$")


def _error(path, problem: str) -> SliceRigError:
    return SliceRigError(f"Cannot read {path}: {problem}")


# ------------------------------------------------------------------------------ reading


@dataclass(frozen=True, eq=False)
class Scan:
    """What a scan file holds: points (N,3) float64, normals (N,3) float64 or None (as
    stored: not normalised, sign untouched) and triangles (F,3) int64 or None."""

    points: np.ndarray
    normals: np.ndarray | None = None
    faces: np.ndarray | None = None


def read_scan(path, external: bool = False) -> Scan:
    """The points, normals and faces of a PLY, OFF, OBJ, STL, glTF or XYZ file.

    The format comes from the extension; a file whose extension is not known is
    recognised by its `ply` / `OFF` / `glTF` header. Polygons are split into triangles
    (fans); faces that name a vertex the file does not have are refused, and so are
    NaN or infinite coordinates. Only regular files are read (a pipe or a device could
    block forever). A file that refers to others outside its own folder (an OBJ's
    material library, a glTF's buffers or images) is refused unless `external`."""
    path = Path(path)
    try:
        info = path.stat()
    except OSError as ex:
        raise _error(path, f"{ex.strerror or ex}.") from None
    if stat.S_ISDIR(info.st_mode):
        raise _error(path, "it is a folder, not a point file.")
    if not stat.S_ISREG(info.st_mode):
        raise _error(path, "it is not a regular file (a pipe, a device or a socket); save the scan to a file first.")
    try:
        data = path.read_bytes()
    except OSError as ex:
        raise _error(path, f"{ex.strerror or ex}.") from None
    if not external:
        outside = external_files(path, data)
        if outside:
            raise _error(path, f"it refers to {outside[0]!r} outside its own folder"
                               f"{f' (and {len(outside) - 1} more)' if len(outside) > 1 else ''}; "
                               "move the files next to the scan, or allow it (--allow-external).")
    if not data or data.isspace():
        raise _error(path, "the file is empty.")
    kind = SUFFIXES.get(path.suffix.lower()) or _sniff(data)
    if kind is None:
        raise _error(path, f"unknown file type {path.suffix or '(no extension)'!r}; "
                           "use a PLY, OFF, OBJ, glTF or XYZ file (.ply, .off, .obj, .glb, .xyz).")
    if kind != "PLY" and data.startswith(b"ply") and data[3:4] in (b"\n", b"\r"):
        kind = "PLY"  # a PLY file under another name
    if kind == "GLTF" and not data.startswith(b"glTF") and data.lstrip()[:1] != b"{":
        raise _error(path, "neither binary glTF (it starts with 'glTF') nor glTF JSON.")
    if kind == "STL" and data[:5].lower() == b"solid" and b"facet" in data[:4096] and not _looks_binary(data):
        kind = "STL_TEXT"
    if kind not in ("PLY", "GLTF", "STL") and _looks_binary(data):
        raise _error(path, f"it holds binary data, not {kind} text; is it really a {path.suffix or kind} file?")
    reader = {"PLY": _read_ply, "OFF": _read_off, "OBJ": _read_obj, "XYZ": _read_xyz, "GLTF": _read_gltf,
              "STL": _read_stl, "STL_TEXT": _read_stl_text}[kind]
    scan = reader(path, data)
    if len(scan.points) == 0:
        raise _error(path, f"the {kind.split('_')[0]} file holds no points.")
    bad = np.flatnonzero(~np.all(np.isfinite(scan.points), axis=1))
    if len(bad):
        raise _error(path, f"{len(bad)} of {len(scan.points)} vertices have NaN or infinite coordinates "
                           f"(the first is vertex {int(bad[0])}); the file is damaged or not in the format "
                           "its header says (e.g. the wrong byte order).")
    faces = scan.faces
    if faces is not None:
        faces = np.asarray(faces, np.int64).reshape(-1, 3)
        if len(faces) and (faces.min() < 0 or faces.max() >= len(scan.points)):
            raise _error(path, f"a face names vertex {int(faces.max() if faces.max() >= len(scan.points) else faces.min())}, "
                               f"but the file has {len(scan.points)} vertices.")
        faces = faces if len(faces) else None
    return Scan(scan.points, scan.normals, faces)


def _sniff(data: bytes) -> str | None:
    if data.startswith(b"glTF"):
        return "GLTF"
    head = data[:64].lstrip()
    if head.startswith(b"ply") and head[3:4] in (b"\n", b"\r"):
        return "PLY"
    first = head.split(None, 1)[0].decode("latin1") if head.split() else ""
    if _OFF_KEYWORD.match(first):
        return "OFF"
    return None


def _looks_binary(data: bytes) -> bool:
    """NUL bytes or mostly non-ASCII in the first 4 KiB: not a text format."""
    head = np.frombuffer(data[:4096], np.uint8)
    return bool((head == 0).any() or np.mean((head > 126) | ((head < 32) & ~np.isin(head, (9, 10, 13)))) > 0.1)


def _loadtxt(path, text: bytes, what: str, **kw) -> np.ndarray:
    """np.loadtxt over a block of text lines, as float64 (rows, cols), errors named."""
    try:
        with warnings.catch_warnings():
            # numpy >= 1.23 warns that blank lines do not count towards max_rows: wanted.
            warnings.simplefilter("ignore", UserWarning)
            table = np.loadtxt(io.BytesIO(text), dtype=np.float64, ndmin=2, encoding="latin1", **kw)
    except ValueError as ex:
        detail = str(ex)
        raise _error(path, f"malformed {what} ({detail[:160]}{'...' if len(detail) > 160 else ''}).") from None
    return table


def _split_xyz_normals(table: np.ndarray, has_normals: bool) -> Scan:
    points = np.ascontiguousarray(table[:, :3], dtype=np.float64)
    normals = np.ascontiguousarray(table[:, 3:6], dtype=np.float64) if has_normals else None
    return Scan(points, normals)


def _fans(polygons: list[list[int]]) -> np.ndarray:
    """Triangles (F,3) of polygons given as vertex lists (fans; fewer than 3 vertices: none)."""
    tris = [(p[0], p[k], p[k + 1]) for p in polygons for k in range(1, len(p) - 1)]
    return np.array(tris, np.int64).reshape(-1, 3)


def _polygons_from_counts(path, values: np.ndarray, n_faces: int, what: str) -> np.ndarray:
    """Triangles of `n_faces` polygons stored as `count i0 i1 ...` runs in `values`. All
    triangles (the usual case) is one reshape; other polygon mixes are walked once."""
    if n_faces == 0:
        return np.zeros((0, 3), np.int64)
    if len(values) >= 4 * n_faces and np.all(values[: 4 * n_faces : 4] == 3):
        return values[: 4 * n_faces].reshape(n_faces, 4)[:, 1:].astype(np.int64)
    polygons, at = [], 0
    for _ in range(n_faces):
        if at >= len(values):
            raise _error(path, f"truncated: fewer {what} than the header declares.")
        n = int(values[at])
        polygons.append(values[at + 1 : at + 1 + n].astype(np.int64).tolist())
        at += 1 + n
    return _fans(polygons)


# PLY ----------------------------------------------------------------------------------


def _read_ply(path, data: bytes) -> Scan:
    if not (data.startswith(b"ply") and data[3:4] in (b"\n", b"\r")):
        raise _error(path, "not a PLY file (the first line must be 'ply').")
    end = data.find(b"end_header")
    if end < 0:
        raise _error(path, "the PLY header has no 'end_header' line (the file is cut short or not PLY).")
    newline = data.find(b"\n", end)
    body = len(data) if newline < 0 else newline + 1
    fmt, elements = _ply_header(path, data[:end].decode("latin1").splitlines()[1:])

    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise _error(path, "the PLY file has no 'vertex' element.")
    vi = names.index("vertex")
    count, props = elements[vi][1], elements[vi][2]
    prop_names = [p[0] for p in props]
    for axis in "xyz":
        if axis not in prop_names:
            raise _error(path, f"the PLY vertex element has no '{axis}' property (it has: {', '.join(prop_names)}).")
    wanted = ["x", "y", "z"]
    normal_names = next((n for n in _NORMAL_NAMES if all(a in prop_names for a in n)), None)
    if normal_names:
        wanted += list(normal_names)
    # faces are read when they follow the vertices as a lone vertex list (the usual layout)
    fi = names.index("face") if "face" in names else -1
    face_props = elements[fi][2] if fi > vi else []
    lone_list = len(face_props) == 1 and face_props[0][1] == "list"

    if fmt is None:  # ascii: one line per element item
        first_list = next((i for i, p in enumerate(props) if p[1] == "list"), len(props))
        cols = [prop_names.index(w) for w in wanted]
        if max(cols) >= first_list:
            raise _error(path, "a PLY vertex list property comes before x/y/z or the normals; "
                               "this layout is not supported (save the file without it).")
        skip = sum(e[1] for e in elements[:vi])
        table = _loadtxt(path, data[body:], "PLY vertex data", usecols=cols, skiprows=skip,
                         max_rows=count, comments=None)
        if len(table) < count:
            raise _error(path, f"truncated: the header declares {count} vertices but only {len(table)} were found.")
        scan = _split_xyz_normals(table, normal_names is not None)
        if lone_list:
            lines = data[body:].split(b"\n")
            start = sum(e[1] for e in elements[:fi])
            text = b" ".join(lines[start : start + elements[fi][1]])
            values = np.array(text.split(), np.float64) if text.strip() else np.zeros(0)
            scan = Scan(scan.points, scan.normals, _polygons_from_counts(path, values, elements[fi][1], "PLY faces"))
        return scan

    offset = body
    for name, n, eprops in elements[:vi]:
        if any(p[1] == "list" for p in eprops):
            raise _error(path, f"the PLY element '{name}' with list properties comes before the vertices; "
                               "this layout is not supported (save the vertices first).")
        offset += n * np.dtype([(f"p{i}", fmt + p[1]) for i, p in enumerate(eprops)]).itemsize
    if any(p[1] == "list" for p in props):
        raise _error(path, "the PLY vertex element has a list property; binary PLY vertices with "
                           "lists are not supported (save the vertices without it).")
    dtype = np.dtype([(f"p{i}", fmt + p[1]) for i, p in enumerate(props)])
    need = count * dtype.itemsize
    if len(data) - offset < need:
        raise _error(path, f"truncated: the header declares {count} vertices ({need} bytes) "
                           f"but only {max(0, len(data) - offset)} bytes follow.")
    rows = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    table = np.empty((count, len(wanted)), np.float64)
    for j, w in enumerate(wanted):
        table[:, j] = rows[f"p{prop_names.index(w)}"]
    scan = _split_xyz_normals(table, normal_names is not None)
    offset += need
    fixed = all(not any(p[1] == "list" for p in e[2]) for e in elements[vi + 1 : fi])
    if lone_list and fi == vi + 1 or (lone_list and fixed):
        for name, n, eprops in elements[vi + 1 : fi]:
            offset += n * np.dtype([(f"p{i}", fmt + p[1]) for i, p in enumerate(eprops)]).itemsize
        count_t, index_t = face_props[0][2]
        n_faces = elements[fi][1]
        # triangles (the usual case) are fixed-size records
        tri = np.dtype([("n", fmt + count_t), ("i", fmt + index_t, (3,))])
        if len(data) - offset >= n_faces * tri.itemsize and n_faces:
            recs = np.frombuffer(data, tri, count=n_faces, offset=offset)
            if np.all(recs["n"] == 3):
                return Scan(scan.points, scan.normals, recs["i"].astype(np.int64))
        # mixed polygons: walked record by record
        size_c, size_i = np.dtype(count_t).itemsize, np.dtype(index_t).itemsize
        polygons = []
        for _ in range(n_faces):
            if offset + size_c > len(data):
                raise _error(path, "truncated: fewer PLY faces than the header declares.")
            k = int(np.frombuffer(data, fmt + count_t, 1, offset)[0])
            polygons.append(np.frombuffer(data, fmt + index_t, k, offset + size_c).astype(np.int64).tolist())
            offset += size_c + k * size_i
        scan = Scan(scan.points, scan.normals, _fans(polygons))
    return scan


def _ply_header(path, lines: list[str]):
    """(byte order or None for ascii, [(element name, count, [(prop, type | 'list' , ...)])])."""
    fmt: str | None = ""
    elements: list = []
    for number, line in enumerate(lines, start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key = words[0]
        try:
            if key == "format":
                if words[1] not in _PLY_FORMATS:
                    raise _error(path, f"unknown PLY format {words[1]!r} (line {number}).")
                fmt = _PLY_FORMATS[words[1]]
            elif key == "element":
                count = int(words[2])
                if count < 0:
                    raise ValueError
                elements.append((words[1], count, []))
            elif key == "property":
                if not elements:
                    raise _error(path, f"PLY property before any element (line {number}).")
                if words[1] == "list":
                    for t in words[2:4]:
                        if t not in _PLY_TYPES:
                            raise _error(path, f"unknown PLY type {t!r} (line {number}).")
                    elements[-1][2].append((words[4], "list", (_PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
                else:
                    if words[1] not in _PLY_TYPES:
                        raise _error(path, f"unknown PLY type {words[1]!r} (line {number}).")
                    elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise _error(path, f"unexpected PLY header line {number}: {line.strip()[:60]!r}.")
        except (IndexError, ValueError):
            raise _error(path, f"malformed PLY header line {number}: {line.strip()[:60]!r}.") from None
    if fmt == "":
        raise _error(path, "the PLY header has no 'format' line.")
    return fmt, elements


# OFF ----------------------------------------------------------------------------------


def _read_off(path, data: bytes) -> Scan:
    pos, tokens = _next_header_line(data, 0)
    if not tokens:
        raise _error(path, "no OFF header.")
    keyword = tokens[0]
    if keyword.replace(".", "").lstrip("-").isdigit():
        match, counts = _OFF_KEYWORD.match("OFF"), tokens  # keyword omitted: counts first
    else:
        match = _OFF_KEYWORD.match(keyword)
        if match is None:
            raise _error(path, f"not an OFF file (the header is {keyword[:40]!r}, expected OFF, NOFF, COFF, ...).")
        counts = tokens[1:]
        if counts[:1] == ["BINARY"]:
            raise _error(path, "binary OFF is not supported; save it as ascii OFF or as PLY.")
        if not counts:
            pos, counts = _next_header_line(data, pos)
    if match.group(4) or match.group(5):
        raise _error(path, f"{keyword} is a 4-D or n-D OFF file; only 3-D points are supported.")
    try:
        n_vertices = int(counts[0])
        n_faces = int(counts[1]) if len(counts) > 1 else 0
        if n_vertices < 0 or n_faces < 0:
            raise ValueError
    except (IndexError, ValueError):
        raise _error(path, f"the OFF counts line {' '.join(counts)[:60]!r} does not start with a vertex count.") from None
    if n_vertices == 0:
        return Scan(np.zeros((0, 3)))
    lines = [line for line in data[pos:].split(b"\n") if line.split(b"#", 1)[0].strip()]
    if len(lines) < n_vertices:
        raise _error(path, f"truncated: the header declares {n_vertices} vertices but only {len(lines)} were found.")
    vertex_text = b"\n".join(lines[:n_vertices])
    # a NOFF file whose lines hold only x y z (some tools write NOFF for plain points)
    has_normals = match.group(3) is not None and len(lines[0].split(b"#", 1)[0].split()) >= 6
    cols = (0, 1, 2, 3, 4, 5) if has_normals else (0, 1, 2)
    table = _loadtxt(path, vertex_text, "OFF vertex line", usecols=cols, comments="#")
    scan = _split_xyz_normals(table, has_normals)
    if n_faces:
        face_text = b" ".join(line.split(b"#", 1)[0] for line in lines[n_vertices : n_vertices + n_faces])
        if len(lines) - n_vertices < n_faces:
            raise _error(path, f"truncated: the header declares {n_faces} faces but only "
                               f"{len(lines) - n_vertices} were found.")
        # a face line may carry a colour after its indices: read line by line then
        rows = [line.split(b"#", 1)[0].split() for line in lines[n_vertices : n_vertices + n_faces]]
        if all(len(r) == 4 for r in rows):
            values = np.array(face_text.split(), np.float64)
        else:
            values = np.array([v for r in rows for v in r[: 1 + int(float(r[0]))]], np.float64)
        scan = Scan(scan.points, scan.normals, _polygons_from_counts(path, values, n_faces, "OFF faces"))
    return scan


def _next_header_line(data: bytes, pos: int) -> tuple[int, list[str]]:
    """Tokens of the next line with content (comments dropped) and the position after it."""
    while pos < len(data):
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end
        line = data[pos:end].split(b"#", 1)[0]
        pos = end + 1
        if line.strip():
            return pos, line.decode("latin1").split()
    return pos, []


# OBJ ----------------------------------------------------------------------------------


def _read_obj(path, data: bytes) -> Scan:
    raw = np.frombuffer(data, np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(raw == 10) + 1])
    starts = starts[starts < len(raw)]
    last = len(raw) - 1
    c0, c1, c2 = raw[starts], raw[np.minimum(starts + 1, last)], raw[np.minimum(starts + 2, last)]
    is_v = (c0 == ord("v")) & ((c1 == 32) | (c1 == 9))
    is_vn = (c0 == ord("v")) & (c1 == ord("n")) & ((c2 == 32) | (c2 == 9))
    is_f = (c0 == ord("f")) & ((c1 == 32) | (c1 == 9))
    n_v = int(is_v.sum())
    if n_v == 0:
        raise _error(path, "the OBJ file has no vertex ('v') lines.")
    # One loadtxt pass over the whole file per kind of line: the wanted lines lose their
    # keyword, every other line with content becomes a comment.
    other = c0 != 10
    points = _loadtxt(path, _only(raw, starts, is_v, other, 1), "OBJ 'v' line", usecols=(0, 1, 2), comments="#")
    if len(points) != n_v:
        raise _error(path, f"{n_v} 'v' lines but {len(points)} vertices could be read.")
    normals = None
    if int(is_vn.sum()) == n_v:
        normals = _loadtxt(path, _only(raw, starts, is_vn, other, 2), "OBJ 'vn' line", usecols=(0, 1, 2),
                           comments="#")
        normals = normals if len(normals) == n_v else None
    faces = None
    if is_f.any():
        ends = np.append(starts[1:], len(raw))
        polygons = []
        for s, e in zip(starts[is_f].tolist(), ends[is_f].tolist()):
            words = data[s + 2 : e].split(b"#", 1)[0].split()
            try:
                ids = [int(w.split(b"/", 1)[0]) for w in words]
            except ValueError:
                raise _error(path, f"malformed OBJ 'f' line {data[s:e].strip()[:60]!r}.") from None
            # 1-based; negative counts back from the vertices so far (here: all of them)
            polygons.append([i - 1 if i > 0 else n_v + i for i in ids])
        faces = _fans(polygons)
    return Scan(np.ascontiguousarray(points), None if normals is None else np.ascontiguousarray(normals), faces)


def _only(raw: np.ndarray, starts: np.ndarray, keep: np.ndarray, content: np.ndarray, keyword: int) -> bytes:
    """A copy of the text where the lines `keep` have their keyword blanked and every
    other line with content starts with '#'."""
    text = raw.copy()
    text[starts[~keep & content]] = ord("#")
    for k in range(keyword):
        text[starts[keep] + k] = 32
    return text.tobytes()


# glTF ---------------------------------------------------------------------------------

_GLTF_TYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _read_gltf(path, data: bytes) -> Scan:
    """Triangles of every mesh primitive, in the rest pose: a node's mesh through the
    node's world matrix, a skinned one through its joints (sum of weight x joint world
    matrix x inverse bind matrix, as glTF skins; the mesh node's own matrix is not used).
    Buffers: the GLB's binary chunk, data: URIs, or files the .gltf names (read_scan
    refuses those outside its folder unless told otherwise)."""
    try:
        doc, blob = _gltf_document(path, data)
        nodes = doc.get("nodes", [])
        world = _gltf_world(nodes)
        accessor = _GltfAccessors(path, doc, blob)
        points, faces = [], []
        for i, node in enumerate(nodes):
            if "mesh" not in node:
                continue
            for prim in doc["meshes"][node["mesh"]].get("primitives", []):
                attrs = prim.get("attributes", {})
                if "POSITION" not in attrs or prim.get("mode", 4) != 4:
                    continue  # only triangle lists carry a surface
                pos = accessor(attrs["POSITION"])[:, :3]
                homo = np.c_[pos, np.ones(len(pos))]
                skin = doc.get("skins", [])[node["skin"]] if "skin" in node else None
                if skin is not None and "JOINTS_0" in attrs and "WEIGHTS_0" in attrs:
                    joints = np.array(skin["joints"], np.int64)
                    ibm = (accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
                           if "inverseBindMatrices" in skin else np.tile(np.eye(4), (len(joints), 1, 1)))
                    mats = np.stack([world[j] for j in joints]) @ ibm
                    jid, wt = accessor(attrs["JOINTS_0"]).astype(np.int64), accessor(attrs["WEIGHTS_0"])
                    total = wt.sum(axis=1, keepdims=True)
                    blend = np.einsum("nk,nkij->nij", wt / np.where(total > 0, total, 1.0), mats[jid])
                    at = np.einsum("nij,nj->ni", blend, homo)[:, :3]
                    at = np.where(total > 0, at, (homo @ world[i].T)[:, :3])
                else:
                    at = (homo @ world[i].T)[:, :3]
                tri = (accessor(prim["indices"]).astype(np.int64).reshape(-1, 3) if "indices" in prim
                       else np.arange(len(pos) - len(pos) % 3).reshape(-1, 3))
                faces.append(tri + sum(len(p) for p in points))
                points.append(at)
    except SliceRigError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as ex:
        raise _error(path, f"malformed glTF ({type(ex).__name__}: {str(ex)[:100]}).") from None
    if not points:
        raise _error(path, "the glTF file has no triangle mesh.")
    return Scan(np.concatenate(points), None, np.concatenate(faces))


def _gltf_document(path, data: bytes) -> tuple[dict, bytes | None]:
    if data.startswith(b"glTF"):
        version = int(np.frombuffer(data, "<u4", 1, 4)[0])
        if version != 2:
            raise _error(path, f"binary glTF version {version}; only glTF 2.0 is read.")
        doc, blob, at = None, None, 12
        while at + 8 <= len(data):
            size, kind = (int(v) for v in np.frombuffer(data, "<u4", 2, at))
            chunk = data[at + 8 : at + 8 + size]
            if kind == 0x4E4F534A:
                doc = json.loads(chunk.decode("utf-8"))
            elif kind == 0x004E4942 and blob is None:
                blob = chunk
            at += 8 + size
        if doc is None:
            raise _error(path, "the GLB file has no JSON chunk.")
        return doc, blob
    try:
        return json.loads(data.decode("utf-8")), None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise _error(path, "neither binary glTF nor glTF JSON.") from None


def _gltf_world(nodes: list[dict]) -> list[np.ndarray]:
    """World matrix of every node (a cycle in the hierarchy is refused)."""
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    local = []
    for n in nodes:
        if "matrix" in n:
            local.append(np.asarray(n["matrix"], np.float64).reshape(4, 4).T)  # column-major
            continue
        x, y, z, w = n.get("rotation", (0.0, 0.0, 0.0, 1.0))
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        m = np.eye(4)
        m[:3, :3] = rot * np.asarray(n.get("scale", (1.0, 1.0, 1.0)), np.float64)
        m[:3, 3] = n.get("translation", (0.0, 0.0, 0.0))
        local.append(m)
    world = []
    for i in range(len(nodes)):
        m, at, seen = local[i], i, 0
        while at in parent:
            at, seen = parent[at], seen + 1
            if seen > len(nodes):
                raise ValueError("the node hierarchy has a cycle")
            m = local[at] @ m
        world.append(m)
    return world


class _GltfAccessors:
    """accessor(index) -> (count, width) float64, from buffer views (sparse accessors
    refused by name)."""

    def __init__(self, path, doc: dict, blob: bytes | None):
        self.path, self.doc, self.blob, self.buffers = Path(path), doc, blob, {}

    def _buffer(self, index: int) -> bytes:
        if index not in self.buffers:
            uri = self.doc["buffers"][index].get("uri")
            if uri is None:
                if self.blob is None:
                    raise _error(self.path, f"glTF buffer {index} has no data.")
                self.buffers[index] = self.blob
            elif uri.startswith("data:"):
                import base64

                self.buffers[index] = base64.b64decode(uri.split(",", 1)[1])
            else:
                from urllib.parse import unquote

                try:  # read_scan has checked where it lies
                    self.buffers[index] = (self.path.parent / unquote(uri)).read_bytes()
                except OSError as ex:
                    raise _error(self.path, f"glTF buffer {uri!r}: {ex.strerror or ex}.") from None
        return self.buffers[index]

    def __call__(self, index: int) -> np.ndarray:
        acc = self.doc["accessors"][index]
        if "sparse" in acc:
            raise _error(self.path, "sparse glTF accessors are not supported; export without them.")
        dtype, width, count = np.dtype(_GLTF_TYPES[acc["componentType"]]), _GLTF_WIDTH[acc["type"]], acc["count"]
        if "bufferView" not in acc:
            return np.zeros((count, width))
        view = self.doc["bufferViews"][acc["bufferView"]]
        buf = self._buffer(view["buffer"])
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride") or dtype.itemsize * width
        if count and start + (count - 1) * stride + dtype.itemsize * width > len(buf):
            raise _error(self.path, f"glTF accessor {index} runs past the end of its buffer.")
        rows = np.lib.stride_tricks.as_strided(np.frombuffer(buf, np.uint8, offset=start) if count else np.zeros(0, np.uint8),
                                               shape=(count, dtype.itemsize * width), strides=(stride, 1))
        out = np.ascontiguousarray(rows).view(dtype).reshape(count, width).astype(np.float64)
        if acc.get("normalized") and dtype.kind in "iu":
            out = np.maximum(out / np.iinfo(dtype).max, -1.0)
        return out


# STL ----------------------------------------------------------------------------------


def _read_stl(path, data: bytes) -> Scan:
    """Binary STL: an 80-byte header, a triangle count, 50 bytes per triangle (normal,
    three corners, attribute). Corners are not shared: conditioning merges them."""
    if len(data) < 84:
        raise _error(path, "truncated: a binary STL file has at least 84 bytes.")
    count = int(np.frombuffer(data, "<u4", 1, 80)[0])
    if len(data) != 84 + 50 * count:
        raise _error(path, f"the STL header declares {count} triangles ({84 + 50 * count} bytes) but the file "
                           f"has {len(data)} bytes: it is cut short or damaged.")
    rows = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count, 84)
    points = rows["v"].reshape(-1, 3).astype(np.float64)
    return Scan(points, None, np.arange(len(points), dtype=np.int64).reshape(-1, 3))


def _read_stl_text(path, data: bytes) -> Scan:
    """ASCII STL: the numbers of its `vertex x y z` lines, three per facet."""
    found = re.findall(rb"^\s*vertex\s+(\S+)\s+(\S+)\s+(\S+)", data, re.MULTILINE)
    try:
        points = np.array(found, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise _error(path, "malformed STL 'vertex' line (three numbers expected).") from None
    if len(points) % 3:
        raise _error(path, f"{len(points)} STL vertices do not make whole triangles (three per facet).")
    return Scan(points, None, np.arange(len(points), dtype=np.int64).reshape(-1, 3))


# other files a scan names --------------------------------------------------------------


def external_files(path, data: bytes) -> list[str]:
    """The files `path` (whose bytes are `data`) refers to that lie outside its folder, as
    written in it: an OBJ's `mtllib` libraries and the maps those name; a glTF's buffer
    and image URIs (data: URIs are inside the file). Blender's importers would read them,
    and an exporter would embed a texture into the output."""
    path = Path(path)
    folder = path.parent.resolve()
    kind = SUFFIXES.get(path.suffix.lower())
    named: list[tuple[Path, str]] = []  # (the file that names it, the name as written)
    try:
        if kind == "OBJ":
            for lib in _obj_words(data, b"mtllib"):
                named.append((path, lib))
                mtl = path.parent / lib
                if folder in mtl.resolve().parents and mtl.is_file():
                    named += [(mtl, m) for m in _mtl_maps(mtl.read_bytes())]
        elif kind == "GLTF":
            doc, _ = _gltf_document(path, data)
            from urllib.parse import unquote

            named += [(path, unquote(item["uri"])) for key in ("buffers", "images") for item in doc.get(key, [])
                      if isinstance(item, dict) and isinstance(item.get("uri"), str)
                      and not item["uri"].startswith("data:")]
    except (OSError, SliceRigError, ValueError, TypeError, AttributeError):
        return []  # unreadable here: reading the scan itself says what is wrong
    return [name for where, name in named if folder not in (where.parent / name).resolve().parents]


def _obj_words(data: bytes, keyword: bytes) -> list[str]:
    """The file names after `keyword` on the lines that start with it (spaces split names,
    as OBJ writers do)."""
    lines = re.findall(rb"^[ \t]*" + keyword + rb"[ \t]+([^\r\n#]+)", data, re.MULTILINE)
    return [w.decode("utf-8", "replace") for line in lines for w in line.split()]


def _mtl_maps(data: bytes) -> list[str]:
    """The image files an MTL library names (map_Kd, bump, disp, refl, ...): the last word
    of each such line, after its options."""
    lines = re.findall(rb"^[ \t]*(?:map_\w+|bump|disp|decal|refl|norm)[ \t]+([^\r\n#]+)", data,
                       re.MULTILINE | re.IGNORECASE)
    return [line.split()[-1].decode("utf-8", "replace") for line in lines if line.split()]


# XYZ ----------------------------------------------------------------------------------


def _read_xyz(path, data: bytes) -> Scan:
    pos, tokens = _next_header_line(data, 0)
    delimiter = "," if "," in " ".join(tokens) else None
    try:
        [float(w) for w in " ".join(tokens).replace(",", " ").split()]
        body = data  # loadtxt skips the blank and comment lines itself
    except ValueError:
        body = data[pos:]  # a column-name line ("x y z nx ny nz") first
    table = _loadtxt(path, body, "XYZ line", comments="#", delimiter=delimiter)
    if table.size == 0:
        return Scan(np.zeros((0, 3)))
    if table.shape[1] < 3:
        raise _error(path, f"XYZ lines need at least 3 numbers (x y z); found {table.shape[1]}.")
    has_normals = False
    if table.shape[1] >= 6:
        length = np.linalg.norm(table[:, 3:6], axis=1)
        has_normals = bool(np.all(np.abs(length - 1.0) < 1e-2))
    return _split_xyz_normals(table, has_normals)


# ------------------------------------------------------------------------------ writing


def write_ply(path, points, normals=None, binary: bool = True, big_endian: bool = False) -> None:
    """Write points (and normals) as a PLY vertex element of doubles (no faces)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    names = ["x", "y", "z"]
    columns = [points]
    if normals is not None:
        normals = np.asarray(normals, np.float64).reshape(-1, 3)
        if normals.shape != points.shape:
            raise SliceRigError(f"Normals {normals.shape} do not match points {points.shape}.")
        names += ["nx", "ny", "nz"]
        columns.append(normals)
    fmt = ("binary_big_endian" if big_endian else "binary_little_endian") if binary else "ascii"
    header = ["ply", f"format {fmt} 1.0", "comment written by Slice Rig", f"element vertex {len(points)}"]
    header += [f"property double {n}" for n in names]
    header.append("end_header\n")
    table = np.hstack(columns)
    body = io.BytesIO()
    body.write("\n".join(header).encode("ascii"))
    if binary:
        body.write(table.astype(">f8" if big_endian else "<f8").tobytes())
    else:
        np.savetxt(body, table, fmt="%.17g")
    write_atomic(path, body.getvalue())


def check_output(path, suffix: str) -> None:
    """Refuse, before any work, an output that cannot be written or that is not a
    `suffix` file (so a scan given twice, `skeleton a.ply a.ply`, is never overwritten)."""
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise SliceRigError(f"The output {path} would not be a {suffix} file: name it *{suffix} "
                            f"(this also keeps a scan from being overwritten).")
    folder = path.parent
    if not folder.is_dir():
        raise SliceRigError(f"Cannot write {path}: the folder {folder} does not exist.")
    if path.is_dir():
        raise SliceRigError(f"Cannot write {path}: it is a folder.")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise SliceRigError(f"Cannot write {path}: the folder {folder} is not writable.")


def write_atomic(path, data: bytes) -> None:
    """`data` to `path` through a temporary file beside it and a rename: `path` is never
    left half-written (a full disk, Ctrl-C), and a reader sees the old or the new file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        try:
            with open(tmp, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
    except OSError as ex:
        raise SliceRigError(f"Cannot write {path}: {ex.strerror or ex}.") from None


def write_skeleton_json(path, skeleton) -> None:
    """Write {"nodes": [[x,y,z],...], "edges": [[i,j],...], "radius": [...], "meta": {...}}
    (one row a line; `meta`: what the extractor used and found, when the skeleton has it)."""
    nodes = np.asarray(skeleton.nodes, np.float64).reshape(-1, 3)
    edges = np.asarray(skeleton.edges, np.int64).reshape(-1, 2)
    radius = np.asarray(skeleton.radius, np.float64).reshape(-1)

    def rows(a) -> str:
        return ",\n    ".join(json.dumps(r) for r in a.tolist())

    meta = getattr(skeleton, "meta", None)
    tail = f',\n  "meta": {json.dumps(meta)}' if meta else ""
    text = (f'{{\n  "nodes": [\n    {rows(nodes)}\n  ],\n  "edges": [\n    {rows(edges)}\n  ],\n'
            f'  "radius": {json.dumps(radius.tolist())}{tail}\n}}\n')
    write_atomic(path, text.encode("utf-8"))
