# SPDX-License-Identifier: GPL-3.0-or-later
"""Bad inputs and faults, as the most demanding user brings them, against the reader, the
extractor and `python -m slice_rig skeleton`: each gives a correct result or an early,
clear refusal that names the problem, and nothing of the user's is overwritten."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest

from slice_rig.core.errors import SliceRigError
from slice_rig.core.params import SkeletonParams
from slice_rig.core.pointio import read_scan, write_ply, write_skeleton_json
from slice_rig.core.samples import make_sample
from slice_rig.core.skeleton import extract_skeleton
from test_extractor import run_cli


@pytest.fixture(scope="module")
def tube():
    return make_sample("tube", "clean", 4000).points


# ---------------------------------------------------------------------------- reading


def test_a_pipe_or_a_device_is_refused_at_once_not_read_forever(tmp_path):
    fifo = tmp_path / "scan.ply"
    os.mkfifo(fifo)
    done = {}
    reader = threading.Thread(target=lambda: done.setdefault("error", _refusal(fifo)), daemon=True)
    reader.start()
    reader.join(10)
    assert not reader.is_alive(), "reading a FIFO blocked"
    assert "not a regular file" in done["error"]
    if os.path.exists("/dev/zero"):
        assert "not a regular file" in _refusal("/dev/zero")


def _refusal(path) -> str:
    try:
        read_scan(path)
    except SliceRigError as ex:
        return str(ex)
    return "read"


def test_nan_coordinates_are_refused_by_name(tmp_path, tube):
    bad = tube.copy()
    bad[17] = np.nan
    write_ply(tmp_path / "nan.ply", bad)
    (tmp_path / "inf.obj").write_text("v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SliceRigError, match=r"1 of 4000 vertices have NaN or infinite coordinates \(the first is vertex 17\)"):
        read_scan(tmp_path / "nan.ply")
    with pytest.raises(SliceRigError, match="NaN or infinite"):
        read_scan(tmp_path / "inf.obj")


def test_a_header_claiming_more_vertices_than_the_file_holds_is_refused(tmp_path, tube):
    path = tmp_path / "huge.ply"
    write_ply(path, tube)
    data = path.read_bytes().replace(b"element vertex 4000", b"element vertex 2147483647")
    path.write_bytes(data)
    with pytest.raises(SliceRigError, match="truncated: the header declares 2147483647 vertices"):
        read_scan(path)


def test_the_wrong_byte_order_is_refused_or_gives_no_skeleton_never_a_crash(tmp_path, tube):
    path = tmp_path / "swapped.ply"
    write_ply(path, tube, big_endian=True)
    path.write_bytes(path.read_bytes().replace(b"binary_big_endian", b"binary_little_endian"))
    with pytest.raises(SliceRigError):  # junk numbers: NaN, or no tube-like shape
        scan = read_scan(path)
        extract_skeleton(scan.points)


def test_stl_binary_and_ascii_are_read_and_a_short_one_is_refused(tmp_path):
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 0, 1], [0, 1, 1]]], np.float32)
    rows = np.zeros(2, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rows["v"] = tri
    blob = b"\0" * 80 + np.uint32(2).tobytes() + rows.tobytes()
    (tmp_path / "two.stl").write_bytes(blob)
    scan = read_scan(tmp_path / "two.stl")
    np.testing.assert_array_equal(scan.points, tri.reshape(-1, 3))
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2], [3, 4, 5]])
    text = "solid t\n" + "".join("facet normal 0 0 1\nouter loop\n" + "".join(f"vertex {x} {y} {z}\n" for x, y, z in t)
                                 + "endloop\nendfacet\n" for t in tri.tolist()) + "endsolid t\n"
    (tmp_path / "two_ascii.stl").write_text(text)
    np.testing.assert_array_equal(read_scan(tmp_path / "two_ascii.stl").points, tri.reshape(-1, 3))
    (tmp_path / "short.stl").write_bytes(blob[:-10])
    with pytest.raises(SliceRigError, match="declares 2 triangles"):
        read_scan(tmp_path / "short.stl")


def test_files_named_outside_the_scans_folder_are_refused_unless_allowed(tmp_path):
    scans, elsewhere = tmp_path / "scans", tmp_path / "private"
    scans.mkdir()
    elsewhere.mkdir()
    (elsewhere / "secret.mtl").write_text("newmtl a\nmap_Kd photo.png\n")
    obj = scans / "tri.obj"
    obj.write_text("mtllib ../private/secret.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SliceRigError, match=r"refers to '../private/secret.mtl' outside its own folder.*--allow-external"):
        read_scan(obj)
    assert len(read_scan(obj, external=True).points) == 3
    # a library beside the scan is fine, but not the texture it takes from elsewhere
    (scans / "own.mtl").write_text("newmtl a\nmap_Kd -bm 1 /etc/hostname\n")
    obj.write_text("mtllib own.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SliceRigError, match="'/etc/hostname' outside"):
        read_scan(obj)
    gltf = scans / "tri.gltf"
    gltf.write_text(json.dumps({"asset": {"version": "2.0"}, "images": [{"uri": "../private/photo.png"}]}))
    with pytest.raises(SliceRigError, match="'../private/photo.png' outside"):
        read_scan(gltf)


# ------------------------------------------------------------------------ the extractor


@pytest.mark.parametrize("scale", [1e-300, 1e300])
def test_absurd_but_finite_scales_give_the_same_tube(tube, scale):
    base = extract_skeleton(tube)
    sk = extract_skeleton(tube * scale)
    assert abs(len(sk.nodes) - len(base.nodes)) <= 2 and sk.junctions == 0
    np.testing.assert_allclose(sk.nodes[:, 2].max() / scale, base.nodes[:, 2].max(), rtol=0.02)


@pytest.mark.parametrize("far", [[[1e6, 0.0, 0.0]], [[0.0, 1e12, 0.0]], [[1e3, 0, 0], [1e3, 1, 0], [-1e3, 5, 5]]])
def test_stray_points_far_off_leave_the_skeleton_as_it_is_and_keep_a_bone(tube, far):
    """A scanner's stray returns far from the scan (a thousand to a trillion times its size)
    used to set the box the scan is measured by, leaving it a speck: a crash. Now they are
    outliers, the skeleton is the one without them, and each is weighted as the scan's
    point nearest it."""
    base = extract_skeleton(tube, seed=0)
    sk = extract_skeleton(np.vstack([tube, far]), seed=0)
    assert sk.meta["outliers"] == len(far)
    np.testing.assert_allclose(sk.nodes, base.nodes, atol=1e-9)
    nearest = np.argmin(((np.asarray(far)[:, None, :] - tube[None]) ** 2).sum(axis=2), axis=1)
    assert np.array_equal(sk.point_group[len(tube):], sk.point_group[nearest])  # weighted as that point


@pytest.mark.parametrize("faces, problem", [
    ([[0, 1, 99999]], "refer to vertex 99999, but there are 4000 points"),
    ([[0, 1, -1]], "refer to vertex -1"),
    ([[0, 1]], r"\(F, 3\) array"),
    ([[0.5, 1, 2]], "whole-number vertex indices"),
])
def test_faces_that_do_not_fit_the_points_are_refused_by_name(tube, faces, problem):
    with pytest.raises(SliceRigError, match=problem):
        extract_skeleton(tube, faces=np.array(faces))


def test_a_cube_and_a_sphere_are_refused_not_rigged():
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, (8000, 3))
    cube = np.where(np.arange(len(u))[:, None] % 3 == np.arange(3), np.sign(u), u)
    with pytest.raises(SliceRigError, match="blob or a box"):
        extract_skeleton(cube)
    v = rng.normal(size=(8000, 3))
    with pytest.raises(SliceRigError, match="not tubular|blob"):
        extract_skeleton(v / np.linalg.norm(v, axis=1, keepdims=True))


def test_non_finite_settings_are_refused_by_name_and_float32_bounds_pass():
    with pytest.raises(SliceRigError, match="thickness must be a finite number"):
        SkeletonParams(thickness=float("inf")).check()
    with pytest.raises(SliceRigError, match="angle step must be a finite number"):
        SkeletonParams(angle_step=float("nan")).check()
    SkeletonParams(angle_step=float(np.float32(0.5)), thickness=float(np.float32(6.0))).check()  # the panel's own limits
    SkeletonParams(angle_step=np.float32(0.49999999)).check()
    with pytest.raises(SliceRigError, match="between 0.5 and 30"):
        SkeletonParams(angle_step=0.49).check()


# ------------------------------------------------------------------------ the command


def test_skeleton_never_overwrites_the_scan(tmp_path, tube):
    scan = tmp_path / "a.ply"
    write_ply(scan, tube)
    before = scan.read_bytes()
    for out in (scan, tmp_path / "b.ply"):
        run = run_cli("skeleton", scan, out, timeout=120)
        assert run.returncode == 2 and "name it *.json" in run.stderr, run.stderr
    assert scan.read_bytes() == before and not (tmp_path / "b.ply").exists()


def test_bad_options_and_outputs_fail_before_the_scan_is_read(tmp_path, tube):
    scan = tmp_path / "a.ply"
    write_ply(scan, tube)
    start = time.perf_counter()
    run = run_cli("skeleton", scan, tmp_path / "a.json", "--thickness", "inf", timeout=120)
    assert run.returncode == 2 and "thickness must be a finite number" in run.stderr
    run = run_cli("skeleton", scan, tmp_path / "no" / "such" / "a.json", timeout=120)
    assert run.returncode == 2 and "does not exist" in run.stderr
    # checked before reading: a FIFO input would block a reader, the output error comes first
    fifo = tmp_path / "pipe.ply"
    os.mkfifo(fifo)
    run = run_cli("skeleton", fifo, tmp_path / "no" / "a.json", timeout=120)
    assert run.returncode == 2 and "does not exist" in run.stderr
    assert time.perf_counter() - start < 60  # generous: interpreter starts only, no extraction


def test_skeleton_json_is_replaced_whole(tmp_path, tube):
    sk = extract_skeleton(tube)
    path = tmp_path / "t.json"
    path.write_text("old")
    write_skeleton_json(path, sk)
    assert json.loads(path.read_text())["nodes"] and sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(SliceRigError, match="Cannot write"):
        write_skeleton_json(tmp_path / "dir.json", sk)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.json", "t.json"], "no temporary file left"


def test_a_cloud_filling_a_volume_is_refused():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(20000, 3))
    ball = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.random((20000, 1)) ** (1 / 3)
    for solid in (rng.uniform(-1, 1, (20000, 3)), ball, rng.uniform(-1, 1, (20000, 3)) * [1, 0.1, 0.1]):
        with pytest.raises(SliceRigError, match="The points fill a volume"):
            extract_skeleton(solid)
