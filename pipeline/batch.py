# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless batch: rig many scans, one after the other or in parallel worker processes.

    python -m slice_rig rig INPUT... --out DIR [--jobs N]

INPUT are scan files or folders (a folder stands for every .ply .obj .stl .glb .gltf .off
.xyz inside it, sorted by name). Each scan is rigged in an empty factory scene with the
add-on registered (Auto Rig, as in the demo, without the animation) and written as
DIR/<stem>.blend, DIR/<stem>.glb and DIR/<stem>.json (the skeleton: nodes, edges, radius).
One line per file on stdout as it finishes (`[2/4] wolf.obj: 24 bones, 3257 points, 5.1 s`
or `FAILED wolf.obj: reason`); whatever Blender prints meanwhile goes to stderr.

--jobs N (default: the number of CPUs) rigs N files at once in worker processes started
with 'spawn', each importing bpy afresh; --jobs 1 (or a single file) rigs in this
process. Exit status 0 when every file was rigged, 1 when any failed.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from ..core.errors import SliceRigError

SCAN_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf", ".off", ".xyz")


@dataclass
class Result:
    """What rigging one file came to (picklable: it comes back from a worker)."""

    path: str
    bones: int = 0
    points: int = 0
    seconds: float = 0.0
    error: str | None = None

    def line(self, done: int, total: int) -> str:
        name = Path(self.path).name
        if self.error is not None:
            return f"FAILED {name}: {self.error}"
        return f"[{done}/{total}] {name}: {self.bones} bones, {self.points} points, {self.seconds:.1f} s"


def collect(inputs) -> list[Path]:
    """The scan files named by `inputs` (files as given, folders expanded), in order,
    each once. A missing path is kept: it fails as that file, the others still run."""
    files: list[Path] = []
    for item in map(Path, inputs):
        if item.is_dir():
            found = sorted(p for p in item.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES)
            if not found:
                raise SliceRigError(f"No scan files ({' '.join(SCAN_SUFFIXES)}) in the folder {item}")
            files.extend(found)
        else:
            files.append(item)
    seen, unique = set(), []
    for p in files:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def _reason(ex: BaseException) -> str:
    text = " ".join(str(ex).split()) or type(ex).__name__
    if text.startswith("Error: "):  # an operator's ERROR report, as bpy raises it
        text = text[len("Error: "):]
    return text if len(text) <= 300 else text[:297] + "..."


@contextmanager
def _stdout_to_stderr():
    """Send file descriptor 1 (Blender's C code prints there too) to stderr for a while,
    so that stdout carries the progress lines only."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def rig_file(path: str, out: str) -> Result:
    """Rig one scan in an empty factory scene and write <stem>.blend/.glb/.json to `out`.
    Never raises for a bad scan: the reason is in Result.error."""
    import bpy

    from ..core.pointio import write_skeleton_json
    from .demo import addon_session, auto_rig, export_glb, load_scan, save_blend

    start = time.perf_counter()
    result = Result(path)
    stem = Path(path).stem
    out_dir = Path(out)
    try:
        with _stdout_to_stderr(), addon_session(bpy):
            from ..operators import blender_io

            obj = load_scan(bpy, path, 0)
            arm = auto_rig(bpy, obj)
            result.bones, result.points = len(arm.data.bones), len(obj.data.vertices)
            write_skeleton_json(out_dir / f"{stem}.json", blender_io.load_skeleton(obj))
            export_glb(bpy, obj, arm, out_dir / f"{stem}.glb")  # before the .blend, as in the demo
            save_blend(bpy, out_dir / f"{stem}.blend")
    except Exception as ex:  # noqa: BLE001 - one bad file must not stop the batch
        result.error = _reason(ex)
    result.seconds = time.perf_counter() - start
    return result


def _duplicate_stems(files: list[Path]) -> dict[Path, str]:
    """Files whose outputs would overwrite an earlier file's: they fail with this reason."""
    first: dict[str, Path] = {}
    clash = {}
    for p in files:
        if p.stem in first:
            clash[p] = f"same output name '{p.stem}' as {first[p.stem]}"
        else:
            first[p.stem] = p
    return clash


def run(inputs, out, jobs: int | None = None, echo=print) -> int:
    """Rig every scan of `inputs` into the folder `out`; 0 if all were rigged, else 1."""
    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    if jobs < 1:
        raise SliceRigError("--jobs needs a number >= 1")
    files = collect(inputs)
    out_dir = Path(out).resolve()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as ex:
        raise SliceRigError(f"Cannot create the output folder {out_dir}: {ex.strerror or ex}") from None

    total, done, failed = len(files), 0, 0

    def report(result: Result) -> None:
        nonlocal done, failed
        done += 1
        failed += result.error is not None
        echo(result.line(done, total), flush=True)

    clash = _duplicate_stems(files)
    todo = [p for p in files if p not in clash]
    for p, why in clash.items():
        report(Result(str(p), error=why))

    workers = min(jobs, len(todo))
    if workers <= 1:
        for p in todo:
            report(rig_file(str(p), str(out_dir)))
    else:
        # 'spawn': each worker is a new interpreter that imports bpy itself (bpy is not
        # fork-safe). rig_file unregisters the add-on before it returns, so a worker
        # holds no registered class when it exits (bpy 4.5 would hang there).
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(rig_file, str(p), str(out_dir)): p for p in todo}
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as ex:  # noqa: BLE001 - a worker died (crash, out of memory)
                    result = Result(str(futures[future]), error=f"worker process failed: {_reason(ex)}")
                report(result)
    return 1 if failed else 0
