# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension as Blender sees it: manifest, built zip, install into a fresh user
directory, and a clean register/unregister cycle."""

from __future__ import annotations

import importlib
import os
import sys
import types
from pathlib import Path

import bpy
import pytest

from slice_rig_packaging import (
    EXTENSION_ID,
    INSTALLED_MODULE,
    REPO_ROOT,
    forbidden_zip_entries,
    registered_footprint,
    validate,
)

REQUIRED_FILES = ("blender_manifest.toml", "__init__.py")
REQUIRED_FOLDERS = ("core/", "operators/", "panels/")


def test_manifest_validates_with_blender_ext():
    proc = validate(REPO_ROOT)
    assert proc.returncode == 0, f"blender_ext.py validate {REPO_ROOT} failed:\n{proc.stdout}{proc.stderr}"


def test_build_zip_ships_the_extension_only(extension_build):
    assert extension_build.ok, (
        f"blender_ext.py build failed (exit {extension_build.returncode}):\n{extension_build.output}"
    )
    names = extension_build.names()
    for required in REQUIRED_FILES:
        assert required in names, f"{required} missing from the zip: {names}"
    for folder in REQUIRED_FOLDERS:
        assert any(n.startswith(folder) for n in names), f"{folder} missing from the zip: {names}"
    bad = forbidden_zip_entries(names)
    assert not bad, "the zip ships files that are not the extension's:\n  " + "\n  ".join(bad)

    proc = validate(extension_build.zip_path)
    assert proc.returncode == 0, f"blender_ext.py validate of the zip failed:\n{proc.stdout}{proc.stderr}"


def test_zip_installs_and_enables_in_fresh_user_dir(installed_blender, tmp_path):
    out = installed_blender(
        """
        result["version"] = getattr(module, "__version__", None)
        result["installed_files"] = sorted(
            os.path.relpath(os.path.join(d, f), os.path.dirname(module.__file__))
            for d, _, files in os.walk(os.path.dirname(module.__file__))
            for f in files
            if "__pycache__" not in d
        )
        # Later, the one-click operator on a sample, e.g.:
        #   result["auto"] = sorted(bpy.ops.object.slice_rig_auto())
        bpy.ops.preferences.addon_disable(module=MODULE)
        result["enabled_after_disable"] = MODULE in bpy.context.preferences.addons
        """
    )
    install = out["install"]
    user_dir = (tmp_path / "blender_user").resolve()
    expected_init = user_dir / "extensions" / "user_default" / EXTENSION_ID / "__init__.py"
    assert Path(install["module_file"]) == expected_init, install
    assert install["from_user_dir"] and not install["from_checkout"], install
    assert not install["source_importable"], "the checkout was importable in the install subprocess"
    assert install["in_preferences"], install
    assert install["addon_utils_check"] == [True, True], install
    assert install["blender_version"] == bpy.app.version_string
    assert "blender_manifest.toml" in out["result"]["installed_files"]
    assert out["result"]["enabled_after_disable"] is False
    # The install ran elsewhere: this process's bpy session knows nothing of it.
    assert INSTALLED_MODULE not in sys.modules
    assert INSTALLED_MODULE not in bpy.context.preferences.addons


def _import_checkout():
    try:
        pkg = importlib.import_module(EXTENSION_ID)
    except ImportError as ex:
        pytest.fail(
            f"`import {EXTENSION_ID}` failed ({ex}): a directory on sys.path must hold a "
            f"'{EXTENSION_ID}' symlink to the repository (tools/env.sh adds .venv/path via a .pth)",
            pytrace=False,
        )
    assert os.path.realpath(pkg.__file__) == str(REPO_ROOT / "__init__.py"), (
        f"`import {EXTENSION_ID}` gave {pkg.__file__}, not this checkout"
    )
    return pkg


def test_register_unregister_register_leaves_nothing_behind():
    pkg = _import_checkout()
    before = registered_footprint(EXTENSION_ID)
    assert before == [], f"already registered before the test: {before}"
    try:
        pkg.register()
        first = registered_footprint(EXTENSION_ID)

        pkg.unregister()
        left = registered_footprint(EXTENSION_ID)
        assert left == [], f"still registered after unregister(): {left}"

        pkg.register()
        second = registered_footprint(EXTENSION_ID)
        assert second == first, "a second register() registered something else than the first"
    finally:
        try:
            pkg.unregister()
        except Exception:
            pass
    assert registered_footprint(EXTENSION_ID) == []


def test_footprint_sees_what_an_addon_registers():
    """registered_footprint() must notice classes, properties and menu entries, or the
    test above would pass vacuously."""
    modname = f"{EXTENSION_ID}._footprint_probe"
    probe = types.ModuleType(modname)
    probe.bpy = bpy  # the annotations are strings (__future__), resolved in this module
    sys.modules[modname] = probe

    class SliceRigProbeSettings(bpy.types.PropertyGroup):
        value: bpy.props.IntProperty()

    class OBJECT_OT_slice_rig_probe(bpy.types.Operator):
        bl_idname = "object.slice_rig_probe"
        bl_label = "Slice Rig probe"

        def execute(self, context):
            return {"FINISHED"}

    def menu_entry(self, context):
        pass

    for obj in (SliceRigProbeSettings, OBJECT_OT_slice_rig_probe, menu_entry):
        obj.__module__ = modname
        obj.__qualname__ = obj.__name__  # as if defined at the probe module's top level
        setattr(probe, obj.__name__, obj)
    try:
        bpy.utils.register_class(SliceRigProbeSettings)
        bpy.utils.register_class(OBJECT_OT_slice_rig_probe)
        bpy.types.Scene.slice_rig_probe = bpy.props.PointerProperty(type=SliceRigProbeSettings)
        bpy.types.VIEW3D_MT_object.append(menu_entry)
        seen = "\n".join(registered_footprint(EXTENSION_ID))
        for expected in (
            "bpy.types.OBJECT_OT_slice_rig_probe",
            f"registered class {modname}.SliceRigProbeSettings",
            "bpy.types.Scene.slice_rig_probe (property)",
            f"bpy.types.VIEW3D_MT_object draw function {modname}",
            "bpy.ops.object.slice_rig_probe",
        ):
            assert expected in seen, f"{expected!r} not in footprint:\n{seen}"
    finally:
        bpy.types.VIEW3D_MT_object.remove(menu_entry)
        if hasattr(bpy.types.Scene, "slice_rig_probe"):
            del bpy.types.Scene.slice_rig_probe
        for cls in (OBJECT_OT_slice_rig_probe, SliceRigProbeSettings):
            if cls.is_registered:
                bpy.utils.unregister_class(cls)
        del sys.modules[modname]
    assert registered_footprint(EXTENSION_ID) == []
