# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import steps
from .background import RunsInBackground


class OBJECT_OT_slice_rig_auto(RunsInBackground, bpy.types.Operator):
    """Rig the selected scans in one go: extract the skeleton, build the armature and bind the weights"""

    bl_idname = "object.slice_rig_auto"
    bl_label = "Rig Selected"
    bl_options = {"REGISTER", "UNDO"}
    RIG = True

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context)
