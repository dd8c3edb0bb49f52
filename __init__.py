# SPDX-License-Identifier: GPL-3.0-or-later
"""Slice Rig: curve-skeletons, armatures and weights for scans, from optimal cutting planes.

Importing the package never imports bpy: core/ runs with plain Python and numpy, and the
command line (`python -m slice_rig ...`) only reaches bpy for the commands that need it.
"""


def register() -> None:
    from . import operators, panels

    panels.register()
    operators.register()


def unregister() -> None:
    from . import operators, panels

    operators.unregister()
    panels.unregister()
