# SPDX-License-Identifier: GPL-3.0-or-later
"""Skeleton benchmark: quality on the synthetic shapes, real scans, speed and memory.

    python -m slice_rig.benchmarks.skeleton [--points 20000] [--shapes ...] [--variants ...]
                                            [--out DIR] [--speed] [--no-table]

- table (default): every synthetic shape x variant of core.samples, scored with
  benchmarks.metrics.evaluate against its ground truth and the targets below; printed
  as Markdown, ready to paste into the README.
- real scans: see benchmarks/realdata.py.
- --speed: median of 3 runs at 100k and 1M points (quadruped, clean), each size in its
  own subprocess so that its peak RSS is its own, against the speed and memory targets.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ..core.errors import SliceRigError
from ..core.params import SkeletonParams
from ..core.samples import SHAPES, VARIANTS, make_sample
from ..core.skeleton import extract_skeleton
from .metrics import evaluate

REPO_ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = REPO_ROOT / "benchmarks" / "out"

# variant: (centredness mean <=, completeness >=); topology must be exact for all.
TARGETS = {"clean": (0.05, 0.97), "noise": (0.05, 0.97), "hole": (0.12, 0.90), "nonuniform": (0.08, 0.95),
           "heavy_noise": (0.05, 0.97)}
# points: (median seconds <=, peak memory bytes < or None)
SPEED_TARGETS = {100_000: (5.0, None), 1_000_000: (40.0, 2 * 1024**3)}

def _pictures_available() -> str | None:
    """None when benchmarks.render can run, else why not."""
    try:
        import PIL  # noqa: F401
    except ImportError:
        return "pictures skipped: Pillow is not installed (pip install pillow)"
    return None


# ------------------------------------------------------------------------------ synthetic


def judge(variant: str, score: dict) -> list[str]:
    """The targets a result misses (empty: PASS)."""
    mean_max, completeness_min = TARGETS[variant]
    missed = []
    if not score["centredness_mean"] <= mean_max:
        missed.append(f"mean>{mean_max:g}")
    if not score["completeness"] >= completeness_min:
        missed.append(f"compl<{completeness_min:g}")
    if not score["topology_ok"]:
        missed.append("topology")
    return missed


def run_synthetic(shapes, variants, n_points: int, seed: int, params: SkeletonParams, with_normals: bool,
                  pictures: Path | None = None) -> list[dict]:
    rows = []
    for shape in shapes:
        for variant in variants:
            sample = make_sample(shape, variant, n_points, seed)
            row = {"shape": shape, "variant": variant, "n": len(sample.points)}
            start = time.perf_counter()
            try:
                sk = extract_skeleton(sample.points, sample.normals if with_normals else None, params)
            except Exception as ex:  # the harness keeps going; the row says what happened
                row.update(seconds=time.perf_counter() - start, error=f"{type(ex).__name__}: {ex}")
                rows.append(row)
                print(f"  {shape}/{variant}: {row['error']}", file=sys.stderr)
                continue
            row["seconds"] = time.perf_counter() - start
            row["nodes"] = len(sk.nodes)
            row.update(evaluate(sk.nodes, sk.edges, sample.truth))
            row["missed"] = judge(variant, row)
            rows.append(row)
            print(f"  {shape}/{variant}: {row['seconds']:.1f} s, {'PASS' if not row['missed'] else 'FAIL'}",
                  file=sys.stderr)
            if pictures is not None:
                from .render import scatter_png

                scatter_png(pictures / f"synthetic_{shape}_{variant}.png", sample.points, sk.nodes, sk.edges,
                            view="side")
    return rows


def synthetic_table(rows: list[dict]) -> str:
    lines = ["| shape | variant | N | s | nodes | centred mean | centred p95 | compl. | junctions (truth) "
             "| ends (truth) | parts | result |",
             "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['shape']} | {r['variant']} | {r['n']} | {r['seconds']:.1f} | | | | | | | "
                         f"| ERROR {r['error'][:80]} |")
            continue
        result = "PASS" if not r["missed"] else "FAIL (" + ", ".join(r["missed"]) + ")"
        lines.append(
            f"| {r['shape']} | {r['variant']} | {r['n']} | {r['seconds']:.1f} | {r['nodes']} "
            f"| {r['centredness_mean']:.3f} | {r['centredness_p95']:.3f} | {r['completeness']:.3f} "
            f"| {r['junctions']} ({r['truth_junctions']}) | {r['ends']} ({r['truth_ends']}) | {r['parts']} "
            f"| {result} |")
    passed = sum(1 for r in rows if "error" not in r and not r["missed"])
    lines.append("")
    lines.append(f"{passed}/{len(rows)} pass. Targets: clean, noise, heavy_noise: centredness mean <= 0.05, "
                 "completeness >= 0.97; hole: <= 0.12, >= 0.90; nonuniform: <= 0.08, >= 0.95; topology exact "
                 "(junctions, ends, one part) for all. Centredness is in true radii.")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- real


# ---------------------------------------------------------------------------------- speed


def _peak_rss_bytes() -> int | None:
    try:
        import resource
    except ImportError:  # Windows
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024


def _speed_child(cloud: Path, repeats: int) -> None:
    """Runs in its own process: time `repeats` extractions of the saved cloud, report JSON."""
    points = np.load(cloud)
    base = _peak_rss_bytes()
    times, nodes = [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        sk = extract_skeleton(points)
        times.append(time.perf_counter() - start)
        nodes = len(sk.nodes)
        del sk
    print(json.dumps({"n": len(points), "times": times, "nodes": nodes, "base_rss": base,
                      "peak_rss": _peak_rss_bytes()}))


def _speed_cloud(n: int, cache: Path) -> Path:
    """The quadruped (clean, seed 0) at n points, cached as .npy: generating 1M points takes
    a while and must not count towards the extractor's time or memory."""
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"quadruped-clean-{n}-seed0.npy"
    if not path.exists():
        print(f"  generating the {n}-point quadruped (cached in {cache}) ...", file=sys.stderr)
        tmp = path.with_suffix(".tmp.npy")
        np.save(tmp, make_sample("quadruped", "clean", n, 0).points)
        os.replace(tmp, path)
    return path


