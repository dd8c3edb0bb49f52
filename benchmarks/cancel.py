# SPDX-License-Identifier: GPL-3.0-or-later
"""How soon Esc acts: the longest wait between two cancel polls of the extractor, per
phase of a run (the phase is the progress message last reported), on the quadruped at
100k points and on a real mesh.

    python -m slice_rig.benchmarks.cancel [--points 100000] [--mesh ../shared/data/warrior.obj]

Rig Selected and Extract run the extractor in a worker thread that stops at the next
poll after Esc, so the longest gap is the worst wait (target: 0.5 s in every phase,
issue 16). Also printed: how far the progress bar had moved when each phase began.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

TARGET_S = 0.5


def measure(points: np.ndarray, faces: np.ndarray | None = None) -> list[tuple[str, float, float, int]]:
    """(phase, progress when it began, longest gap between polls in it, polls) per phase."""
    from ..core.skeleton import extract_skeleton

    state = {"phase": "start", "fraction": 0.0, "last": time.perf_counter()}
    phases: dict[str, list] = {}

    def progress(fraction: float, message: str) -> None:
        state["fraction"] = fraction
        phase = message.split(":")[0]  # "cutting planes: 253 slices" is one phase
        if phase and phase != state["phase"]:
            state["phase"] = phase
            phases.setdefault(phase, [fraction, 0.0, 0])

    def cancel() -> bool:
        now = time.perf_counter()
        row = phases.setdefault(state["phase"], [state["fraction"], 0.0, 0])
        row[1] = max(row[1], now - state["last"])
        row[2] += 1
        state["last"] = now
        return False

    extract_skeleton(points, progress=progress, cancel=cancel, faces=faces)
    cancel()  # the wait from the last poll to the end counts too
    return [(name, first, gap, polls) for name, (first, gap, polls) in phases.items()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slice_rig.benchmarks.cancel", description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100000)
    ap.add_argument("--mesh", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "warrior.obj"))
    args = ap.parse_args(argv)
    from ..core.pointio import read_scan
    from ..core.samples import quadruped_cloud

    runs = [(f"quadruped, {args.points} points", quadruped_cloud(args.points).points, None)]
    if Path(args.mesh).is_file():
        scan = read_scan(args.mesh)
        runs.append((Path(args.mesh).name, scan.points, scan.faces))
    worst = 0.0
    for title, points, faces in runs:
        print(f"\n{title}\n\n| phase | progress at start | longest gap s | polls |\n|---|--:|--:|--:|")
        for name, first, gap, polls in measure(points, faces):
            print(f"| {name} | {first:.0%} | {gap:.3f} | {polls} |")
            worst = max(worst, gap)
    print(f"\nlongest gap {worst:.3f} s (target {TARGET_S} s): {'met' if worst <= TARGET_S else 'missed'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
