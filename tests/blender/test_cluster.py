# SPDX-License-Identifier: GPL-3.0-or-later
"""`rig --scheduler`: the batch as tasks on a Dask cluster (pipeline/cluster.py). A
LocalCluster of two worker processes rigs three good files and a broken one while a
worker is killed mid-task (its file is tried again and completes); the report has every
file; a second run skips what is up to date; the skeleton JSON equals the local batch's
byte for byte; a file over --task-timeout fails by name and the others go on."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from slice_rig.core.pointio import write_ply
from slice_rig.core.samples import make_sample

distributed = pytest.importorskip("distributed", reason="Dask is not installed (pip install \"slice-rig[dask]\")")

GOOD = ("tube", "bent_tube", "y_branch")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("cluster_scans")
    for shape in GOOD:
        write_ply(folder / f"{shape}.ply", make_sample(shape, "clean", 3000).points)
    (folder / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nend_header\n1 2\n")
    return folder


def _cli(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slice_rig", "rig", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ))


def test_a_killed_worker_is_replaced_and_its_file_completes(inputs, tmp_path):
    import dask

    from slice_rig.pipeline import batch

    out, report = tmp_path / "out", tmp_path / "report.jsonl"
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = distributed.Client(cluster)
    lines, status = [], {}
    try:
        run = threading.Thread(target=lambda: status.setdefault("code", batch.run(
            [inputs], out, formats="blend", report_path=str(report), client=client,
            echo=lambda line, **_: lines.append(line))))
        run.start()
        killed = None
        deadline = time.time() + 120
        while killed is None and time.time() < deadline:
            busy = {w: list(keys) for w, keys in client.processing().items() if keys}
            started = list(out.glob(".slice_rig-*.tmp"))  # a task has begun writing
            if busy and started:
                worker = next(iter(busy))
                pid = client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                killed = busy[worker]
            time.sleep(0.2)
        run.join(600)
        assert killed is not None, "no task was seen running"
        assert not run.is_alive()
    finally:
        client.close()
        cluster.close()
    assert status["code"] == 1, lines  # the broken file
    records = {Path(r["input"]).name: r for r in map(json.loads, report.read_text().splitlines())}
    assert sorted(records) == sorted([f"{s}.ply" for s in GOOD] + ["broken.ply"])
    assert all(records[f"{s}.ply"]["status"] == "ok" for s in GOOD), records
    assert records["broken.ply"]["status"] == "failed" and "no 'x' property" in records["broken.ply"]["message"]
    for s in GOOD:
        assert (out / f"{s}.blend").is_file() and (out / f"{s}.json").is_file()
    assert not list(out.glob(".slice_rig-*.tmp")), "no staging folder is left"
    assert any(line.startswith("FAILED broken.ply") for line in lines)


def test_the_cluster_skips_what_is_done_and_writes_the_local_batchs_skeleton(inputs, tmp_path):
    good = [inputs / f"{s}.ply" for s in GOOD[:2]]
    out, local = tmp_path / "out", tmp_path / "local"
    first = _cli(*good, "--out", out, "--scheduler", "local:2", "--formats", "glb")
    assert first.returncode == 0, first.stdout + first.stderr
    assert first.stdout.count(": ok, ") == 2
    stamp = (out / "tube.glb").stat().st_mtime_ns
    again = _cli(*good, "--out", out, "--scheduler", "local:2", "--formats", "glb", "--report", tmp_path / "r.jsonl")
    assert again.returncode == 0 and again.stdout.count(": skipped, ") == 2, again.stdout
    assert (out / "tube.glb").stat().st_mtime_ns == stamp, "an up-to-date file is not rigged again"
    assert {json.loads(line)["status"] for line in (tmp_path / "r.jsonl").read_text().splitlines()} == {"skipped"}
    forced = _cli(good[0], "--out", out, "--scheduler", "local:1", "--formats", "glb", "--force")
    assert forced.returncode == 0 and ": ok, " in forced.stdout and (out / "tube.glb").stat().st_mtime_ns != stamp
    assert _cli(*good, "--out", local, "--jobs", "2", "--formats", "glb").returncode == 0
    for p in good:
        assert (out / f"{p.stem}.json").read_bytes() == (local / f"{p.stem}.json").read_bytes()


def test_a_file_over_the_task_timeout_fails_by_name(inputs, tmp_path):
    run = _cli(inputs / "tube.ply", "--out", tmp_path / "out", "--scheduler", "local:1", "--formats", "blend",
               "--task-timeout", "0.5")
    assert run.returncode == 1
    assert "FAILED tube.ply: its worker died twice (a crash, or over --task-timeout 0.5 s)" in run.stdout


@pytest.mark.parametrize("args, message", [
    (("--scheduler", "local:0"), "local:N needs a number of workers >= 1"),
    (("--force",), "go with --scheduler"),
    (("--scheduler", "local:1", "--task-timeout", "-3"), "--task-timeout must be a positive number"),
])
def test_bad_cluster_options_are_refused_before_any_work(inputs, tmp_path, args, message):
    run = _cli(inputs / "tube.ply", "--out", tmp_path / "out", *args)
    assert run.returncode == 2 and message in run.stderr
    assert not (tmp_path / "out").exists()


def test_skeleton_on_the_cluster_writes_what_it_writes_here(inputs, tmp_path):
    """`skeleton IN... --out DIR`, here and with --scheduler local:2: the same bytes; the
    broken file fails by name."""
    runs = {}
    for name, extra in (("here", ()), ("cluster", ("--scheduler", "local:2"))):
        out = tmp_path / name
        run = subprocess.run([sys.executable, "-m", "slice_rig", "skeleton", str(inputs), "--out", str(out), *extra],
                             capture_output=True, text=True, timeout=300, env=dict(os.environ))
        assert run.returncode == 1 and "FAILED broken.ply:" in run.stdout, run.stdout + run.stderr[-2000:]
        runs[name] = out
    for shape in GOOD:
        assert (runs["here"] / f"{shape}.json").read_bytes() == (runs["cluster"] / f"{shape}.json").read_bytes()
