# SPDX-License-Identifier: GPL-3.0-or-later
"""The batch on a Dask cluster: `--scheduler ADDRESS` (an existing dask.distributed
scheduler, e.g. tcp://10.0.0.5:8786) or `--scheduler local:N` (a LocalCluster of N
single-threaded worker processes on this machine).

Every file is one task. A worker process runs tasks one at a time and keeps its imports,
so it imports bpy once and rigs many files. A task writes its outputs into a hidden
staging folder inside DIR and moves them into place only once all of them exist (the
workers must see DIR: one machine, or a shared file system), then leaves a stamp
`.<stem>.slice_rig` with the input's SHA-256 and the options; a file whose complete
set and stamp already match is skipped (`--force` redoes it). A worker that crashes
(even a segfault in Blender) or runs past `--task-timeout` seconds (it then ends itself)
is replaced by its nanny and the task runs once more (Dask's allowed-failures = 1); a
second death fails that file only. One line per file on stdout as in the local batch, a
progress line on stderr when it is a terminal, and with `--report FILE` one JSON line per
file: input, outputs, seconds, status (ok, failed, skipped), message.

Needs the optional dependency: `pip install "slice-rig[dask]"` (dask[distributed]).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..core.errors import SliceRigError

STAMP = ".{stem}.slice_rig"  # in DIR: what made a file's outputs (input hash, options)
TIMEOUT = 3600.0  # default --task-timeout, seconds


@dataclass
class Record:
    """One line of the report."""

    input: str
    outputs: list[str] = field(default_factory=list)
    seconds: float = 0.0
    status: str = "ok"  # ok, failed, skipped
    message: str = ""


def add_arguments(parser, noun: str) -> None:
    """The cluster's options, shared by `rig` and `skeleton` (`noun`: what the tasks are)."""
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help=f"run the {noun} as tasks on a Dask cluster: a scheduler address (tcp://host:8786) "
                             "or local:N for N worker processes here (needs pip install \"slice-rig[dask]\"); "
                             "the workers must see --out")
    parser.add_argument("--force", action="store_true",
                        help=f"with --scheduler: redo {noun} whose outputs are up to date")
    parser.add_argument("--task-timeout", type=float, metavar="S",
                        help=f"with --scheduler: seconds per task (default {TIMEOUT:g}); a task still running "
                             "ends its worker and is tried once more")
    parser.add_argument("--report", metavar="FILE.jsonl",
                        help=f"with --scheduler: one JSON line per {noun[:-1]} (input, outputs, seconds, status, "
                             "message)")


