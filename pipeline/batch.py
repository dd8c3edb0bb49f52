# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless batch: rig many scans, each in a worker process, one or several at a time.

    python -m slice_rig rig INPUT... --out DIR [--jobs N] [--animate] [--formats LIST] [--allow-external]   (the bpy module)
    slice-rig rig INPUT... --out DIR --blender PATH [...]   (workers in a Blender binary)

INPUT are scan files or folders (a folder stands for every .ply .obj .stl .glb .gltf .off
.xyz inside it, sorted by name). Each scan is rigged in an empty factory scene with the
add-on registered (Rig Selected through bpy.ops, as in the demo) and written as
DIR/<stem>.blend, DIR/<stem>.glb, DIR/<stem>.abc (Alembic cache of the posed mesh) and
DIR/<stem>.json (the skeleton: nodes, edges, radius); `--formats` picks among blend, glb,
fbx (for Unity and Unreal) and abc, the .json is always written. A point scan (no faces) gets a skin
surface, a closed mesh over its points bound to the same bones, which the .glb and .abc
carry (engines and web viewers skin triangles, not points); --points-only exports the
points instead (the .glb as a small triangle per point). With --animate each rig also
gets the demo's 24-frame cycle (legs trot, tail wags), which the .glb, the .abc and the
.blend carry. One line per file on stdout as it finishes (`[2/4] wolf.obj: 24 bones, 3257
points, 5.1 s` or `FAILED wolf.obj: reason`); whatever Blender prints goes to stderr.

Every file is rigged in a worker process (a new interpreter: the bpy module's Python, or
with --blender the Blender binary at PATH, which finds this package through the folder it
was imported from), so one file's crash, even a segfault in Blender, fails that file
only; --jobs N (default: the number of CPUs) runs N workers at once.

What is written is always whole: a worker writes a file's outputs into a hidden folder
in DIR, and only when all of them exist are they moved into place (a failing file's old
outputs from an earlier run are removed, so DIR never mixes runs). Before any work:
options are checked, DIR must not be a folder the scans are in (the outputs would
overwrite them), and each scan is read by Slice Rig's own reader before Blender's
importer sees it (a damaged header, NaN coordinates, a pipe, and files the scan names
outside its folder, unless --allow-external, are refused by name). Ctrl-C or SIGTERM
stops the whole batch at once: the workers are killed, nothing half-written is left,
exit status 130. Exit status 0 when every file was rigged, 1 when any failed, 2 for bad
options.
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from types import SimpleNamespace

from ..core.errors import SliceRigError

SCAN_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf", ".off", ".xyz")


@dataclass
class Result:
    """What rigging one file came to (a worker sends it back as JSON)."""

    path: str
    bones: int = 0
    points: int = 0
    seconds: float = 0.0
    error: str | None = None
    note: str = ""  # e.g. which of the file's axes became up

    def line(self, done: int, total: int) -> str:
        name = Path(self.path).name
        if self.error is not None:
            return f"FAILED {name}: {self.error}"
        return (f"[{done}/{total}] {name}: {self.bones} bones, {self.points} points, {self.seconds:.1f} s"
                + (f"; {self.note}" if self.note else ""))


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


FORMATS = ("blend", "glb", "fbx", "abc")  # what `--formats` may name
DEFAULT_FORMATS = ("blend", "glb", "abc")


def outputs(formats) -> tuple[str, ...]:
    """One file's set of outputs (suffixes), in the order it is moved into place: the
    skeleton .json always, then the asked formats, the .blend last."""
    return (".json", *(f".{f}" for f in FORMATS if f in formats and f != "blend"),
            *((".blend",) if "blend" in formats else ()))


def parse_formats(text: str) -> tuple[str, ...]:
    """`--formats blend,glb,fbx,abc` as a tuple, or SliceRigError naming what is wrong."""
    asked = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    unknown = [f for f in asked if f not in FORMATS]
    if unknown or not asked:
        raise SliceRigError(f"--formats takes a comma-separated list of {', '.join(FORMATS)}; "
                            f"got {text!r}")
    return asked


