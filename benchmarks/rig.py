# SPDX-License-Identifier: GPL-3.0-or-later
"""Rigging speed with the real bpy module: a 100k-point scan end to end, and binding alone.

    python -m slice_rig.benchmarks.rig [--points 100000] [--repeats 3]

The clean quadruped sample as a vertex-only mesh. Measured, median of --repeats runs:
- Rig Selected (`object.slice_rig_auto`: extraction + armature + weights + vertex groups)
  against the target of 8 s;
- Bind (`object.slice_rig_bind`: weights from the stored slices + writing the vertex
  groups and the modifier) against the target of 3 s.
Prints a Markdown table with the ratios to the targets.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


TARGETS = {"Rig Selected (end to end)": 8.0, "Bind (weights + vertex groups)": 3.0}


def _timed(op) -> float:
    start = time.perf_counter()
    result = op()
    seconds = time.perf_counter() - start
    if result != {"FINISHED"}:
        raise SystemExit(f"{op} returned {result}")
    return seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slice_rig.benchmarks.rig", description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=100_000, help="points of the quadruped sample (default 100000)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per measurement (default 3)")
    args = ap.parse_args(argv)

    import bpy

    from .. import register, unregister
    from ..core.samples import quadruped_cloud
    from ..pipeline.demo import link_cloud, select

    points = quadruped_cloud(args.points).points
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    try:
        obj = link_cloud(bpy, "quadruped", points)
        select(bpy, [obj])
        times = {name: [] for name in TARGETS}
        for _ in range(args.repeats):
            times["Rig Selected (end to end)"].append(_timed(bpy.ops.object.slice_rig_auto))
            times["Bind (weights + vertex groups)"].append(_timed(bpy.ops.object.slice_rig_bind))
        bones = len(obj.slice_rig.armature.data.bones)
    finally:
        unregister()

    print(f"| {len(points)} points, {bones} bones | median s | target s | ratio |")
    print("|---|--:|--:|--:|")
    for name, target in TARGETS.items():
        median = statistics.median(times[name])
        print(f"| {name} | {median:.2f} | {target:.0f} | {median / target:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
