# SPDX-License-Identifier: GPL-3.0-or-later
"""Tests that need Blender's Python module (bpy 4.5 / 5.3).

- The whole folder is skipped when ``bpy`` cannot be imported.
- This process gets its own empty Blender user directory (unless BLENDER_USER_RESOURCES
  is already set), so a developer's preferences and add-ons never leak into the tests;
  it must be set before bpy is first imported, hence at the top of this file.
- Every test starts from an empty factory scene.
- ``extension_build`` / ``extension_zip``: the extension zip, built once per session.
- ``installed_blender``: run code in a separate Blender process that has that zip
  installed and enabled in a fresh user directory (see slice_rig_packaging).
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import sys
import tempfile

import pytest

if "bpy" not in sys.modules and not os.environ.get("BLENDER_USER_RESOURCES"):
    _session_user_dir = tempfile.mkdtemp(prefix="slice_rig_bpy_user_")
    atexit.register(shutil.rmtree, _session_user_dir, ignore_errors=True)
    os.environ["BLENDER_USER_RESOURCES"] = _session_user_dir

try:
    import bpy
except ImportError as ex:
    bpy = None
    _NO_BPY = (
        f"tests/blender needs Blender's Python module: `import bpy` failed ({ex}). "
        "Run them with bpy 4.5 (Python 3.11) or bpy 5.3 (Python 3.13), e.g. `bash tools/test.sh`."
    )

if bpy is None:
    # Not a module-level pytest.skip() here: that crashes pytest when this folder is
    # named on the command line (`pytest tests/blender`), as the conftest then loads
    # before collection. Instead every test module of the folder is reported skipped.

    class _SkippedWithoutBpy(pytest.Module):
        def collect(self):
            pytest.skip(_NO_BPY)

    def pytest_pycollect_makemodule(module_path, parent):
        return _SkippedWithoutBpy.from_parent(parent, path=module_path)

# The helper module lives next to this file; make it importable whatever pytest's
# import mode (prepend adds this folder by itself, importlib does not).
_here = os.path.dirname(os.path.abspath(__file__))
if _here not in sys.path:
    sys.path.insert(0, _here)

import slice_rig_packaging  # noqa: E402


@pytest.fixture(autouse=True)
def factory_empty_scene():
    """Each test starts from Blender's factory settings with an empty scene; whatever
    of slice_rig a test left registered is unregistered after it."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield
    slice_rig_packaging.unregister_leftovers()


@pytest.fixture
def addon():
    """The add-on registered in this process for the test (bpy.ops.object.slice_rig_*)."""
    import slice_rig

    slice_rig.register()
    yield
    slice_rig.unregister()


def pytest_sessionfinish(session, exitstatus):
    # bpy 4.5 deadlocks at interpreter exit while a Python class is still registered
    # (e.g. one registered at import time): clean up so a leak fails, never hangs.
    if bpy is not None:
        slice_rig_packaging.unregister_leftovers()


@pytest.fixture(scope="session")
def extension_build(tmp_path_factory) -> slice_rig_packaging.BuildResult:
    """The repository built once per session with Blender's `blender_ext.py build`
    (the result, successful or not: test_package checks it)."""
    out = tmp_path_factory.mktemp("extension_build") / f"{slice_rig_packaging.EXTENSION_ID}.zip"
    return slice_rig_packaging.build(slice_rig_packaging.REPO_ROOT, out)


@pytest.fixture(scope="session")
def extension_zip(extension_build) -> str:
    """Path of the session's built extension zip."""
    if not extension_build.ok:
        pytest.fail(
            f"building the extension failed (exit {extension_build.returncode}):\n{extension_build.output}",
            pytrace=False,
        )
    return str(extension_build.zip_path)


@pytest.fixture
def installed_blender(extension_zip, tmp_path):
    """``installed_blender(script_body) -> dict``: run_in_installed_blender with the
    session's zip, in this test's tmp_path."""
    return functools.partial(slice_rig_packaging.run_in_installed_blender, extension_zip, workdir=tmp_path)