def rig_file(path: str, out: str, animate: bool = False, external: bool = False, up: str = "auto",
             points_only: bool = False, formats=DEFAULT_FORMATS, controls: str = "none") -> Result:
    """Rig one scan in an empty factory scene (its `up` axis turned to Blender's +Z) and
    write <stem>.json (the skeleton in the file's own frame, as `skeleton` writes it) and
    the `formats` (.glb, .fbx, .abc, .blend) to the folder `out`. Never raises for a bad
    scan: the reason is in Result.error."""
    import bpy

    from ..core.pointio import write_skeleton_json
    from .demo import addon_session, animate as walk_cycle, export_abc, export_fbx, export_glb, rig_scan, save_blend

    start = time.perf_counter()
    result = Result(path)
    stem = Path(path).stem
    out_dir = Path(out)
    try:
        with _stdout_to_stderr(), addon_session(bpy):
            from ..operators import blender_io

            obj, arm, rotation, result.note = rig_scan(bpy, path, 0, external=external, up=up, skin=not points_only,
                                                       controls=controls)
            if animate:
                walk_cycle(bpy, obj, arm)
            result.bones, result.points = len(arm.data.bones), len(obj.data.vertices)
            stored = blender_io.load_skeleton(obj)  # scene = R @ file, so file = scene @ R (rows)
            graph = SimpleNamespace(nodes=stored.nodes @ rotation, edges=stored.edges, radius=stored.radius)
            del stored  # its slice tables (one group per point, the groups' lists) stay out of the exports' peak
            write_skeleton_json(out_dir / f"{stem}.json", graph)
            # the exports before the .blend, as in the demo
            if "glb" in formats:
                export_glb(bpy, obj, arm, out_dir / f"{stem}.glb")
            if "fbx" in formats:
                export_fbx(bpy, obj, arm, out_dir / f"{stem}.fbx")
            if "abc" in formats:
                export_abc(bpy, obj, out_dir / f"{stem}.abc")
            if "blend" in formats:
                save_blend(bpy, out_dir / f"{stem}.blend")
    except Exception as ex:  # noqa: BLE001 - one bad file must not stop the batch
        result.error = _reason(ex)
    result.seconds = time.perf_counter() - start
    return result


# ------------------------------------------------------------------------- worker processes

RESULT = "slice_rig-result "  # prefix of a worker's answer line (Blender prints on stdout too)


_PACKAGE = __name__.rsplit(".", 2)[0]  # this package's import name ("slice_rig")


def _worker_command(blender: str | None) -> tuple[list[str], dict]:
    """A worker's command line and environment. It imports this package from the folder
    this process imported it from: first on the bpy module's path, last on the Blender
    binary's (whose own numpy and bpy stay first)."""
    folder = str(Path(sys.modules[_PACKAGE].__file__).parent.parent)  # unresolved: a symlinked checkout stays
    serve = f"from {_PACKAGE}.pipeline.batch import _serve; sys.exit(_serve())"
    if blender is not None:
        return ([blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python-expr",
                 f"import sys; sys.path.append({folder!r}); {serve}"], dict(os.environ))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [folder, os.environ.get("PYTHONPATH")])))
    return [sys.executable, "-c", f"import sys; {serve}"], env


def check_blender(path: str) -> str:
    """The --blender binary, as an absolute path, once it answers `--version` as Blender
    4.2 or newer; SliceRigError naming what is wrong otherwise (before any work)."""
    found = shutil.which(path)
    if found is None:
        raise SliceRigError(f"--blender {path}: no such executable file. Give the path of the Blender "
                            "binary (4.2 or newer), e.g. /opt/blender-4.5/blender.")
    try:
        answer = subprocess.run([found, "--version"], capture_output=True, text=True, timeout=120,
                                stdin=subprocess.DEVNULL).stdout
    except (OSError, subprocess.TimeoutExpired) as ex:
        raise SliceRigError(f"--blender {path} did not run: {ex}") from None
    words = answer.split()
    try:
        version = tuple(int(v) for v in words[words.index("Blender") + 1].split(".")[:2])
    except (ValueError, IndexError):
        raise SliceRigError(f"--blender {path} is not Blender: `{path} --version` printed "
                            f"{answer.strip()[:80]!r}") from None
    if version < (4, 2):
        raise SliceRigError(f"--blender {path} is Blender {version[0]}.{version[1]}; Slice Rig needs 4.2 or newer")
    return str(Path(found).absolute())


