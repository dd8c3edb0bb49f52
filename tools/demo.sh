#!/usr/bin/env bash
# The README's first command: rig a scan with Slice Rig, animate it and write
# out/<name>.blend, out/<name>.glb, out/rest.png and out/posed.png.
#   bash tools/demo.sh                    the built-in quadruped sample
#   bash tools/demo.sh SCAN [--out DIR]   a .ply/.obj/.stl/.glb/.off/.xyz scan
# Runs on Blender 5.3's bpy module (SLICE_RIG_SERIES=4.5 for 4.5 LTS); the environment
# is set up on first use by tools/env.sh. SLICE_RIG_PYTHON=/path/to/python uses an
# interpreter that already has bpy instead.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
if [ -n "${SLICE_RIG_PYTHON:-}" ]; then
  py="$SLICE_RIG_PYTHON"
  # the same import path the venvs get from their .pth: slice_rig -> this checkout
  mkdir -p "$SLICE_RIG_VENVS/path"
  ln -sfn "$SLICE_RIG_ROOT" "$SLICE_RIG_VENVS/path/slice_rig"
  export PYTHONPATH="$SLICE_RIG_VENVS/path${PYTHONPATH:+:$PYTHONPATH}"
else
  py="$(slice_rig_venv "${SLICE_RIG_SERIES:-5.3}")"
fi
# Relative SCAN and --out paths are taken from where the command was run.
exec "$py" -m slice_rig.pipeline.demo "$@"
