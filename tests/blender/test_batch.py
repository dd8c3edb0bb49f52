# SPDX-License-Identifier: GPL-3.0-or-later
"""`python -m slice_rig rig`: the headless batch, run as a user runs it (a subprocess of
this interpreter, so the same bpy), in worker processes and in-process. One corrupt file
fails on its own line; the good ones are still written; the exit status says so."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from slice_rig.core.pointio import write_ply
from slice_rig.core.samples import make_sample

GOOD = ("tube", "y_branch", "bent_tube")


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scans")
    for shape in GOOD:
        sample = make_sample(shape, "clean", 4000)
        write_ply(folder / f"{shape}.ply", sample.points, sample.normals)
    (folder / "corrupt.ply").write_bytes(bytes(range(256)) * 8)
    (folder / "notes.txt").write_text("not a scan: folders are filtered by extension")
    return folder


def _rig(*args, timeout=120) -> subprocess.CompletedProcess:
    # The subprocess inherits this environment: PYTHONPATH (slice_rig) and the tests'
    # own BLENDER_USER_RESOURCES. A hang (bpy 4.5 at exit) fails through the timeout.
    return subprocess.run([sys.executable, "-m", "slice_rig", "rig", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


@pytest.mark.parametrize("jobs", [2, 1])
def test_batch_folder_with_a_corrupt_file(scans, tmp_path, jobs):
    out = tmp_path / "out"
    run = _rig(scans, "--out", out, "--jobs", jobs)
    assert run.returncode == 1, run.stdout + run.stderr
    lines = run.stdout.splitlines()
    assert len(lines) == 4, run.stdout  # one line per file, Blender's own output is on stderr
    failed = [ln for ln in lines if ln.startswith("FAILED ")]
    assert len(failed) == 1 and failed[0].startswith("FAILED corrupt.ply: "), run.stdout
    for shape in GOOD:
        assert any(ln.startswith("[") and f"] {shape}.ply: " in ln and " bones, 4000 points, " in ln
                   for ln in lines), run.stdout
    written = sorted(p.name for p in out.iterdir())
    assert written == sorted(f"{s}.{ext}" for s in GOOD for ext in ("blend", "glb", "json")), written
    for shape in GOOD:
        skeleton = json.loads((out / f"{shape}.json").read_text())
        assert set(skeleton) == {"nodes", "edges", "radius"}
        assert len(skeleton["nodes"]) == len(skeleton["radius"]) >= 2 and skeleton["edges"]
        assert (out / f"{shape}.glb").read_bytes()[:4] == b"glTF"
        assert (out / f"{shape}.blend").stat().st_size > 0


def test_batch_all_good_exits_zero(scans, tmp_path):
    out = tmp_path / "out"
    run = _rig(scans / "tube.ply", "--out", out, "--jobs", 2)  # one file: in-process
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.startswith("[1/1] tube.ply: "), run.stdout
    assert sorted(p.name for p in out.iterdir()) == ["tube.blend", "tube.glb", "tube.json"]