def run_speed(sizes: list[int], repeats: int, out_dir: Path, timeout: float) -> str:
    package = __package__ or "slice_rig.benchmarks"
    home = Path(__file__).parents[len(package.split("."))]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(home)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    lines = ["| points | median s | runs s | target s | time ratio | peak RSS MB | target MB | memory ratio "
             "| nodes | result |",
             "|--:|--:|---|--:|--:|--:|--:|--:|--:|---|"]
    for n in sizes:
        cloud = _speed_cloud(n, out_dir / "cache")
        print(f"  {n} points: {repeats} runs in a subprocess ...", file=sys.stderr)
        try:
            proc = subprocess.run([sys.executable, "-m", f"{package}.skeleton", "--speed-child", str(cloud),
                                   "--repeats", str(repeats)], env=env, capture_output=True, text=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired:
            lines.append(f"| {n} | | | | | | | | | TIMEOUT after {timeout:.0f} s |")
            continue
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["?"])[-1]
            lines.append(f"| {n} | | | | | | | | | ERROR {last[:100]} |")
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        median = statistics.median(r["times"])
        t_target, m_target = SPEED_TARGETS.get(n, (None, None))
        peak = r["peak_rss"]
        ok = (t_target is None or median <= t_target) and (m_target is None or (peak is not None and peak < m_target))
        cells = [str(n), f"{median:.2f}", ", ".join(f"{t:.2f}" for t in r["times"]),
                 "" if t_target is None else f"{t_target:g}",
                 "" if t_target is None else f"{median / t_target:.2f}",
                 "n/a" if peak is None else f"{peak / 2**20:.0f}",
                 "" if m_target is None else f"{m_target / 2**20:.0f}",
                 "" if m_target is None or peak is None else f"{peak / m_target:.2f}",
                 str(r["nodes"]), "—" if t_target is None and m_target is None else "PASS" if ok else "FAIL"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Quadruped, clean, no normals given. Ratio = measured / target (<= 1 passes). Peak RSS is the "
                 "whole child process (interpreter, numpy and the loaded cloud included).")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- main


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m slice_rig.benchmarks.skeleton", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--points", type=int, default=20_000, help="points per synthetic cloud (default 20000)")
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=SHAPES, metavar="SHAPE",
                   help=f"synthetic shapes (default all: {' '.join(SHAPES)})")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS, metavar="VARIANT",
                   help=f"variants (default all: {' '.join(VARIANTS)})")
    p.add_argument("--seed", type=int, default=0, help="sample seed (default 0)")
    p.add_argument("--with-normals", action="store_true", help="give the synthetic clouds' exact normals to the "
                   "extractor (default: none, like a scan without normals)")
    p.add_argument("--out", type=Path, default=OUT_DIR, help=f"pictures, results and caches (default {OUT_DIR})")
    p.add_argument("--pictures", action="store_true", help="also save a PNG of every synthetic result")
    p.add_argument("--no-table", action="store_true", help="skip the synthetic table")
    p.add_argument("--speed", action="store_true", help="time and measure memory at 100k and 1M points")
    p.add_argument("--speed-sizes", type=int, nargs="+", default=sorted(SPEED_TARGETS), metavar="N",
                   help="point counts for --speed (default 100000 1000000)")
    p.add_argument("--repeats", type=int, default=3, help="runs per size for --speed (default 3)")
    p.add_argument("--timeout", type=float, default=3600, help="seconds per --speed size (default 3600)")
    p.add_argument("--thickness", type=float, help="slab thickness in point spacings (default 1.5)")
    p.add_argument("--angle-step", type=float, help="sweep angle step in degrees (default 5)")
    p.add_argument("--speed-child", type=Path, help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.speed_child is not None:
        _speed_child(args.speed_child, args.repeats)
        return 0
    params = SkeletonParams()
    if args.thickness is not None or args.angle_step is not None:
        from dataclasses import replace

        params = replace(params, **{k: v for k, v in (("thickness", args.thickness), ("angle_step", args.angle_step))
                                    if v is not None})
    try:
        params.check()
    except SliceRigError as ex:
        print(f"error: {ex}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"Slice Rig skeleton benchmark: Python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} CPUs, {time.strftime('%Y-%m-%d %H:%M')}\n")

    if not args.no_table:
        print(f"## Synthetic shapes ({args.points} points, seed {args.seed})\n", flush=True)
        pictures = None
        if args.pictures:
            reason = _pictures_available()
            if reason:
                print(reason, file=sys.stderr)
            else:
                pictures = args.out
        rows = run_synthetic(args.shapes, args.variants, args.points, args.seed, params, args.with_normals, pictures)
        print(synthetic_table(rows) + "\n", flush=True)
        (args.out / "synthetic.json").write_text(json.dumps(rows, indent=1))

    if args.speed:
        print(f"## Speed and memory (median of {args.repeats})\n", flush=True)
        print(run_speed(args.speed_sizes, args.repeats, args.out, args.timeout) + "\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
