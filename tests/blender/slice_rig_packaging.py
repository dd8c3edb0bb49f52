# SPDX-License-Identifier: GPL-3.0-or-later
"""Helpers for the packaging tests: Blender's extension CLI, a fresh Blender user
directory in a subprocess, and what the add-on leaves registered in bpy.

Named ``slice_rig_packaging`` (not ``packaging``) so that it never shadows the PyPI
``packaging`` distribution that pytest itself imports.

Reuse from other tests (tests/blender/conftest.py puts this folder on sys.path)::

    from slice_rig_packaging import run_in_installed_blender

    out = run_in_installed_blender(zip_path, '''
    bpy.ops.mesh.primitive_cube_add()
    result["op"] = sorted(bpy.ops.object.slice_rig_auto())
    ''')
    assert out["result"]["op"] == ["FINISHED"]

or simply use the ``installed_blender`` fixture, which has the session's zip bound.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
EXTENSION_ID = "slice_rig"
# The repository Blender creates by default for locally installed extensions.
USER_REPO = "user_default"
INSTALLED_MODULE = f"bl_ext.{USER_REPO}.{EXTENSION_ID}"

# Marks the one stdout line of the subprocess that carries its JSON result
# (Blender itself prints to stdout too, e.g. 'STATUS Installed "slice_rig"').
RESULT_MARKER = "SLICE_RIG_JSON: "

# Every Blender variable that moves a part of the user directory; all of them are
# honoured by bpy 4.5 and 5.3. The specific ones win over BLENDER_USER_RESOURCES,
# so a developer's own settings are dropped and all of them are set explicitly.
_USER_DIR_VARS = {
    "BLENDER_USER_CONFIG": "config",
    "BLENDER_USER_SCRIPTS": "scripts",
    "BLENDER_USER_EXTENSIONS": "extensions",
    "BLENDER_USER_DATAFILES": "datafiles",
}


# -----------------------------------------------------------------------------
# Blender's extension command line (blender_ext.py), run with this interpreter.


_CLI_IN_SCRIPTS = Path("addons_core", "bl_pkg", "cli", "blender_ext.py")


def blender_scripts_dir() -> Path:
    """``<site-packages>/bpy/<major>.<minor>/scripts`` of the running interpreter's bpy.

    Note: once imported, ``bpy.__file__`` is ``.../bpy/<ver>/scripts/modules/bpy/__init__.py``
    (Blender's Python-side package replaces the compiled module in sys.modules), so
    ``dirname(bpy.__file__)`` alone is not the wheel folder; the import spec's origin
    (``.../site-packages/bpy/__init__.so``) still is.
    """
    import importlib.util

    import bpy

    series = "%d.%d" % tuple(bpy.app.version[:2])
    candidates = [Path(bpy.utils.system_resource("SCRIPTS") or "")]
    spec = importlib.util.find_spec("bpy")
    if spec is not None and spec.origin:
        candidates.append(Path(spec.origin).parent / series / "scripts")
    candidates.append(Path(os.path.dirname(bpy.__file__)) / series / "scripts")
    for cand in candidates:
        if (cand / _CLI_IN_SCRIPTS).is_file():
            return cand
    raise FileNotFoundError(
        "Blender's extension CLI (scripts/%s) not found in any of: %s"
        % (_CLI_IN_SCRIPTS.as_posix(), ", ".join(map(str, candidates)))
    )


def blender_ext_cli() -> Path:
    return blender_scripts_dir() / _CLI_IN_SCRIPTS


def valid_tags_file() -> Path:
    """The tag list ``blender --command extension validate/build`` checks against.

    The bare CLI checks no tags unless ``--valid-tags`` is given; Blender's own
    ``--command extension`` passes this file, so the tests do the same.
    """
    return blender_scripts_dir() / "modules" / "_bpy_internal" / "extensions" / "tags.py"


def run_blender_ext(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(blender_ext_cli()), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=tempfile.gettempdir(),
    )


def validate(path: Path | str) -> subprocess.CompletedProcess:
    """``blender_ext.py validate`` of a source directory or a built zip."""
    return run_blender_ext("validate", "--valid-tags", str(valid_tags_file()), str(path))


@dataclass
class BuildResult:
    source_dir: Path
    zip_path: Path
    returncode: int
    output: str

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and self.zip_path.is_file()

    def names(self) -> list[str]:
        with zipfile.ZipFile(self.zip_path) as zf:
            return zf.namelist()


def build(source_dir: Path | str, output_filepath: Path | str) -> BuildResult:
    """``blender_ext.py build --source-dir SRC --output-filepath OUT`` (tags checked too)."""
    source_dir, output_filepath = Path(source_dir), Path(output_filepath)
    output_filepath.parent.mkdir(parents=True, exist_ok=True)
    proc = run_blender_ext(
        "build",
        "--source-dir", str(source_dir),
        "--output-filepath", str(output_filepath),
        "--valid-tags", str(valid_tags_file()),
    )
    return BuildResult(source_dir, output_filepath, proc.returncode, proc.stdout + proc.stderr)


# Top-level folders that are the project's, not the extension's.
FORBIDDEN_TOP_LEVEL = ("tests", "benchmarks", "tools", "docs", "out", ".ci", ".venv", ".git", ".github")
# the command line's modules, which the pip package ships and the add-on never imports
COMMAND_LINE_ONLY = ("__main__.py", "pipeline/", "core/pointio.py", "core/samples.py")


def forbidden_zip_entries(names: list[str]) -> list[str]:
    """Entries of an extension zip that must not ship, each with the reason."""
    bad = []
    for name in names:
        parts = [p for p in name.split("/") if p]
        if not parts:
            continue
        if parts[0] in FORBIDDEN_TOP_LEVEL:
            bad.append(f"{name} (project folder {parts[0]}/)")
        elif any(name == c or (c.endswith("/") and name.startswith(c)) for c in COMMAND_LINE_ONLY):
            bad.append(f"{name} (the command line's, not the add-on's)")
        elif "__pycache__" in parts or name.endswith((".pyc", ".pyo")):
            bad.append(f"{name} (compiled Python)")
        elif any(p.startswith(".") for p in parts):
            bad.append(f"{name} (hidden file or folder)")
        elif name.endswith(".zip"):
            bad.append(f"{name} (a built package inside the package)")
    return bad


# -----------------------------------------------------------------------------
# Install + enable in a fresh Blender user directory, in a separate process.

_SUBPROCESS_TEMPLATE = '''\
# Generated by tests/blender/slice_rig_packaging.py: install {zip_name!r} into a fresh
# Blender user directory, enable it, then run the caller's code.
import importlib.util, json, os, sys, traceback

def _die(exc_type, exc, tb):
    # bpy 4.5 deadlocks at interpreter exit while Python classes are registered (an
    # enabled add-on's operators and panels), so never exit the normal way.
    traceback.print_exception(exc_type, exc, tb)
    sys.stdout.flush(); sys.stderr.flush()
    os._exit(1)

sys.excepthook = _die

REPO_ROOT = os.path.realpath({repo_root!r})
USER_DIR = os.path.realpath({user_dir!r})
ZIP_PATH = {zip_path!r}
MODULE = {module!r}
MARKER = {marker!r}

def _points_at_checkout(entry):
    # the repository itself, or a folder holding a `slice_rig` entry (.venv/path); the
    # venv's own site-packages may live inside the checkout (.venv/) and must stay
    real = os.path.realpath(entry or os.getcwd())
    return real == REPO_ROOT or os.path.exists(os.path.join(real, {ext_id!r}))

# `python -I` already drops PYTHONPATH and the script's folder; the venv's .pth
# (.venv/path, holding the slice_rig -> checkout symlink) is removed here, so only
# the installed copy can run.
sys.path[:] = [p for p in sys.path if not _points_at_checkout(p)]
assert importlib.util.find_spec({ext_id!r}) is None, "the source tree is still importable"

import bpy
import addon_utils

# Same start as the in-process tests: factory settings, empty scene. (Before the
# install: reading factory settings afterwards would disable the add-on again.)
bpy.ops.wm.read_factory_settings(use_empty=True)
_ret = bpy.ops.extensions.package_install_files(
    filepath=ZIP_PATH, repo={repo!r}, enable_on_install=True,
)
assert _ret == {{"FINISHED"}}, "package_install_files returned %r" % (_ret,)

module = sys.modules[MODULE]
_file = os.path.realpath(module.__file__)
install = {{
    "blender_version": bpy.app.version_string,
    "module": MODULE,
    "module_file": _file,
    "from_user_dir": _file.startswith(USER_DIR + os.sep),
    "from_checkout": _file.startswith(REPO_ROOT + os.sep),
    "extensions_dir": bpy.utils.user_resource("EXTENSIONS"),
    "in_preferences": MODULE in bpy.context.preferences.addons,
    "addon_utils_check": list(addon_utils.check(MODULE)),
    "source_importable": importlib.util.find_spec({ext_id!r}) is not None,
}}
assert install["from_user_dir"], install
assert install["in_preferences"] and all(install["addon_utils_check"]), install

# The caller's code: sees bpy, addon_utils, module (the installed package) and
# fills `result` (a dict, returned to the test as JSON).
result = {{}}

# ---- body ----
{body}
# ---- end of body ----

print(MARKER + json.dumps({{"install": install, "result": result}}, default=repr), flush=True)
sys.stderr.flush()
os._exit(0)  # see _die
'''


class InstalledBlenderError(AssertionError):
    pass


def subprocess_env(user_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER_")}
    env["BLENDER_USER_RESOURCES"] = str(user_dir)
    for var, sub in _USER_DIR_VARS.items():
        env[var] = str(user_dir / sub)
    # Blender also writes ~/.cache/thumbnails; keep that out of the real home.
    env["XDG_CACHE_HOME"] = str(user_dir / "cache")
    return env


def run_in_installed_blender(
    zip_path: Path | str,
    script_body: str = "",
    *,
    workdir: Path | str | None = None,
    timeout: float = 120,
) -> dict:
    """Install ``zip_path`` into a fresh Blender user directory, enable it and run
    ``script_body``, all in a new ``python -I`` process that imports bpy and starts
    from factory settings with an empty scene.

    ``script_body`` runs at module level after install + enable, with ``bpy``,
    ``addon_utils``, ``module`` (the installed ``bl_ext.user_default.slice_rig``)
    and ``result`` (a dict to fill) in scope. Returns
    ``{"install": {...facts about the installed copy...}, "result": result}``.
    Raises InstalledBlenderError, with the process's output, when it fails.

    The process leaves through ``os._exit`` (see the bpy 4.5 exit deadlock in
    unregister_leftovers), so the body must not call ``sys.exit()``; an exception
    exits with status 1 and its traceback. With ``workdir`` (the fixture passes the
    test's tmp_path) the generated script and the user directory stay there to debug.
    """
    zip_path = Path(zip_path).resolve()
    own_tmp = None
    if workdir is None:
        own_tmp = tempfile.TemporaryDirectory(prefix="slice_rig_install_")
        workdir = own_tmp.name
    workdir = Path(workdir)
    try:
        user_dir = workdir / "blender_user"
        user_dir.mkdir(parents=True, exist_ok=True)
        script = workdir / "run_installed.py"
        script.write_text(
            _SUBPROCESS_TEMPLATE.format(
                zip_name=zip_path.name,
                repo_root=str(REPO_ROOT),
                user_dir=str(user_dir),
                zip_path=str(zip_path),
                module=INSTALLED_MODULE,
                ext_id=EXTENSION_ID,
                repo=USER_REPO,
                marker=RESULT_MARKER,
                body=textwrap.dedent(script_body).strip() or "pass",
            ),
            encoding="utf-8",
        )
        proc = subprocess.run(
            [sys.executable, "-I", str(script)],
            cwd=workdir,
            env=subprocess_env(user_dir),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(RESULT_MARKER)]
        if proc.returncode != 0 or not lines:
            raise InstalledBlenderError(
                f"installed-Blender subprocess failed (exit {proc.returncode}), script {script}\n"
                f"--- stdout ---\n{proc.stdout}\n--- stderr ---\n{proc.stderr}"
            )
        return json.loads(lines[-1][len(RESULT_MARKER):])
    finally:
        if own_tmp is not None:
            own_tmp.cleanup()


# -----------------------------------------------------------------------------
# What an add-on leaves in the running bpy session.


def registered_footprint(package: str = EXTENSION_ID) -> list[str]:
    """Everything in the running bpy session that belongs to ``package``: bpy.types
    entries, still-registered classes of its modules, operators, RNA properties,
    menu/panel draw functions and add-on keymap items. Empty once unregistered.

    Name-based checks look for "slice_rig" (any case); class, draw-function and
    keymap checks go by the module the Python object comes from.
    """
    import bpy

    needle = package.lower()
    in_package = lambda modname: modname == package or modname.startswith(package + ".")  # noqa: E731
    found: set[str] = set()

    for name in dir(bpy.types):
        if needle in name.lower():
            found.add(f"bpy.types.{name}")
        cls = getattr(bpy.types, name, None)
        rna = getattr(cls, "bl_rna", None)
        if rna is not None:
            for prop in rna.properties.keys():
                if needle in prop.lower():
                    found.add(f"bpy.types.{name}.{prop} (property)")
        draw = getattr(cls, "draw", None)
        for fn in getattr(draw, "_draw_funcs", None) or ():
            if in_package(getattr(fn, "__module__", "") or ""):
                found.add(f"bpy.types.{name} draw function {fn.__module__}.{fn.__qualname__}")

    for modname, mod in list(sys.modules.items()):
        if mod is None or not in_package(modname):
            continue
        for obj in list(vars(mod).values()):
            if (
                isinstance(obj, type)
                and issubclass(obj, bpy.types.bpy_struct)
                and obj.__module__ == modname
                and getattr(obj, "is_registered", False)
            ):
                found.add(f"registered class {modname}.{obj.__qualname__}")

    for sub in dir(bpy.ops):
        if sub.startswith("_"):
            continue
        for op in dir(getattr(bpy.ops, sub)):
            if needle in op.lower() or needle in sub.lower():
                found.add(f"bpy.ops.{sub}.{op}")

    keyconfigs = bpy.context.window_manager.keyconfigs if bpy.context.window_manager else None
    addon_kc = keyconfigs.addon if keyconfigs else None
    if addon_kc is not None:
        for km in addon_kc.keymaps:
            for kmi in km.keymap_items:
                if needle in kmi.idname.lower():
                    found.add(f"keymap {km.name}: {kmi.idname}")

    return sorted(found)


def _package_classes(package: str):
    import bpy

    seen = set()
    for modname, mod in list(sys.modules.items()):
        if mod is None or not (modname == package or modname.startswith(package + ".")):
            continue
        for obj in list(vars(mod).values()):
            if (
                isinstance(obj, type)
                and obj not in seen
                and issubclass(obj, bpy.types.bpy_struct)
                and obj.__module__ == modname
            ):
                seen.add(obj)
                yield obj


def unregister_leftovers(package: str = EXTENSION_ID) -> list[str]:
    """Undo what ``package`` left registered (menu draw functions, classes), so that
    one leaking test does not spill into the next ones -- and because bpy 4.5 hangs
    forever at interpreter exit (a deadlock in a static destructor) while any
    Python-defined class is still registered; bpy 5.3 exits fine.
    Returns what it removed."""
    import bpy

    in_package = lambda modname: modname == package or modname.startswith(package + ".")  # noqa: E731
    removed = []
    for name in dir(bpy.types):
        cls = getattr(bpy.types, name, None)
        draw = getattr(cls, "draw", None)
        for fn in list(getattr(draw, "_draw_funcs", None) or ()):
            if in_package(getattr(fn, "__module__", "") or "") and hasattr(cls, "remove"):
                cls.remove(fn)
                removed.append(f"draw function {fn.__module__}.{fn.__qualname__} from {name}")
    pending = [c for c in _package_classes(package) if getattr(c, "is_registered", False)]
    # A class still used by another (a PropertyGroup under a PointerProperty) refuses
    # to go first: retry until nothing moves.
    while pending:
        failed = []
        for cls in pending:
            try:
                bpy.utils.unregister_class(cls)
                removed.append(f"class {cls.__module__}.{cls.__qualname__}")
            except Exception:
                failed.append(cls)
        if len(failed) == len(pending):
            removed.extend(f"(could not unregister {c.__module__}.{c.__qualname__})" for c in failed)
            break
        pending = failed
    return removed
