#!/usr/bin/env bash
# The whole test suite, on Blender 4.5 LTS (bpy 4.5, Python 3.11) and Blender 5.3
# (bpy 5.3, Python 3.13). Sets up both environments on first use.
# Extra arguments go to pytest, e.g. `bash tools/test.sh -k tube`.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$SLICE_RIG_ROOT"
status=0
for series in ${SLICE_RIG_SERIES:-4.5 5.3}; do
  py="$(slice_rig_venv "$series")"
  echo "=== tests on Blender $series ($("$py" -c 'import bpy; print(bpy.app.version_string)' 2>/dev/null)) ==="
  "$py" -m pytest -q -p no:cacheprovider tests "$@" || status=$?
done
exit $status