def parse_scheduler(text: str) -> tuple[str, int | str]:
    """("local", N) for local:N, else ("address", text)."""
    if text.startswith("local:"):
        try:
            n = int(text.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise SliceRigError(f"--scheduler local:N needs a number of workers >= 1; got {text!r}")
        return "local", n
    if not text or text.startswith("-"):
        raise SliceRigError(f"--scheduler takes a scheduler address (tcp://host:8786) or local:N; got {text!r}")
    return "address", text


def load_distributed():
    try:
        import distributed
    except ImportError:
        raise SliceRigError('--scheduler needs Dask: pip install "slice-rig[dask]" '
                            '(or pip install "dask[distributed]" into this environment)') from None
    return distributed


def file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _stamp(path: Path, options: dict) -> dict:
    """What made a file's outputs, as it reads back from JSON."""
    return json.loads(json.dumps({"input_sha256": file_hash(path), "options": options}))


def done_before(path: Path, out_dir: Path, names: list[str], options: dict) -> bool:
    """The file's complete output set exists and its stamp matches this input and these options."""
    stamp = out_dir / STAMP.format(stem=path.stem)
    if not stamp.is_file() or not all((out_dir / n).is_file() for n in names):
        return False
    try:
        return json.loads(stamp.read_text()) == _stamp(path, options)
    except (OSError, ValueError):
        return False


def _unshadow_bpy() -> None:
    """A worker spawned by a process that had imported bpy inherits its sys.path, where
    Blender's scripts/modules/bpy (the Python half, which needs the compiled _bpy) would be
    found before the bpy module itself: drop Blender's script folders until bpy loads."""
    if "bpy" in sys.modules:
        return
    sys.path[:] = [p for p in sys.path if not ("scripts" in Path(p).parts and "bpy" in Path(p).parts)]


def _task(kind: str, path: str, out: str, options: dict, names: list[str], timeout: float) -> dict:
    """Runs on a worker: one file start to finish. Never raises for a bad scan."""
    _unshadow_bpy()
    watchdog = threading.Timer(timeout, os._exit, (75,))  # bpy cannot be interrupted: the worker ends itself
    watchdog.daemon = True
    watchdog.start()
    p, out_dir = Path(path), Path(out)
    record = Record(path)
    start = time.perf_counter()
    stage = Path(tempfile.mkdtemp(prefix=f".slice_rig-{p.stem}.", suffix=".tmp", dir=out_dir))
    try:
        if kind == "rig":
            from .batch import rig_file

            result = rig_file(path, str(stage), **options)
            error = result.error
            record.message = result.note
        else:
            error = skeleton_file(p, stage / f"{p.stem}.json", options)
        from .batch import publish

        stamp = out_dir / STAMP.format(stem=p.stem)
        error = publish(stage, out_dir, names, names, error)
        if error is None:
            stamp.write_text(json.dumps(_stamp(p, options)))
            record.outputs = [str(out_dir / n) for n in names]
        else:
            stamp.unlink(missing_ok=True)
            record.status, record.message = "failed", error
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        watchdog.cancel()
    record.seconds = round(time.perf_counter() - start, 3)
    return asdict(record)


def skeleton_file(path: Path, out: Path, options: dict) -> str | None:
    from ..core.params import SkeletonParams
    from ..core.pointio import read_scan, write_skeleton_json
    from ..core.skeleton import extract_skeleton

    try:
        params = SkeletonParams(**options.get("params", {}))
        scan = read_scan(path, external=options.get("external", False))
        write_skeleton_json(out, extract_skeleton(scan.points, scan.normals, params, faces=scan.faces))
    except SliceRigError as ex:
        return str(ex)
    except Exception as ex:  # noqa: BLE001 - one bad file must not stop the others
        return f"{type(ex).__name__}: {ex}"
    return None


def run(kind: str, files: list[Path], out_dir: Path, options: dict, names_of, scheduler: str, force: bool = False,
        timeout: float = TIMEOUT, report: str | None = None, echo=print, client=None) -> int:
    """Every file as a task on the cluster; 0 if none failed, else 1. `names_of(path)`:
    the output file names of a file. `client`: an existing dask Client (tests)."""
    distributed = load_distributed()
    records: list[Record] = []
    log = open(report, "w") if report else None
    total = len(files)

    def emit(rec: Record) -> None:
        records.append(rec)
        name = Path(rec.input).name
        if rec.status == "failed":
            echo(f"FAILED {name}: {rec.message}", flush=True)
        else:
            echo(f"[{len(records)}/{total}] {name}: {rec.status}, {rec.seconds:.1f} s"
                 + (f"; {rec.message}" if rec.message else ""), flush=True)
        if log is not None:
            log.write(json.dumps(asdict(rec)) + "\n")
            log.flush()
        if sys.stderr.isatty():
            sys.stderr.write(f"\r{len(records)}/{total} files" + ("\n" if len(records) == total else ""))
            sys.stderr.flush()

    todo = []
    for p in files:
        if not force and done_before(p, out_dir, names_of(p), options):
            emit(Record(str(p), [str(out_dir / n) for n in names_of(p)], 0.0, "skipped",
                        "outputs up to date (same input and options); --force redoes it"))
        else:
            todo.append(p)
    own = None
    try:
        if client is None:
            import dask

            # workers as the local batch's: no aggressive malloc trimming (numpy's big arrays
            # would be unmapped and mapped again all the time), numpy's own thread count
            with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                                  "distributed.nanny.pre-spawn-environ": {}}):
                where, value = parse_scheduler(scheduler)
                if where == "local":
                    own = distributed.LocalCluster(n_workers=value, threads_per_worker=1, processes=True,
                                                   dashboard_address=None)
                    client = distributed.Client(own)
                else:
                    client = distributed.Client(value, timeout=30)
        futures = {client.submit(_task, kind, str(p), str(out_dir), options, names_of(p), timeout,
                                 key=f"slice_rig-{kind}-{p.stem}-{os.urandom(4).hex()}", pure=False): p for p in todo}
        for future in distributed.as_completed(futures):
            p = futures[future]
            try:
                rec = Record(**future.result())
            except distributed.KilledWorker:
                rec = Record(str(p), status="failed",
                             message=f"its worker died twice (a crash, or over --task-timeout {timeout:g} s)")
            except Exception as ex:  # noqa: BLE001 - reported by name, the others go on
                rec = Record(str(p), status="failed", message=f"{type(ex).__name__}: {ex}")
            emit(rec)
        for p in todo:  # a killed worker's staging folder (its task ran again elsewhere)
            for stage in out_dir.glob(f".slice_rig-{p.stem}.*.tmp"):
                shutil.rmtree(stage, ignore_errors=True)
    except KeyboardInterrupt:
        for stage in out_dir.glob(".slice_rig-*.tmp"):  # the unfinished files' staging folders
            shutil.rmtree(stage, ignore_errors=True)
        raise
    finally:
        if own is not None:
            client.close()
            own.close()
        if log is not None:
            log.close()
    return 1 if any(r.status == "failed" for r in records) else 0
