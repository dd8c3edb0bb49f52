# SPDX-License-Identifier: GPL-3.0-or-later
"""Command line: `python -m slice_rig COMMAND ...`.

    skeleton IN OUT.json [--thickness L] [--angle-step DEG]
        Curve-skeleton of a point file (PLY, OFF, OBJ, XYZ) as JSON
        {"nodes": [[x,y,z],...], "edges": [[i,j],...], "radius": [...]}.

Commands that need Blender import bpy inside their handler only, so that this module
(and `import slice_rig`) never imports bpy. Exit status: 0 done, 2 bad input or usage
(the message starts with `error:`), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import time


def _cmd_skeleton(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .core.params import SkeletonParams
    from .core.pointio import read_points, write_skeleton_json
    from .core.skeleton import extract_skeleton

    start = time.perf_counter()
    params = SkeletonParams()
    if args.thickness is not None:
        params = replace(params, thickness=args.thickness)
    if args.angle_step is not None:
        params = replace(params, angle_step=args.angle_step)
    params.check()  # before reading: a bad option fails at once
    points, normals = read_points(args.input)
    skeleton = extract_skeleton(points, normals, params)
    write_skeleton_json(args.output, skeleton)
    print(f"{args.input}: {len(points)} points -> {len(skeleton.nodes)} nodes, "
          f"{skeleton.junctions} junctions, {skeleton.ends} ends, "
          f"{time.perf_counter() - start:.2f} s (extraction {skeleton.seconds:.2f} s) -> {args.output}",
          file=sys.stderr)
    return 0


# Future commands go next to `skeleton` in _parser() and get a `_cmd_*` handler here:
#   rig IN.blend|IN.ply ...   (issue 4) skeleton -> armature + weights through bpy; import
#                             bpy (and ..operators) inside the handler, never at the top.
#   demo ...                  the built-in quadruped sample end to end.


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m slice_rig",
                                     description="Slice Rig: curve-skeletons of scans by optimal cutting planes.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.required = True

    sk = commands.add_parser("skeleton", help="point file -> curve-skeleton JSON",
                             description="Read a point file (PLY, OFF, OBJ, XYZ), extract its curve-skeleton "
                                         "and write it as JSON (nodes, edges, radius).")
    sk.add_argument("input", metavar="IN", help="point file: .ply, .off, .obj or .xyz")
    sk.add_argument("output", metavar="OUT.json", help="where to write the skeleton")
    sk.add_argument("--thickness", type=float, metavar="L",
                    help="slab thickness in scene units (default: automatic, from the point spacing)")
    sk.add_argument("--angle-step", type=float, metavar="DEG",
                    help="angle step of the plane sweeps in degrees (default: 5)")
    sk.set_defaults(handler=_cmd_skeleton)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .core.errors import SliceRigError

    args = _parser().parse_args(argv)
    try:
        return args.handler(args)
    except SliceRigError as ex:
        print(f"error: {ex}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
