# SPDX-License-Identifier: GPL-3.0-or-later
"""The headless batch in parallel: 8 clouds rigged with --jobs 1, then with --jobs 2.

    python -m slice_rig.benchmarks.batch [--points 20000] [--files 8] [--jobs 2]
    python -m slice_rig.benchmarks.batch --cluster [--files 16]

With --cluster: the same files with --jobs 2 and then on a Dask LocalCluster
(--scheduler local:2), target within 10% of --jobs 2's wall time and the same skeleton
JSON byte for byte.

Both runs happen in this one invocation, on the same files (seeded samples of
core/samples.py, written as binary PLY to OUT/batch/in), each as a user runs it:
`python -m slice_rig rig FOLDER --out DIR --jobs N` in a subprocess. Prints the wall
times and their ratio against the target (--jobs 2 at least 1.6x faster than --jobs 1).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from ..core.pointio import write_ply
from ..core.samples import make_sample

OUT_DIR = Path(__file__).resolve().parent / "out"
SHAPES = ("quadruped", "tube", "bent_tube", "y_branch", "helix", "vase")
TARGET = 1.6
CLUSTER_TARGET = 1.10  # --scheduler local:N at most this much slower than --jobs N


def make_inputs(folder: Path, files: int, points: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(files):
        shape = SHAPES[i % len(SHAPES)]
        path = folder / f"{i}_{shape}.ply"
        if not path.exists():
            write_ply(path, make_sample(shape, "clean", points, seed=i).points)


def timed_batch(inputs: Path, out: Path, jobs: int, scheduler: str | None = None) -> tuple[float, int]:
    shutil.rmtree(out, ignore_errors=True)
    how = ["--scheduler", scheduler] if scheduler else ["--jobs", str(jobs)]
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "slice_rig", "rig", str(inputs), "--out", str(out), *how],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=dict(os.environ))
    seconds = time.perf_counter() - start
    if run.returncode != 0:
        raise SystemExit(f"the batch failed with {' '.join(how)}:\n{run.stdout}")
    return seconds, len(run.stdout.splitlines())


def cluster(inputs: Path, work: Path, jobs: int, points: int) -> None:
    local, _ = timed_batch(inputs, work / f"out_jobs{jobs}", jobs)
    dask, lines = timed_batch(inputs, work / f"out_local{jobs}", jobs, scheduler=f"local:{jobs}")
    same = all((work / f"out_jobs{jobs}" / p.name).read_bytes() == p.read_bytes()
               for p in sorted((work / f"out_local{jobs}").glob("*.json")))
    ratio = dask / local
    print(f"| files | points | --jobs {jobs} | --scheduler local:{jobs} | ratio | target | same .json |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {lines} | {points} | {local:.1f} s | {dask:.1f} s | {ratio:.2f} | <= {CLUSTER_TARGET:.2f} | "
          f"{'yes' if same else 'NO'} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slice_rig.benchmarks.batch", description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=20000, help="points per cloud (default 20000)")
    ap.add_argument("--files", type=int, default=8, help="clouds in the folder (default 8)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel run's --jobs (default 2)")
    ap.add_argument("--out", type=Path, default=OUT_DIR, help=f"working folder (default {OUT_DIR})")
    ap.add_argument("--cluster", action="store_true", help="compare --jobs N with --scheduler local:N instead")
    args = ap.parse_args(argv)

    work = args.out / "batch"
    inputs = work / f"in_{args.files}x{args.points}"
    make_inputs(inputs, args.files, args.points)
    if args.cluster:
        cluster(inputs, work, args.jobs, args.points)
        return 0
    serial, lines = timed_batch(inputs, work / "out_jobs1", 1)
    parallel, _ = timed_batch(inputs, work / f"out_jobs{args.jobs}", args.jobs)
    ratio = serial / parallel
    print(f"| files | points | --jobs 1 | --jobs {args.jobs} | speed-up | target | |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {lines} | {args.points} | {serial:.1f} s | {parallel:.1f} s | {ratio:.2f}x | >= {TARGET}x | "
          f"{'pass' if ratio >= TARGET else 'FAIL'} |")
    print(f"(CPUs here: {os.cpu_count()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
