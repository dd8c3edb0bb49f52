# SPDX-License-Identifier: GPL-3.0-or-later
"""Point files in and skeleton files out, numpy only (no bpy).

`read_points(path)` reads the vertices (and normals, when the file has them) of
- PLY: ascii, binary_little_endian, binary_big_endian; any scalar types; the vertex
  element may come after other elements and carry extra properties (colours, ...);
  other elements (faces with list properties, ...) are skipped;
- OFF and its variants (OFF, NOFF, COFF, CNOFF, STOFF, ... and suffixed keywords such
  as `NOFF_SK`); faces are ignored;
- OBJ: `v` lines; `vn` lines are taken as normals only when there is exactly one per `v`;
- XYZ (also .pts, .txt, .asc): `x y z [nx ny nz ...]` per line, whitespace or commas;
  columns 4-6 are normals only if they are unit vectors (so colours are never mistaken).

Bodies are parsed by numpy in one go (np.frombuffer / np.loadtxt); Python only walks the
header lines. Every problem raises SliceRigError naming the file and what is wrong.
"""

from __future__ import annotations

import io
import json
import re
import warnings
from pathlib import Path

import numpy as np

from .errors import SliceRigError

SUFFIXES = {".ply": "PLY", ".off": "OFF", ".obj": "OBJ", ".xyz": "XYZ", ".pts": "XYZ", ".txt": "XYZ", ".asc": "XYZ"}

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


def read_points(path) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N,3) float64, normals (N,3) float64 or None) of a PLY, OFF, OBJ or XYZ file.

    The format comes from the extension; a file whose extension is not known is
    recognised by its `ply` / `OFF` header. Normals are returned as stored (not
    normalised, sign untouched); the extractor checks and normalises them.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise _error(path, "it is a folder, not a point file.") from None
    except OSError as ex:
        raise _error(path, f"{ex.strerror or ex}.") from None
    if not data or data.isspace():
        raise _error(path, "the file is empty.")
    kind = SUFFIXES.get(path.suffix.lower()) or _sniff(data)
    if kind is None:
        raise _error(path, f"unknown file type {path.suffix or '(no extension)'!r}; "
                           "use a PLY, OFF, OBJ or XYZ file (.ply, .off, .obj, .xyz).")
    if kind != "PLY" and data.startswith(b"ply") and data[3:4] in (b"\n", b"\r"):
        kind = "PLY"  # a PLY file under another name
    if kind != "PLY" and _looks_binary(data):
        raise _error(path, f"it holds binary data, not {kind} text; is it really a {path.suffix or kind} file?")
    reader = {"PLY": _read_ply, "OFF": _read_off, "OBJ": _read_obj, "XYZ": _read_xyz}[kind]
    points, normals = reader(path, data)
    if len(points) == 0:
        raise _error(path, f"the {kind} file holds no points.")
    return points, normals


def _sniff(data: bytes) -> str | None:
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


def _split_xyz_normals(table: np.ndarray, has_normals: bool) -> tuple[np.ndarray, np.ndarray | None]:
    points = np.ascontiguousarray(table[:, :3], dtype=np.float64)
    normals = np.ascontiguousarray(table[:, 3:6], dtype=np.float64) if has_normals else None
    return points, normals


# PLY ----------------------------------------------------------------------------------


def _read_ply(path, data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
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
        return _split_xyz_normals(table, normal_names is not None)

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
    return _split_xyz_normals(table, normal_names is not None)


def _ply_header(path, lines: list[str]):
    """(byte order or None for ascii, [(element name, count, [(prop, type | 'list')])])."""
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
                    elements[-1][2].append((words[4], "list"))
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


def _read_off(path, data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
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
        if n_vertices < 0:
            raise ValueError
    except (IndexError, ValueError):
        raise _error(path, f"the OFF counts line {' '.join(counts)[:60]!r} does not start with a vertex count.") from None
    has_normals = match.group(3) is not None
    cols = (0, 1, 2, 3, 4, 5) if has_normals else (0, 1, 2)
    if n_vertices == 0:
        return np.zeros((0, 3)), None
    table = _loadtxt(path, data[pos:], "OFF vertex line", usecols=cols, max_rows=n_vertices, comments="#")
    if len(table) < n_vertices:
        raise _error(path, f"truncated: the header declares {n_vertices} vertices but only {len(table)} were found.")
    return _split_xyz_normals(table, has_normals)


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


def _read_obj(path, data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    raw = np.frombuffer(data, np.uint8)
    starts = np.concatenate([[0], np.flatnonzero(raw == 10) + 1])
    starts = starts[starts < len(raw)]
    last = len(raw) - 1
    c0, c1, c2 = raw[starts], raw[np.minimum(starts + 1, last)], raw[np.minimum(starts + 2, last)]
    is_v = (c0 == ord("v")) & ((c1 == 32) | (c1 == 9))
    is_vn = (c0 == ord("v")) & (c1 == ord("n")) & ((c2 == 32) | (c2 == 9))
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
    return np.ascontiguousarray(points), None if normals is None else np.ascontiguousarray(normals)


def _only(raw: np.ndarray, starts: np.ndarray, keep: np.ndarray, content: np.ndarray, keyword: int) -> bytes:
    """A copy of the text where the lines `keep` have their keyword blanked and every
    other line with content starts with '#'."""
    text = raw.copy()
    text[starts[~keep & content]] = ord("#")
    for k in range(keyword):
        text[starts[keep] + k] = 32
    return text.tobytes()


# XYZ ----------------------------------------------------------------------------------


def _read_xyz(path, data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    pos, tokens = _next_header_line(data, 0)
    delimiter = "," if "," in " ".join(tokens) else None
    try:
        [float(w) for w in " ".join(tokens).replace(",", " ").split()]
        body = data  # loadtxt skips the blank and comment lines itself
    except ValueError:
        body = data[pos:]  # a column-name line ("x y z nx ny nz") first
    table = _loadtxt(path, body, "XYZ line", comments="#", delimiter=delimiter)
    if table.size == 0:
        return np.zeros((0, 3)), None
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
    try:
        with open(path, "wb") as f:
            f.write("\n".join(header).encode("ascii"))
            if binary:
                f.write(table.astype(">f8" if big_endian else "<f8").tobytes())
            else:
                np.savetxt(f, table, fmt="%.17g")
    except OSError as ex:
        raise SliceRigError(f"Cannot write {path}: {ex.strerror or ex}.") from None


def write_skeleton_json(path, skeleton) -> None:
    """Write {"nodes": [[x,y,z],...], "edges": [[i,j],...], "radius": [...]} (one row a line)."""
    nodes = np.asarray(skeleton.nodes, np.float64).reshape(-1, 3)
    edges = np.asarray(skeleton.edges, np.int64).reshape(-1, 2)
    radius = np.asarray(skeleton.radius, np.float64).reshape(-1)

    def rows(a) -> str:
        return ",\n    ".join(json.dumps(r) for r in a.tolist())

    text = (f'{{\n  "nodes": [\n    {rows(nodes)}\n  ],\n  "edges": [\n    {rows(edges)}\n  ],\n'
            f'  "radius": {json.dumps(radius.tolist())}\n}}\n')
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as ex:
        raise SliceRigError(f"Cannot write {path}: {ex.strerror or ex}.") from None
