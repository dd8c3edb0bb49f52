# SPDX-License-Identifier: GPL-3.0-or-later
"""The Slice Rig algorithm: numpy only, never bpy or mathutils.

The public names below are loaded on first use (PEP 562), so importing one submodule
(e.g. `slice_rig.core.errors` from the Blender glue) does not load the whole pipeline.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "SliceRigError": "errors",
    "Cancelled": "errors",
    "SkeletonParams": "params",
    "Skeleton": "skeleton",
    "extract_skeleton": "skeleton",
    "validate_points": "skeleton",
    "read_scan": "pointio",
    "write_ply": "pointio",
    "write_skeleton_json": "pointio",
    "make_sample": "samples",
    "quadruped_cloud": "samples",
    "SHAPES": "samples",
    "VARIANTS": "samples",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
