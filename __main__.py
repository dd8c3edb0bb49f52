# SPDX-License-Identifier: GPL-3.0-or-later
"""Command line: `python -m slice_rig COMMAND ...`.

    skeleton IN OUT.json [--thickness K] [--angle-step DEG] [--allow-external]
        Curve-skeleton of a scan file (PLY, OFF, OBJ, STL, glTF, XYZ; faces are used) as JSON
        {"nodes": [[x,y,z],...], "edges": [[i,j],...], "radius": [...]}.
    skeleton IN... --out DIR [--scheduler ADDRESS|local:N] [--force] [--report FILE]
        The same for many scans, DIR/<stem>.json each; with --scheduler on a Dask cluster.
    rig INPUT... --out DIR [--jobs N] [--animate] [--up auto|x|y|z] [--scheduler ...] [--blender PATH]
        Rig scan files and folders headless through bpy or a Blender binary (pipeline/batch.py): writes
        DIR/<stem>.blend, .glb, .abc and .json per file, one progress line per file.

Commands that need Blender import bpy inside their handler only, so that this module
(and `import slice_rig`) never imports bpy. Exit status: 0 done, 1 some files of a batch
failed, 2 bad input or usage (the message starts with `error:`), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .core.errors import SliceRigError
from .pipeline.batch import add_arguments as batch_arguments
from .pipeline.cluster import add_arguments as cluster_arguments


def _cmd_skeleton(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .core.params import SkeletonParams
    from .core.pointio import check_output, read_scan, write_skeleton_json
    from .core.skeleton import extract_skeleton

    start = time.perf_counter()
    params = SkeletonParams()
    if args.thickness is not None:
        params = replace(params, thickness=args.thickness)
    if args.angle_step is not None:
        params = replace(params, angle_step=args.angle_step)
    params.check()  # before reading: a bad option or output fails at once
    if args.out is not None or args.scheduler is not None:
        return _skeletons(args, params)
    if len(args.input) != 2:
        raise SliceRigError("skeleton takes IN OUT.json, or IN... --out DIR (one <stem>.json per scan); "
                            f"got {len(args.input)} paths")
    args.input, args.output = args.input
    check_output(args.output, ".json")
    scan = read_scan(args.input, external=args.allow_external)
    skeleton = extract_skeleton(scan.points, scan.normals, params, faces=scan.faces)
    write_skeleton_json(args.output, skeleton)
    points = scan.points
    print(f"{args.input}: {len(points)} points -> {len(skeleton.nodes)} nodes, "
          f"{skeleton.junctions} junctions, {skeleton.ends} ends, "
          f"{time.perf_counter() - start:.2f} s (extraction {skeleton.seconds:.2f} s) -> {args.output}",
          file=sys.stderr)
    return 0


def _skeletons(args: argparse.Namespace, params) -> int:
    """`skeleton IN... --out DIR [--scheduler ...]`: DIR/<stem>.json per scan, as the Dask
    tasks of pipeline/cluster.py (`--scheduler`), else one after another here."""
    from dataclasses import asdict

    from .pipeline import batch, cluster

    if args.out is None:
        raise SliceRigError("--scheduler writes one <stem>.json per scan: give the folder with --out DIR")
    files = batch.collect(args.input)
    out_dir = Path(args.out).resolve()
    batch.check_out(files, out_dir, ())
    options = {"params": asdict(params), "external": args.allow_external}
    clash = batch.duplicate_stems(files)
    if clash:
        raise SliceRigError(next(iter(clash.values())) + ": give each scan its own name")
    if args.scheduler is not None:
        cluster.parse_scheduler(args.scheduler)
        return cluster.run("skeleton", files, out_dir, options, lambda p: [f"{p.stem}.json"], args.scheduler,
                           args.force, args.task_timeout or cluster.TIMEOUT, args.report)
    failed = 0
    for i, p in enumerate(files, 1):
        start = time.perf_counter()
        error = cluster.skeleton_file(p, out_dir / f"{p.stem}.json", options)
        failed += error is not None
        print(f"FAILED {p.name}: {error}" if error else f"[{i}/{len(files)}] {p.name}: ok, "
              f"{time.perf_counter() - start:.1f} s", flush=True)
    return 1 if failed else 0


def _cmd_rig(args: argparse.Namespace) -> int:
    # bpy is imported by pipeline.batch's worker processes only, never at the top of a module.
    from .pipeline import batch

    return batch.run(args.inputs, args.out, jobs=args.jobs, animate=args.animate, external=args.allow_external,
                     up=args.up, points_only=args.points_only, formats=args.formats, controls=args.controls,
                     scheduler=args.scheduler, force=args.force, task_timeout=args.task_timeout,
                     report_path=args.report, blender=args.blender)


def _parser() -> argparse.ArgumentParser:
    # `slice-rig` when pip installed the command, `python -m slice_rig` from a checkout
    prog = "slice-rig" if Path(sys.argv[0]).name == "slice-rig" else "python -m slice_rig"
    parser = argparse.ArgumentParser(prog=prog,
                                     description="Slice Rig: curve-skeletons of scans by optimal cutting planes.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.required = True

    sk = commands.add_parser("skeleton", help="point file -> curve-skeleton JSON",
                             description="Read a scan file (PLY, OFF, OBJ, STL, glTF, XYZ; a mesh's faces are sampled), extract its curve-skeleton "
                                         "and write it as JSON (nodes, edges, radius).")
    sk.add_argument("input", nargs="+", metavar="IN",
                    help="scan file (.ply .off .obj .stl .glb .gltf .xyz) and the OUT.json to write; with --out DIR, "
                         "scan files and folders, each written to DIR/<stem>.json")
    sk.add_argument("--out", metavar="DIR", help="write DIR/<stem>.json for every scan given")
    cluster_arguments(sk, "scans")
    sk.add_argument("--thickness", type=float, metavar="K",
                    help="slab thickness in point spacings of the level a slice is cut on (default 1.5)")
    sk.add_argument("--angle-step", type=float, metavar="DEG",
                    help="angle step of the plane sweeps in degrees (default: 5)")
    sk.add_argument("--allow-external", action="store_true",
                    help="read files the scan names outside its own folder (an OBJ's materials, glTF buffers)")
    sk.set_defaults(handler=_cmd_skeleton)

    rig = commands.add_parser("rig", help="scan files or folders -> rigged .blend, .glb and skeleton .json",
                              description="Rig each scan headless (Blender's bpy): Rig Selected in an empty factory "
                                          "scene, then write DIR/<stem>.blend, .glb, .abc (Alembic point cache) and .json (skeleton). "
                                          "Exit status 1 if any file failed.")
    batch_arguments(rig)
    rig.set_defaults(handler=_cmd_rig)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.handler(args)
    except SliceRigError as ex:
        print(f"error: {ex}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted; only complete output sets were kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