def _serve() -> int:
    """A worker: one JSON task per stdin line ({"path", "out"} and the options of
    `rig_file`), one RESULT line back."""
    for line in sys.stdin:
        result = rig_file(**json.loads(line))
        sys.stdout.write(RESULT + json.dumps(asdict(result)) + "\n")
        sys.stdout.flush()
    return 0


class _Worker:
    """One worker process, started on first use; `rig()` returns None if it died. It runs
    in its own session, so a Ctrl-C in the terminal reaches the batch only, which then
    kills it (no worker reports a file as failed because the user interrupted)."""

    def __init__(self, lock: threading.Lock, stopping: threading.Event, blender: str | None):
        self.proc: subprocess.Popen | None = None
        self.blender = blender  # None: the bpy module's Python
        self.died: int | None = None  # exit status of the last process that ended
        self.lock, self.stopping = lock, stopping  # the batch's: no process starts once it stops

    def rig(self, task: dict) -> Result | None:
        with self.lock:
            if self.stopping.is_set():
                return None
            if self.proc is None:
                command, env = _worker_command(self.blender)
                self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                             text=True, bufsize=1, start_new_session=True)
        try:
            self.proc.stdin.write(json.dumps(task) + "\n")
            self.proc.stdin.flush()
            for line in self.proc.stdout:
                if line.startswith(RESULT):
                    return Result(**json.loads(line[len(RESULT):]))
        except (BrokenPipeError, OSError, ValueError):
            pass
        self.close()
        return None

    def kill(self) -> None:
        """Called by the batch with its lock held (see rig)."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.kill()

    def close(self) -> None:
        if self.proc is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            self.died = self.proc.wait()
            self.proc = None


def publish(stage: Path, out_dir: Path, names: list[str], stale: list[str], error: str | None) -> str | None:
    """Move one file's outputs `names` from its staging folder into `out_dir` once all of
    them are there; when it failed (`error`, a missing output, a move refused) remove its
    `stale` outputs from `out_dir` instead, so no part of a set stays. Returns the error."""
    if error is None:
        missing = [n for n in names if not (stage / n).is_file()]
        if missing:
            error = f"the worker wrote no {', '.join(missing)}"
    if error is None:
        try:
            for n in names:
                os.replace(stage / n, out_dir / n)
        except OSError as ex:
            error = f"cannot move the outputs into {out_dir}: {ex.strerror or ex}"
    if error is not None:
        for n in stale:
            (out_dir / n).unlink(missing_ok=True)
    return error


class _Batch:
    """The files of one run, their hidden staging folders in DIR and the workers."""

    def __init__(self, todo: list[Path], out_dir: Path, options: dict, report, blender: str | None = None):
        self.out_dir, self.report, self.blender = out_dir, report, blender
        self.options = options  # rig_file's keyword options
        self.outputs = outputs(options["formats"])
        self.tasks: queue.Queue[Path] = queue.Queue()
        for p in todo:
            self.tasks.put(p)
        self.lock = threading.Lock()  # held to move a file's set into place, report, start or kill a worker
        self.stopping = threading.Event()
        self.workers: list[_Worker] = []
        self.stages: set[Path] = set()

    def _stage(self, p: Path) -> Path:
        with self.lock:
            stage = Path(tempfile.mkdtemp(prefix=f".slice_rig-{p.stem}.", suffix=".tmp", dir=self.out_dir))
            self.stages.add(stage)
        return stage

    def _finish(self, p: Path, stage: Path, result: Result) -> None:
        with self.lock:
            if self.stopping.is_set():
                return  # interrupted: the stage goes, nothing of this file is published
            # no part of a set on failure: an earlier run's (of any formats), or one half moved
            result.error = publish(stage, self.out_dir, [p.stem + ext for ext in self.outputs],
                                   [p.stem + ext for ext in outputs(FORMATS)], result.error)
            shutil.rmtree(stage, ignore_errors=True)
            self.stages.discard(stage)
            self.report(result)

    def _drive(self) -> None:
        worker = _Worker(self.lock, self.stopping, self.blender)
        with self.lock:
            self.workers.append(worker)
        while not self.stopping.is_set():
            try:
                p = self.tasks.get_nowait()
            except queue.Empty:
                break
            try:
                stage = self._stage(p)
            except OSError as ex:
                with self.lock:
                    self.report(Result(str(p), error=f"cannot write into {self.out_dir}: {ex.strerror or ex}"))
                continue
            result = worker.rig({"path": str(p), "out": str(stage), **self.options})
            if result is None:  # crashed or killed (out of memory): this file fails, a new worker takes the next
                result = Result(str(p), error=f"worker process failed (exit status {worker.died})")
            self._finish(p, stage, result)
        worker.close()

    def run(self, workers: int) -> None:
        threads = [threading.Thread(target=self._drive, daemon=True) for _ in range(workers)]
        for t in threads:
            t.start()
        try:
            for t in threads:
                while t.is_alive():
                    t.join(0.2)
        except KeyboardInterrupt:
            self.stop()
            raise

    def stop(self) -> None:
        """Kill the workers and remove every unfinished file's staging folder."""
        with self.lock:
            self.stopping.set()
            for w in self.workers:
                w.kill()
            for stage in self.stages:
                shutil.rmtree(stage, ignore_errors=True)
            self.stages.clear()


