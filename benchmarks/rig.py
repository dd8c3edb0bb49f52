# SPDX-License-Identifier: GPL-3.0-or-later
"""Rigging speed with the real bpy module: a 100k-point scan end to end, and binding alone.

    python -m slice_rig.benchmarks.rig [--points 100000] [--repeats 3]

The clean quadruped sample as a vertex-only mesh. Measured, median of --repeats runs:
- Rig Selected (`object.slice_rig_auto`: extraction + armature + weights + vertex groups,
  and the skin surface with its weights) against the target of 8 s;
- the same with Skin Surface off (the points only), also against 8 s;
- Bind of the points alone (`object.slice_rig_bind` with Skin Surface off: weights from
  the stored slices + writing the vertex groups and the modifier), target 3 s;
- what binding the skin surface adds to that Bind (Bind again, the skin kept: its
  weights and vertex groups too), target 1 s;
- the skin surface itself (core.surface.skin_surface on the points), target 2 s.
Prints a Markdown table with the ratios to the targets.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


RIG, RIG_POINTS, BIND, SKIN_BIND, SURFACE = (
    "Rig Selected (end to end, with the skin surface)", "Rig Selected, Skin Surface off",
    "Bind (points: weights + vertex groups)", "Binding the skin surface too (added to Bind)",
    "Skin surface (core, from the points)")
TARGETS = {RIG: 8.0, RIG_POINTS: 8.0, BIND: 3.0, SKIN_BIND: 1.0, SURFACE: 2.0}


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
    from ..core.surface import skin_surface
    from ..operators import blender_io
    from ..pipeline.demo import link_cloud, select

    points = quadruped_cloud(args.points).points
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    try:
        obj = link_cloud(bpy, "quadruped", points)
        select(bpy, [obj])
        times = {name: [] for name in TARGETS}
        settings = bpy.context.scene.slice_rig
        for _ in range(args.repeats):
            settings.skin_surface = True
            times[RIG].append(_timed(bpy.ops.object.slice_rig_auto))
            with_skin = _timed(bpy.ops.object.slice_rig_bind)  # keeps the skin, weights it again
            blender_io.remove_skin(obj)
            settings.skin_surface = False
            times[BIND].append(_timed(bpy.ops.object.slice_rig_bind))
            times[SKIN_BIND].append(with_skin - times[BIND][-1])
            times[RIG_POINTS].append(_timed(bpy.ops.object.slice_rig_auto))
            start = time.perf_counter()
            skin_surface(points)
            times[SURFACE].append(time.perf_counter() - start)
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
