# SPDX-License-Identifier: GPL-3.0-or-later
"""`pip install .` from a clean virtual environment, as a pipeline user installs Slice Rig:
the `slice-rig` command exists, extracts a skeleton with numpy alone, and the package
imports without bpy. Built from a copy of the checkout, so the build leaves nothing in it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from slice_rig.core.pointio import write_ply
from slice_rig.core.samples import make_sample

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The bin folder of a new venv with the package pip-installed from a copy of the repo."""
    root = tmp_path_factory.mktemp("install")
    source = root / "src"
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip(f"not a git checkout: {tracked.stderr.strip()}")
    for name in tracked.stdout.splitlines():
        if (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True)
    pip = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                          str(source)], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stdout + pip.stderr
    return venv / "bin"


def test_the_pip_installed_command_extracts_a_skeleton(installed, tmp_path):
    scan = tmp_path / "tube.ply"
    write_ply(scan, make_sample("tube", "clean", 3000).points)
    run = subprocess.run([str(installed / "slice-rig"), "skeleton", str(scan), str(tmp_path / "tube.json")],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    skeleton = json.loads((tmp_path / "tube.json").read_text())
    assert len(skeleton["nodes"]) >= 2 and skeleton["edges"]
    usage = subprocess.run([str(installed / "slice-rig"), "--help"], capture_output=True, text=True)
    assert usage.stdout.startswith("usage: slice-rig "), usage.stdout


def test_the_installed_package_needs_numpy_only(installed):
    probe = ("import sys, slice_rig, slice_rig.core.skeleton, slice_rig.pipeline.batch; "
             "import importlib.util as u; "
             "print(u.find_spec('bpy') is None, 'bpy' in sys.modules, slice_rig.__file__)")
    run = subprocess.run([str(installed / "python"), "-c", probe], capture_output=True, text=True, cwd="/")
    assert run.returncode == 0, run.stderr
    no_bpy, imported, where = run.stdout.split()
    assert no_bpy == "True" and imported == "False"
    assert "site-packages" in where, "the installed copy, not the checkout"