def duplicate_stems(files: list[Path]) -> dict[Path, str]:
    """Files whose outputs would overwrite an earlier file's: they fail with this reason."""
    first: dict[str, Path] = {}
    clash = {}
    for p in files:
        if p.stem in first:
            clash[p] = f"same output name '{p.stem}' as {first[p.stem]}"
        else:
            first[p.stem] = p
    return clash


def check_out(files: list[Path], out_dir: Path, formats) -> None:
    """The output folder must be creatable, writable and apart from the scans."""
    for p in files:
        if p.parent.resolve() == out_dir:
            raise SliceRigError(f"The output folder {out_dir} holds the input {p.name}: the outputs "
                                f"({', '.join(p.stem + ext for ext in outputs(formats))}) would overwrite the files beside "
                                "it. Choose another --out folder.")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as ex:
        raise SliceRigError(f"Cannot create the output folder {out_dir}: {ex.strerror or ex}") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise SliceRigError(f"The output folder {out_dir} is not writable.")


@contextmanager
def _sigterm_interrupts():
    """SIGTERM stops the batch the way Ctrl-C does (main thread only: signals are theirs)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run(inputs, out, jobs: int | None = None, animate: bool = False, external: bool = False, up: str = "auto",
        points_only: bool = False, formats=DEFAULT_FORMATS, controls: str = "none", echo=print,
        scheduler: str | None = None, force: bool = False, task_timeout: float | None = None,
        report_path: str | None = None, client=None, blender: str | None = None) -> int:
    """Rig every scan of `inputs` into the folder `out`; 0 if all were rigged, else 1.
    With `scheduler` the files are tasks on a Dask cluster (pipeline/cluster.py; `client`:
    an existing dask Client instead); `blender`: the Blender binary the workers run in
    (default: this interpreter, with the bpy module). KeyboardInterrupt (Ctrl-C, SIGTERM) propagates once
    the workers are gone."""
    jobs = (os.cpu_count() or 1) if jobs is None else jobs
    if jobs < 1:
        raise SliceRigError("--jobs needs a number >= 1")
    from .demo import CONTROL_CHOICES

    if controls not in CONTROL_CHOICES:
        raise SliceRigError(f"--controls must be one of {', '.join(CONTROL_CHOICES)}; got {controls!r}")
    if scheduler is None and client is None and (force or task_timeout is not None or report_path is not None):
        raise SliceRigError("--force, --task-timeout and --report go with --scheduler (a Dask cluster)")
    if task_timeout is not None and not (math.isfinite(task_timeout) and task_timeout > 0):
        raise SliceRigError(f"--task-timeout must be a positive number of seconds; got {task_timeout}")
    if blender is not None and (scheduler is not None or client is not None):
        raise SliceRigError("--blender starts local workers; with --scheduler the Dask workers rig in their own "
                            "Python, which needs the bpy module (pip install .[blender])")
    if blender is not None:
        blender = check_blender(blender)
    if scheduler is not None:
        from . import cluster

        cluster.parse_scheduler(scheduler)
        cluster.load_distributed()
    formats = parse_formats(formats) if isinstance(formats, str) else tuple(formats)
    files = collect(inputs)
    out_dir = Path(out).resolve()
    check_out(files, out_dir, formats)

    total, done, failed = len(files), 0, 0

    def report(result: Result) -> None:
        nonlocal done, failed
        done += 1
        failed += result.error is not None
        echo(result.line(done, total), flush=True)

    clash = duplicate_stems(files)
    todo = [p for p in files if p not in clash]
    for p, why in clash.items():
        report(Result(str(p), error=why))
    options = {"animate": animate, "external": external, "up": up, "points_only": points_only,
               "formats": formats, "controls": controls}
    if scheduler is not None or client is not None:
        from . import cluster

        with _sigterm_interrupts():
            status = cluster.run("rig", todo, out_dir, options, lambda p: [p.stem + ext for ext in outputs(formats)],
                                 scheduler or "", force, task_timeout or cluster.TIMEOUT, report_path, echo,
                                 client=client)
        return 1 if failed or status else 0
    if todo:
        with _sigterm_interrupts():
            _Batch(todo, out_dir, options, report, blender).run(min(jobs, len(todo)))
    return 1 if failed else 0


def add_arguments(parser) -> None:
    """The batch's command line (`slice-rig rig`)."""
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="scan file (.ply .obj .stl .glb .gltf .off .xyz) or a folder of them")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    parser.add_argument("--jobs", type=int, metavar="N",
                        help="files rigged at once in worker processes (default: the number of CPUs)")
    parser.add_argument("--animate", action="store_true",
                        help="give every rig the demo's 24-frame cycle (legs trot, tail wags, head turns)")
    from .demo import CONTROL_CHOICES, UP_CHOICES  # numpy and core only: no bpy at parse time

    parser.add_argument("--up", choices=UP_CHOICES, default="auto",
                        help="the scans' up axis, turned to Blender's +Z (auto: y for OBJ and glTF, the file's z "
                             "for PLY, STL, OFF and XYZ, then another axis if it stands a four-legged scan on its "
                             "feet); the skeleton .json stays in the file's own frame")
    parser.add_argument("--allow-external", action="store_true",
                        help="let a scan read files it names outside its own folder (OBJ materials, glTF "
                             "buffers and textures; refused by default)")
    parser.add_argument("--formats", default=",".join(DEFAULT_FORMATS), metavar="LIST",
                        help=f"what to write besides the skeleton .json: a comma-separated list of {', '.join(FORMATS)} "
                             f"(default {','.join(DEFAULT_FORMATS)}); fbx is for Unity and Unreal: deform bones only, "
                             "scale and axes as they import it")
    parser.add_argument("--controls", choices=CONTROL_CHOICES, default="none",
                        help="none (default): the deform bones and one root; basic: also a control tree the deform "
                             "bones follow (root, body, IK feet with knee poles, FK spine, neck, tail, branches; "
                             "exports still carry the deform bones only)")
    from .cluster import add_arguments as cluster_arguments

    cluster_arguments(parser, "files")
    parser.add_argument("--points-only", action="store_true",
                        help="no skin surface for point scans: the .glb and .abc carry the points themselves "
                             "(in the .glb a small triangle per point, weighted like it, since glTF clients "
                             "skin triangles and never POINTS)")
    parser.add_argument("--blender", metavar="PATH",
                        help="rig in this Blender binary (4.2 or newer) instead of the bpy module: each worker is "
                             "`PATH -b --factory-startup` importing Slice Rig from where this command found it")
