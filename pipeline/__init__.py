# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch drivers that run Blender (the bpy module) with the add-on: `python -m
slice_rig.pipeline.demo` rigs, poses and exports a scan without the Blender UI."""
