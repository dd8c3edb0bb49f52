# SPDX-License-Identifier: GPL-3.0-or-later
"""A big scan through the batch: the quadruped at 100k and at 5M points, rigged by
`python -m slice_rig rig` (one worker process), with wall time, peak memory and topology.

    python -m slice_rig.benchmarks.bigscan [--points 100000 5000000] [--keep DIR]

Peak memory is the largest process of the run (the worker that imports bpy, rigs and
writes .json/.glb/.abc/.blend), read from the kernel's accounting of waited-for children
(getrusage RUSAGE_CHILDREN), each size measured in its own subprocess. Topology is the
skeleton JSON's junctions and ends; the target (issue 14) is the same topology as the
100k copy and under 2 GB peak at 5M points.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_GB = 2.0


def _one(points: int, folder: Path) -> dict:
    """Runs in its own process: write the scan, rig it, report."""
    import resource

    from ..core.pointio import write_ply
    from ..core.samples import quadruped_cloud

    scan = folder / f"quadruped_{points}.ply"
    write_ply(scan, quadruped_cloud(points).points)
    out = folder / f"out_{points}"
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "slice_rig", "rig", str(scan), "--out", str(out), "--jobs", "1"],
                         capture_output=True, text=True)
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # kB -> GB
    row = {"points": points, "seconds": seconds, "peak_gb": peak, "status": run.returncode,
           "line": run.stdout.strip().splitlines()[-1] if run.stdout.strip() else run.stderr.strip()[-300:]}
    js = out / f"{scan.stem}.json"
    if js.is_file():
        sk = json.loads(js.read_text())
        degree = np.bincount(np.asarray(sk["edges"], np.int64).ravel(), minlength=len(sk["nodes"]))
        row.update(nodes=len(sk["nodes"]), junctions=int((degree >= 3).sum()), ends=int((degree == 1).sum()))
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slice_rig.benchmarks.bigscan", description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, nargs="+", default=[100_000, 5_000_000])
    ap.add_argument("--keep", type=Path, help="folder for the scans and outputs (default: a temporary one)")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    folder = args.keep or Path(tempfile.mkdtemp(prefix="slice_rig_bigscan_"))
    folder.mkdir(parents=True, exist_ok=True)
    if args.one is not None:
        print(json.dumps(_one(args.one, folder)))
        return 0
    rows = []
    for n in args.points:
        proc = subprocess.run([sys.executable, "-m", "slice_rig.benchmarks.bigscan", "--one", str(n), "--keep", str(folder)],
                              capture_output=True, text=True)
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else
                    {"points": n, "line": proc.stderr.strip()[-300:]})
    base = rows[0]
    print("| points | rig s | peak GB | nodes | junctions / ends | vs first row | peak target |")
    print("|--:|--:|--:|--:|---|---|---|")
    for r in rows:
        if "junctions" not in r:
            print(f"| {r['points']} | | | | | failed: {r.get('line', '?')[:80]} | |")
            continue
        same = (r["junctions"], r["ends"]) == (base.get("junctions"), base.get("ends"))
        print(f"| {r['points']} | {r['seconds']:.0f} | {r['peak_gb']:.2f} | {r['nodes']} | {r['junctions']} / {r['ends']} | "
              f"{'same topology' if same else 'DIFFERENT topology'} | {'ok' if r['peak_gb'] < TARGET_GB else 'over'} "
              f"{TARGET_GB:g} GB |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
