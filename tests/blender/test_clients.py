# SPDX-License-Identifier: GPL-3.0-or-later
"""The exported .glb in real clients: the Khronos glTF validator, and three.js, which loads
the rig, plays its animation and skins the vertices on the CPU (SkinnedMesh.
getVertexPosition); its positions must be Blender's, within 0.1% of the scan's size.

Node.js runs tests/blender/clients/gltf_clients.mjs from .venv/node, where this module
installs the pinned npm packages on first use. Only a machine without Node skips."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import bpy
import numpy as np
import pytest

import slice_rig
from slice_rig.core.neighbours import Grid
from slice_rig.pipeline import demo

ROOT = Path(slice_rig.__file__).resolve().parent
PACKAGES = ("gltf-validator@2.0.0-dev.3.10", "three@0.187.0")
SCRIPT = ROOT / "tests" / "blender" / "clients" / "gltf_clients.mjs"
DATA = ROOT.parent / "shared" / "data"
FRAME = 6  # a quarter of the demo's 24-frame cycle: legs swung out
TO_GLTF = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # Blender z-up -> glTF y-up, as the exporter turns


@pytest.fixture(scope="module")
def clients() -> Path:
    """A folder with node_modules holding the clients, and the script beside them."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("Node.js (node and npm) is not installed: the glTF validator and three.js run on it")
    folder = ROOT / ".venv" / "node"
    folder.mkdir(parents=True, exist_ok=True)
    stamp = folder / "installed.txt"
    if not stamp.is_file() or stamp.read_text() != " ".join(PACKAGES):
        run = subprocess.run([npm, "install", "--prefix", str(folder), "--no-audit", "--no-fund", "--silent",
                              *PACKAGES], capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, f"npm install failed: {run.stderr[-2000:]}"
        stamp.write_text(" ".join(PACKAGES))
    shutil.copy(SCRIPT, folder / SCRIPT.name)
    return folder


def node(clients: Path, *args) -> dict:
    run = subprocess.run(["node", str(clients / SCRIPT.name), *map(str, args)], capture_output=True, text=True,
                         timeout=300, cwd=clients)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def blender_frame(blend: Path, scan: str, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(stored, posed world) vertices in glTF axes of what was exported for `scan` (its
    skin surface, or the scan itself), from the saved .blend at `frame`."""
    slice_rig.register()  # for the scan's Slice Rig properties (its skin)
    try:
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
        mesh = demo.exported(bpy.data.objects[scan])
        for mod in mesh.modifiers:  # the demo's display-only Mesh to Points of a points-only scan
            if mod.type == "NODES":
                mod.show_viewport = False
        co = np.empty(len(mesh.data.vertices) * 3, np.float32)
        mesh.data.vertices.foreach_get("co", co)
        bpy.context.scene.frame_set(frame)
        evaluated = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
        deformed = evaluated.to_mesh()
        posed = np.empty(len(deformed.vertices) * 3, np.float32)
        deformed.vertices.foreach_get("co", posed)
        evaluated.to_mesh_clear()
        m = np.array(mesh.matrix_world)
    finally:
        slice_rig.unregister()
    posed = posed.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    return co.reshape(-1, 3).astype(np.float64) @ TO_GLTF.T, posed @ TO_GLTF.T


def assert_three_skins_like_blender(clients: Path, glb: Path, blend: Path, scan: str, tmp_path: Path) -> None:
    report = node(clients, "validate", glb)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]
    out = tmp_path / "three.bin"
    info = node(clients, "skin", glb, FRAME / demo.CYCLE, out)
    assert len(info["meshes"]) == 1, f"one SkinnedMesh in three.js, got {info['meshes']}"
    stored_three, posed_three = np.fromfile(out, np.float32).astype(np.float64).reshape(2, -1, 3)
    stored, posed = blender_frame(blend, scan, FRAME)
    size = float(np.linalg.norm(np.ptp(stored, axis=0)))
    # three's vertices are Blender's (the exporter may split or reorder them): by position
    match, gap = Grid(stored, size / 100).knn(stored_three, 1)
    assert gap.max() < 1e-5 * size
    rest = blender_frame(blend, scan, 0)[1]
    assert np.linalg.norm(posed - rest, axis=1).max() > 0.02 * size, "the clip moves the scan"
    error = np.linalg.norm(posed_three - posed[match[:, 0]], axis=1)
    print(f"{glb.name}: {len(stored_three)} vertices in three.js, farthest {error.max() / size:.1e} of the size "
          f"from Blender's; validator: {report['warnings']} warnings")
    assert error.max() < 1e-3 * size, f"three.js is {error.max() / size:.2%} of the size from Blender"


def test_three_js_skins_the_demo_point_scan_like_blender(clients, tmp_path):
    out = tmp_path / "out"
    assert demo.main(["--out", str(out), "--points", "6000", "--no-render"]) == 0
    assert_three_skins_like_blender(clients, out / "quadruped.glb", out / "quadruped.blend", "quadruped", tmp_path)


def _indices(glb: Path) -> np.ndarray:
    """The first primitive's triangle indices, from the file's binary chunk."""
    import struct

    data = glb.read_bytes()
    n_json = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20:20 + n_json])
    binary = data[20 + n_json + 8:]
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["indices"]]
    view = gltf["bufferViews"][acc["bufferView"]]
    dtype = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32}[acc["componentType"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, dtype, acc["count"], start).astype(np.int64)


def test_three_js_skins_the_points_only_glb_like_blender_moves_the_points(clients, tmp_path):
    """--points-only: each point a small triangle weighted like it; in three.js the
    triangles' centres go where Blender puts the points."""
    out = tmp_path / "out"
    assert demo.main(["--out", str(out), "--points", "3000", "--no-render", "--points-only"]) == 0
    glb = out / "quadruped.glb"
    report = node(clients, "validate", glb)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]
    info = node(clients, "skin", glb, FRAME / demo.CYCLE, tmp_path / "three.bin")
    assert len(info["meshes"]) == 1 and info["meshes"][0]["vertices"] == 3 * 3000, info
    stored_three, posed_three = np.fromfile(tmp_path / "three.bin", np.float32).astype(np.float64).reshape(2, -1, 3)
    tri = _indices(glb).reshape(-1, 3)
    rest_c, posed_c = stored_three[tri].mean(axis=1), posed_three[tri].mean(axis=1)
    stored, posed = blender_frame(out / "quadruped.blend", "quadruped", FRAME)
    size = float(np.linalg.norm(np.ptp(stored, axis=0)))
    match, gap = Grid(stored, size / 100).knn(rest_c, 1)
    assert gap.max() < 1e-5 * size, "each triangle is centred on its point"
    error = np.linalg.norm(posed_c - posed[match[:, 0]], axis=1)
    assert np.linalg.norm(posed - stored, axis=1).max() > 0.02 * size, "the clip moves the scan"
    assert error.max() < 1e-3 * size, f"three.js is {error.max() / size:.2%} of the size from Blender"


@pytest.mark.parametrize("name", ["wolf.obj", "elephant.obj", "horse1_0.5.off"])
def test_three_js_skins_real_scans_like_blender(clients, tmp_path, name):
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"{path} is not here (the shared test data lives beside the repository)")
    from slice_rig.pipeline import batch

    up = "z" if name == "wolf.obj" else "auto"  # wolf.obj is stored z-up
    result = batch.rig_file(str(path), str(tmp_path), animate=True, up=up)
    assert result.error is None, result.error
    stem = path.stem
    assert_three_skins_like_blender(clients, tmp_path / f"{stem}.glb", tmp_path / f"{stem}.blend", stem, tmp_path)
