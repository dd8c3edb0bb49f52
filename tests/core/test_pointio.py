# SPDX-License-Identifier: GPL-3.0-or-later
"""core.pointio: PLY / OFF / OBJ / XYZ in, PLY and skeleton JSON out."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from slice_rig.core.errors import SliceRigError
from slice_rig.core.pointio import read_scan, write_ply, write_skeleton_json


def read_points(path):
    scan = read_scan(path)
    return scan.points, scan.normals

RNG = np.random.default_rng(7)
POINTS = RNG.normal(size=(257, 3))
NORMALS = POINTS / np.linalg.norm(POINTS, axis=1, keepdims=True)


# --------------------------------------------------------------------------------- PLY


@pytest.mark.parametrize("binary,big_endian", [(False, False), (True, False), (True, True)],
                         ids=["ascii", "binary_le", "binary_be"])
@pytest.mark.parametrize("with_normals", [False, True], ids=["points", "normals"])
def test_ply_round_trip(tmp_path, binary, big_endian, with_normals):
    path = tmp_path / "cloud.ply"
    write_ply(path, POINTS, NORMALS if with_normals else None, binary=binary, big_endian=big_endian)
    points, normals = read_points(path)
    assert points.dtype == np.float64 and points.shape == POINTS.shape
    np.testing.assert_array_equal(points, POINTS)
    if with_normals:
        np.testing.assert_array_equal(normals, NORMALS)
    else:
        assert normals is None


def _custom_ply(path, fmt: str, points, normals, before: int = 2, faces: int = 3, xyz_type: str = "float") -> None:
    """A PLY with an element before the vertices, interleaved extra vertex properties
    (colours, an int), xyz of type `xyz_type`, and a face element with a list property."""
    codes = {"float": "f4", "double": "f8", "int": "i4", "short": "i2", "uchar": "u1", "char": "i1",
             "ushort": "u2", "uint": "u4"}
    n = len(points)
    colour = RNG.integers(0, 256, size=(n, 3))
    flags = RNG.integers(-5, 5, size=n)
    props = [("x", xyz_type), ("red", "uchar"), ("y", xyz_type), ("green", "uchar"), ("blue", "uchar"),
             ("flags", "int"), ("z", xyz_type)]
    cols = [points[:, 0], colour[:, 0], points[:, 1], colour[:, 1], colour[:, 2], flags, points[:, 2]]
    if normals is not None:
        props += [("nx", "double"), ("ny", "double"), ("nz", "double")]
        cols += [normals[:, 0], normals[:, 1], normals[:, 2]]
    header = ["ply", f"format {fmt} 1.0", "comment made by a test", "obj_info anything",
              f"element camera {before}", "property float px", "property uchar py",
              f"element vertex {n}"]
    header += [f"property {t} {name}" for name, t in props]
    header += [f"element face {faces}", "property list uchar int vertex_indices", "property float quality",
               "end_header"]
    face_idx = RNG.integers(0, n, size=(faces, 3))
    if fmt == "ascii":
        lines = [f"{i}.5 {i}" for i in range(before)]
        lines += [" ".join(repr(float(c[i])) if c.dtype.kind == "f" else str(int(c[i])) for c in cols)
                  for i in range(n)]
        lines += [f"3 {a} {b} {c} 0.25" for a, b, c in face_idx]
        path.write_bytes(("\n".join(header + lines) + "\n").encode())
        return
    e = "<" if fmt == "binary_little_endian" else ">"
    cam = np.zeros(before, [("px", e + "f4"), ("py", "u1")])
    vert = np.zeros(n, [(name, e + codes[t]) for name, t in props])
    for (name, _), c in zip(props, cols):
        vert[name] = c
    face = np.zeros(faces, [("k", "u1"), ("i", e + "i4", (3,)), ("q", e + "f4")])
    face["k"], face["i"], face["q"] = 3, face_idx, 0.25
    path.write_bytes(("\n".join(header) + "\n").encode() + cam.tobytes() + vert.tobytes() + face.tobytes())


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("with_normals", [False, True], ids=["points", "normals"])
def test_ply_extra_properties_and_elements_are_skipped(tmp_path, fmt, with_normals):
    pts = POINTS.astype(np.float32).astype(np.float64)  # exact in float32
    path = tmp_path / "extra.ply"
    _custom_ply(path, fmt, pts, NORMALS if with_normals else None)
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, pts)
    if with_normals:
        np.testing.assert_array_equal(normals, NORMALS)
    else:
        assert normals is None


@pytest.mark.parametrize("xyz_type", ["double", "int", "short", "ushort", "uchar", "char", "uint"])
@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian"])
def test_ply_any_scalar_type(tmp_path, xyz_type, fmt):
    pts = RNG.integers(0, 100, size=(50, 3)).astype(np.float64)
    path = tmp_path / "typed.ply"
    _custom_ply(path, fmt, pts, None, before=0, xyz_type=xyz_type)
    points, _ = read_points(path)
    np.testing.assert_array_equal(points, pts)


def test_ply_pcl_normal_names_and_crlf_header(tmp_path):
    path = tmp_path / "pcl.ply"
    header = ("ply\r\nformat binary_little_endian 1.0\r\nelement vertex 4\r\n"
              "property float x\r\nproperty float y\r\nproperty float z\r\n"
              "property float normal_x\r\nproperty float normal_y\r\nproperty float normal_z\r\n"
              "property float curvature\r\nend_header\r\n")
    table = np.arange(28, dtype="<f4").reshape(4, 7)
    path.write_bytes(header.encode() + table.tobytes())
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, table[:, :3])
    np.testing.assert_array_equal(normals, table[:, 3:6])


# --------------------------------------------------------------------------------- OFF


def test_off_with_faces_comments_and_counts_on_the_keyword_line(tmp_path):
    path = tmp_path / "box.off"
    path.write_text("# a comment first\nOFF 4 2 0\n"
                    "0 0 0\n1 0 0  # trailing comment\n\n0 1 0\n0 0 1\n"
                    "3 0 1 2\n3 0 2 3\n")
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert normals is None


@pytest.mark.parametrize("keyword,counts", [("NOFF", "3 0"), ("NOFF_SK", "3 0 0"), ("CNOFF", "3 0 0")])
def test_noff_variants_have_normals(tmp_path, keyword, counts):
    pts = POINTS[:3]
    nrm = NORMALS[:3]
    colour = " 0.5 0.5 0.5 1" if keyword.startswith("C") else ""
    lines = [f"{keyword}", counts] + [" ".join(map(repr, [*p, *q])) + colour for p, q in zip(pts.tolist(), nrm.tolist())]
    path = tmp_path / "n.off"
    path.write_text("\n".join(lines) + "\n")
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, pts)
    np.testing.assert_array_equal(normals, nrm)


def test_coff_colours_are_not_normals(tmp_path):
    path = tmp_path / "c.off"
    path.write_text("COFF\n2 0 0\n1 2 3 255 0 0 255\n4 5 6 0 255 0 255\n")
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, [[1, 2, 3], [4, 5, 6]])
    assert normals is None


# --------------------------------------------------------------------------- XYZ, OBJ


def test_xyz_points_normals_colours_commas_and_header(tmp_path):
    plain = tmp_path / "a.xyz"
    np.savetxt(plain, POINTS, fmt="%.17g")
    np.testing.assert_array_equal(read_points(plain)[0], POINTS)
    assert read_points(plain)[1] is None

    with_normals = tmp_path / "b.xyz"
    np.savetxt(with_normals, np.hstack([POINTS, NORMALS]), fmt="%.17g", header="x y z nx ny nz", comments="")
    points, normals = read_points(with_normals)
    np.testing.assert_array_equal(points, POINTS)
    np.testing.assert_array_equal(normals, NORMALS)

    colours = tmp_path / "c.xyz"
    np.savetxt(colours, np.hstack([POINTS, RNG.integers(0, 256, (len(POINTS), 3))]), fmt="%.17g")
    assert read_points(colours)[1] is None

    commas = tmp_path / "d.txt"
    np.savetxt(commas, POINTS, fmt="%.17g", delimiter=", ", header="exported", comments="# ")
    np.testing.assert_array_equal(read_points(commas)[0], POINTS)


def test_obj_vertices_and_aligned_normals(tmp_path):
    path = tmp_path / "m.obj"
    v = "\r\n".join(f"v {x!r} {y!r} {z!r} 0.5 0.5 0.5" for x, y, z in POINTS[:5].tolist())
    vn = "\n".join(f"vn {x!r} {y!r} {z!r}" for x, y, z in NORMALS[:5].tolist())
    path.write_text(f"# OBJ\nmtllib x.mtl\no thing\n{v}\nvt 0.1 0.2\n{vn}\nf 1//1 2//2 3//3\nf 3 4 5\n")
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, POINTS[:5])
    np.testing.assert_array_equal(normals, NORMALS[:5])

    path.write_text(f"{v}\nvn 0 0 1\nf 1//1 2//1 3//1\n")
    points, normals = read_points(path)
    np.testing.assert_array_equal(points, POINTS[:5])
    assert normals is None  # one vn for five v: not per-vertex normals


# ------------------------------------------------------------------------------ errors


def _raises_naming(path, *words):
    with pytest.raises(SliceRigError) as info:
        read_points(path)
    message = str(info.value)
    assert path.name in message, message
    for word in words:
        assert word in message, message
    return message


def test_truncated_binary_ply(tmp_path):
    path = tmp_path / "cut.ply"
    write_ply(path, POINTS, NORMALS)
    path.write_bytes(path.read_bytes()[:-100])
    _raises_naming(path, "truncated", str(len(POINTS)))


def test_truncated_text_files(tmp_path):
    ply = tmp_path / "cut_ascii.ply"
    write_ply(ply, POINTS, binary=False)
    ply.write_bytes(ply.read_bytes()[: len(ply.read_bytes()) // 2])
    _raises_naming(ply, "truncated")
    off = tmp_path / "cut.off"
    off.write_text("OFF\n10 0 0\n0 0 0\n1 1 1\n")
    _raises_naming(off, "truncated", "10")
    header_only = tmp_path / "header_only.ply"
    header_only.write_text("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n")
    _raises_naming(header_only, "end_header")


@pytest.mark.parametrize("name", ["junk.ply", "junk.off", "junk.obj", "junk.xyz", "junk.bin"])
def test_garbage_files(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    _raises_naming(path)


def test_other_bad_files(tmp_path):
    _raises_naming(tmp_path / "missing.ply")
    empty = tmp_path / "empty.xyz"
    empty.write_text("")
    _raises_naming(empty, "empty")
    no_xyz = tmp_path / "no_xyz.ply"
    no_xyz.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n1\n")
    _raises_naming(no_xyz, "'x'")
    bad_type = tmp_path / "bad_type.ply"
    bad_type.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n1\n")
    _raises_naming(bad_type, "float128")
    no_points = tmp_path / "none.off"
    no_points.write_text("OFF\n0 0 0\n")
    _raises_naming(no_points, "no points")
    text = tmp_path / "words.xyz"
    text.write_text("hello world\nthis is not a point cloud\n")
    _raises_naming(text)
    two_cols = tmp_path / "two.xyz"
    two_cols.write_text("1 2\n3 4\n")
    _raises_naming(two_cols, "3 numbers")
    four_d = tmp_path / "four.off"
    four_d.write_text("4OFF\n1 0 0\n1 2 3 4\n")
    _raises_naming(four_d, "4-D")


def test_ply_under_another_extension_is_recognised(tmp_path):
    path = tmp_path / "cloud.dat"
    write_ply(path, POINTS)
    np.testing.assert_array_equal(read_points(path)[0], POINTS)


# ------------------------------------------------------------------------------ output


def test_write_skeleton_json(tmp_path):
    skeleton = SimpleNamespace(nodes=np.array([[0.0, 0, 0], [1, 2, 3.25]]), edges=np.array([[0, 1]]),
                               radius=np.array([0.5, 0.125]))
    path = tmp_path / "s.json"
    write_skeleton_json(path, skeleton)
    data = json.loads(path.read_text())
    assert data == {"nodes": [[0.0, 0.0, 0.0], [1.0, 2.0, 3.25]], "edges": [[0, 1]], "radius": [0.5, 0.125]}
    empty = SimpleNamespace(nodes=np.zeros((0, 3)), edges=np.zeros((0, 2), int), radius=np.zeros(0))
    write_skeleton_json(path, empty)
    assert json.loads(path.read_text()) == {"nodes": [], "edges": [], "radius": []}


# -------------------------------------------------------------------------- real files

REAL = [  # file, points, has normals (see ../shared/data/README.md)
    ("camel3n.off", 17036, True),
    ("woman_11690.off", 11690, True),
    ("tree_small.off", 110423, False),
    ("horse1_0.5.off", 9199, False),
    ("wolf.obj", 3257, False),
    ("octopus.obj", 16554, False),
    ("elephant.obj", 6034, False),
]


@pytest.mark.parametrize("name,count,has_normals", REAL, ids=[r[0] for r in REAL])
def test_real_files_parse(shared_data, name, count, has_normals):
    path = shared_data / name
    if not path.exists():
        pytest.skip(f"{path} is absent")
    points, normals = read_points(path)
    assert points.shape == (count, 3) and points.dtype == np.float64
    assert np.all(np.isfinite(points))
    assert np.ptp(points, axis=0).min() > 0
    if has_normals:
        assert normals.shape == (count, 3)
        # real data: woman_11690.off has 14 all-zero normals, the rest are unit
        unit = np.abs(np.linalg.norm(normals, axis=1) - 1.0) < 1e-3
        assert unit.mean() > 0.99
    else:
        assert normals is None


def test_camel_first_point(shared_data):
    path = shared_data / "camel3n.off"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    points, normals = read_points(path)
    np.testing.assert_array_equal(points[0], [-0.224943, 0.769810, 0.858775])
    np.testing.assert_array_equal(normals[-1], [0.000591, 0.526624, 0.850098])


# ---------------------------------------------------------------------------- faces


def test_off_faces_become_triangles_and_noff_may_hold_plain_points(tmp_path):
    path = tmp_path / "quad.off"
    path.write_text("OFF\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n4 0 1 2 3\n3 0 1 4 255 0 0\n")
    scan = read_scan(path)
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    plain = tmp_path / "plain.off"
    plain.write_text("NOFF\n3 0\n0 0 0\n1 0 0\n0 1 0\n")  # says NOFF, holds x y z only
    scan = read_scan(plain)
    assert scan.points.shape == (3, 3) and scan.normals is None and scan.faces is None


def test_obj_faces_with_texture_and_normal_indices_and_negative_ones(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
                    "f 1/1/1 2/1/1 3/1/1 4/1/1\nf -4 -3 -1\n")
    np.testing.assert_array_equal(read_scan(path).faces, [[0, 1, 2], [0, 2, 3], [0, 1, 3]])
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n")
    with pytest.raises(SliceRigError, match="names vertex 8"):
        read_scan(bad)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_faces_are_read(tmp_path, fmt):
    path = tmp_path / f"f_{fmt}.ply"
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    header = ["ply", f"format {fmt} 1.0", "element vertex 4", "property float x", "property float y",
              "property float z", "element face 2", "property list uchar int vertex_indices", "end_header"]
    if fmt == "ascii":
        body = "\n".join(" ".join(map(str, p)) for p in pts) + "\n3 0 1 2\n3 0 2 3\n"
        path.write_bytes(("\n".join(header) + "\n" + body).encode())
    else:
        e = "<" if fmt.endswith("little_endian") else ">"
        face = np.zeros(2, [("k", "u1"), ("i", e + "i4", (3,))])
        face["k"], face["i"] = 3, [[0, 1, 2], [0, 2, 3]]
        path.write_bytes(("\n".join(header) + "\n").encode() + pts.astype(e + "f4").tobytes() + face.tobytes())
    np.testing.assert_array_equal(read_scan(path).faces, [[0, 1, 2], [0, 2, 3]])


def _glb(doc: dict, blob: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    body = (np.array([len(text), 0x4E4F534A], "<u4").tobytes() + text
            + np.array([len(blob), 0x004E4942], "<u4").tobytes() + blob)
    return b"glTF" + np.array([2, 12 + len(body)], "<u4").tobytes() + body


def test_glb_triangles_in_world_space(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4")
    idx = np.array([0, 1, 2], "<u2")
    blob = pts.tobytes() + idx.tobytes()
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": len(blob)}],
           "bufferViews": [{"buffer": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36, "byteLength": 6}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
                         {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
           "nodes": [{"children": [1], "translation": [0, 0, 5]}, {"mesh": 0, "scale": [2, 2, 2]}]}
    path = tmp_path / "tri.glb"
    path.write_bytes(_glb(doc, blob))
    scan = read_scan(path)
    np.testing.assert_allclose(scan.points, [[0, 0, 5], [2, 0, 5], [0, 2, 5]])
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2]])
    # a .gltf whose buffer points outside its folder is not read
    outside = tmp_path / "sub"
    outside.mkdir()
    (tmp_path / "data.bin").write_bytes(blob)
    doc["buffers"] = [{"byteLength": len(blob), "uri": "../data.bin"}]
    (outside / "tri.gltf").write_text(json.dumps(doc))
    with pytest.raises(SliceRigError, match="refers to '../data.bin' outside its own folder"):
        read_scan(outside / "tri.gltf")
