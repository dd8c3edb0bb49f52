#!/usr/bin/env bash
# Creates (once) and checks the two development environments:
#   .venv/bpy-4.5  Python 3.11 + bpy 4.5 LTS
#   .venv/bpy-5.3  Python 3.13 + bpy 5.3
# (each with pytest, pillow and dask[distributed] for the tests)
# Each venv gets a .pth entry so that `import slice_rig` resolves to this checkout
# (through the symlink .venv/path/slice_rig -> repository root).
# Source it: `source tools/env.sh`; it defines slice_rig_python VERSION.
set -euo pipefail

SLICE_RIG_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SLICE_RIG_VENVS="$SLICE_RIG_ROOT/.venv"

_find_python() {  # $1 = "3.11" or "3.13"
  local want="$1" cand
  for cand in "python$want" "$(command -v pyenv >/dev/null 2>&1 && ls -d "$(pyenv root)"/versions/"$want"*/bin/python 2>/dev/null | tail -n 1)"; do
    [ -n "$cand" ] || continue
    if command -v "$cand" >/dev/null 2>&1 || [ -x "$cand" ]; then
      if "$cand" -c "import sys; sys.exit(0 if '%d.%d' % sys.version_info[:2] == '$want' else 1)" 2>/dev/null; then
        echo "$cand"; return 0
      fi
    fi
  done
  return 1
}

# slice_rig_venv BLENDER_SERIES -> prints the venv's python, creating the venv when needed.
slice_rig_venv() {
  local series="$1" py bpy_spec venv
  case "$series" in
    4.5) py=3.11; bpy_spec='bpy==4.5.*' ;;
    5.3) py=3.13; bpy_spec='bpy==5.3.*' ;;
    *) echo "unknown Blender series $series (use 4.5 or 5.3)" >&2; return 2 ;;
  esac
  venv="$SLICE_RIG_VENVS/bpy-$series"
  if ! "$venv/bin/python" -c "import bpy, pytest, PIL, distributed" >/dev/null 2>&1; then
    local base
    base="$(_find_python "$py")" || { echo "Python $py is needed for bpy $series and was not found" >&2; return 1; }
    echo "setting up $venv (Python $py, $bpy_spec) ..." >&2
    "$base" -m venv "$venv" >&2
    "$venv/bin/python" -m pip install -q --disable-pip-version-check "$bpy_spec" pytest pillow "dask[distributed]" >&2
  fi
  mkdir -p "$SLICE_RIG_VENVS/path"
  ln -sfn "$SLICE_RIG_ROOT" "$SLICE_RIG_VENVS/path/slice_rig"
  local site
  site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  echo "$SLICE_RIG_VENVS/path" > "$site/slice_rig_checkout.pth"
  echo "$venv/bin/python"
}
