# SPDX-License-Identifier: GPL-3.0-or-later
"""Real-scan benchmark: every model in ../shared/data, scored by ../shared/tools/skeleton_score.py.

    python -m slice_rig.benchmarks.realdata [--data DIR] [--out DIR] [--only NAME ...] [--jobs N] [--seeds S ...]

Each model is read with core.pointio (faces included), its skeleton extracted as
`python -m slice_rig skeleton` would, written to OUT/real/<stem>.json and scored:

- against its reference skeleton where the data set has one (coverage: share of the
  reference within one local radius of ours; stray: share of ours farther than that from
  the reference; neurons with `--ref-radius surface`, their SWC radii being half the mesh's);
- against its own points where it has none (point coverage: share of the scan's points
  within 2 local radii of our skeleton; stray: share of ours farther than 2 radii from
  any point);
- the noise series against their clean copy's skeleton (coverage of the clean one).

Prints a Markdown table for the README and writes OUT/real/<stem>.png (skeleton over the
scan). With several --seeds (the extractor's random subsets) every model is extracted once
per seed and the table gives the median with the range (min-max), judged on the median:
the extractor's discrete choices (seeds, merges, prunes) can move a model by 0.1 or more
between seeds, so a change is judged on the spread, not on one draw. Seeds after the
first write OUT/real/seed<S>/ (no pictures). The scorer needs scipy (`pip install scipy`);
the data folder is never copied into the repository and the benchmark says so when it is
missing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
DATA_DIR = REPO_ROOT.parent / "shared" / "data"
SCORER = REPO_ROOT.parent / "shared" / "tools" / "skeleton_score.py"
OUT_DIR = REPO_ROOT / "benchmarks" / "out"

# (model, how it is scored, reference or clean copy, target): "ref" coverage >= target and
# stray <= REF_STRAY; "surface" the same with the mesh's thickness as the radius (no stray
# target); "points" point coverage >= target; "series" coverage of the clean copy's skeleton.
REF_STRAY = 0.20
MODELS = [
    ("wolf.obj", "ref", "wolf.graph", 0.85),
    ("octopus.obj", "ref", "octopus.graph", 0.85),
    ("elephant.obj", "ref", "elephant.tgf", 0.85),
    ("fertility.obj", "ref", "fertility.graph", 0.85),
    ("warrior.obj", "ref", "warrior.graph", 0.85),
    ("RiggedFigure.glb", "ref", "RiggedFigure.glb", 0.85),
    ("RiggedSimple.glb", "ref", "RiggedSimple.glb", None),
    ("torus.obj", "ref", "torus.graph", 0.95),
    ("neuron_754534424.obj", "surface", "neuron_754534424.swc", 0.75),
    ("neuron_754538881.obj", "surface", "neuron_754538881.swc", 0.75),
    ("neuron_1734350788.obj", "surface", "neuron_1734350788.swc", 0.75),
    ("neuron_1734350908.obj", "surface", "neuron_1734350908.swc", 0.75),
    ("tree7.xyz", "points", None, 0.85),
    ("tree30.xyz", "points", None, 0.85),
    ("tree13_1.xyz", "points", None, 0.85),
    ("tree_small.off", "points", None, 0.85),
    ("corn_v12108.off", "points", None, 0.85),
    ("tobacco_v8098.off", "points", None, 0.85),
    ("eagle_v9928.off", "points", None, 0.85),
    ("runman1s1.off", "points", None, 0.85),
    ("indolady5_v11125.off", "points", None, 0.85),
    ("woman_11690.off", "points", None, 0.85),
    ("camel3n.off", "points", None, 0.85),
    ("fertility_nonuniform_16239.off", "points", None, 0.85),
    ("misalign1_result_xyz_0.02.off", "points", None, 0.85),
    ("horse1.off", "points", None, 0.85),
    ("horse1_0.5.off", "points", None, 0.85),
    ("Dinopet_gaussian_0.001000.off", "points", None, 0.85),
    ("Dinopet_random_0.030000.off", "points", None, 0.85),
    ("Dinopet_gaussian_0.010000.off", "points", None, 0.85),
    ("horse1_0.5.off", "series", "horse1.off", 0.90),
    ("Dinopet_random_0.030000.off", "series", "Dinopet_gaussian_0.001000.off", 0.80),
    ("Dinopet_gaussian_0.010000.off", "series", "Dinopet_gaussian_0.001000.off", 0.80),
]


def _extract(data: Path, out: Path, name: str, seed: int = 0, picture: bool = True) -> dict:
    """Runs in a worker: read, extract, write the JSON and (with `picture`) the picture."""
    from ..core.errors import SliceRigError
    from ..core.pointio import read_scan, write_skeleton_json
    from ..core.skeleton import extract_skeleton

    row = {"model": name}
    start = time.perf_counter()
    try:
        scan = read_scan(data / name)
        sk = extract_skeleton(scan.points, scan.normals, faces=scan.faces, seed=seed)
    except SliceRigError as ex:
        return {**row, "refused": str(ex), "seconds": time.perf_counter() - start}
    except Exception as ex:  # the harness keeps going; a traceback is a bug to report
        return {**row, "crash": f"{type(ex).__name__}: {ex}", "seconds": time.perf_counter() - start}
    row.update(seconds=time.perf_counter() - start, points=len(scan.points),
               faces=0 if scan.faces is None else len(scan.faces), nodes=len(sk.nodes))
    path = out / f"{Path(name).stem}.json"
    write_skeleton_json(path, sk)
    row["json"] = str(path)
    if not picture:
        return row
    try:
        from .render import scatter_png, view_frame

        centre, rot = view_frame(scan.points)
        scatter_png(out / f"{Path(name).stem}.png", (scan.points - centre) @ rot.T, (sk.nodes - centre) @ rot.T,
                    sk.edges, view="side")
    except ImportError:
        pass  # no Pillow: no picture
    return row


def _score(args: list[str]) -> dict:
    proc = subprocess.run([sys.executable, str(SCORER), *args, "--json-only"], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _parts(edges: list, count: int) -> int:
    from .metrics import _components

    return _components(count, np.asarray(edges, np.int64).reshape(-1, 2))


def _scored(data: Path, mode: str, ref: str | None, name: str, done: dict) -> tuple[float | None, float | None, dict]:
    """(coverage, stray, scorer output) of one extraction `done[name]`."""
    row = done[name]
    if mode == "points":
        s = _score([row["json"], "--points-only", "--model", str(data / name)])
        return s.get("point_coverage"), s.get("skeleton_stray"), s
    if mode == "series":
        if "json" not in done[ref]:
            return None, None, {"error": "clean copy failed"}
        s = _score([row["json"], "--ref", done[ref]["json"], "--model", str(data / ref)])
        return s.get("coverage"), s.get("stray"), s
    extra = ["--ref-radius", "surface"] if mode == "surface" else []
    s = _score([row["json"], "--ref", str(data / ref), "--model", str(data / name), *extra])
    return s.get("coverage"), s.get("stray"), s


def _spread(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{np.median(values):.3f} ({min(values):.2f}-{max(values):.2f})"


def run(data: Path, out: Path, only: list[str] | None, jobs: int, seeds: list[int] = (0,)) -> tuple[str, list[dict]]:
    out.mkdir(parents=True, exist_ok=True)
    models = [m for m in MODELS if not only or any(o in m[0] for o in only)]
    names = sorted({m[0] for m in models} | {m[2] for m in models if m[1] == "series"})
    folders = {seed: out if seed == seeds[0] else out / f"seed{seed}" for seed in seeds}
    for folder in folders.values():
        folder.mkdir(parents=True, exist_ok=True)
    work = [(name, seed) for seed in seeds for name in names]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        results = list(pool.map(_extract, [data] * len(work), [folders[s] for _, s in work], [n for n, _ in work],
                                [s for _, s in work], [s == seeds[0] for _, s in work]))
    by_seed = {seed: {} for seed in seeds}
    for (name, seed), row in zip(work, results):
        by_seed[seed][name] = row
    done = by_seed[seeds[0]]
    lines = ["| model | points / faces | s | junctions / ends / parts | scored | coverage | stray | target | result |",
             "|---|--:|--:|---|---|--:|--:|---|---|"]
    rows = []
    for name, mode, ref, target in models:
        row = dict(done[name], mode=mode, ref=ref, target=target)
        rows.append(row)
        label = {"ref": f"vs {ref}", "surface": f"vs {ref} (surface radius)", "points": "own points",
                 "series": f"vs {ref}'s skeleton"}[mode]
        if "json" not in row:
            why = row.get("refused") or row.get("crash")
            verdict = "refused" if "refused" in row else "CRASH"
            lines.append(f"| {name} | | {row['seconds']:.1f} | | {label} | | | | {verdict}: {why[:90]} |")
            continue
        sk = json.loads(Path(row["json"]).read_text())
        degree = np.bincount(np.asarray(sk["edges"], np.int64).ravel(), minlength=len(sk["nodes"]))
        topo = f"{int((degree >= 3).sum())} / {int((degree == 1).sum())} / {_parts(sk['edges'], len(sk['nodes']))}"
        scores = [_scored(data, mode, ref, name, by_seed[seed]) for seed in seeds
                  if "json" in by_seed[seed].get(name, {})]
        s = scores[0][2]
        if mode in ("ref", "surface") and "error" not in s:
            topo += f" (ref {s.get('junctions_ref')} / {s.get('ends_ref')})"
        covs = [c for c, _, _ in scores if c is not None]
        strays = [t for c, t, _ in scores if c is not None]
        if not covs:
            lines.append(f"| {name} | | | {topo} | {label} | | | | score error: {s.get('error', '?')[:80]} |")
            continue
        cov, stray = float(np.median(covs)), float(np.median(strays))
        row.update(score=s, coverage=cov, stray=stray, coverages=covs, strays=strays,
                   failed_seeds=len(seeds) - len(covs))
        want = "" if target is None else f"cov >= {target:.2f}" + (f", stray <= {REF_STRAY:.2f}" if mode == "ref" else "")
        ok = target is None or (cov >= target and (mode != "ref" or stray <= REF_STRAY))
        row["pass"] = ok
        lost = f" ({row['failed_seeds']} seeds refused)" if row["failed_seeds"] else ""
        lines.append(f"| {name} | {row['points']} / {row['faces']} | {row['seconds']:.1f} | {topo} | {label} | "
                     f"{_spread(covs)} | {_spread(strays)} | {want} | {'—' if target is None else 'PASS' if ok else 'miss'}{lost} |")
    judged = [r for r in rows if r.get("target") is not None]
    passed = sum(bool(r.get("pass")) for r in judged)
    every = [by_seed[seed][n] for seed in seeds for n in names]
    lines += ["", f"{passed}/{len(judged)} in target{' (median over seeds ' + ', '.join(map(str, seeds)) + ')' if len(seeds) > 1 else ''}; "
              f"{sum('crash' in r for r in every)} crashes, {sum('refused' in r for r in every)} refusals."]
    return "\n".join(lines), rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m slice_rig.benchmarks.realdata", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DATA_DIR, help=f"folder of the real scans (default {DATA_DIR})")
    ap.add_argument("--out", type=Path, default=OUT_DIR / "real", help="skeletons and pictures (default benchmarks/out/real)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="only models whose file name contains NAME")
    ap.add_argument("--jobs", type=int, default=2, help="models extracted at once (default 2)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="extract every model once per seed; the table gives median (min-max) (default: 0)")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"Real scans skipped: {args.data} not found (it sits next to the repository, never inside it).")
        return 0
    if not SCORER.is_file():
        print(f"error: the scorer {SCORER} is missing", file=sys.stderr)
        return 2
    try:
        import scipy  # noqa: F401  (the scorer's k-d tree)
    except ImportError:
        print("error: the scorer needs scipy: pip install scipy", file=sys.stderr)
        return 2
    table, rows = run(args.data, args.out, args.only, args.jobs, args.seeds)
    print(table)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
