# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import steps
from .background import RunsInBackground


class OBJECT_OT_slice_rig_extract(RunsInBackground, bpy.types.Operator):
    """Find the curve-skeleton of the selected scans by optimal cutting planes, and show it as a wire preview"""

    bl_idname = "object.slice_rig_extract"
    bl_label = "Extract Skeleton"
    bl_options = {"REGISTER", "UNDO"}
    RIG = False

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context)
