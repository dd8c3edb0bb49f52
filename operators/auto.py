# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import steps


class OBJECT_OT_slice_rig_auto(bpy.types.Operator):
    """Rig the selected scans in one go: extract the skeleton, build the armature and bind the weights"""

    bl_idname = "object.slice_rig_auto"
    bl_label = "Auto Rig"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context)

    def execute(self, context):
        settings = context.scene.slice_rig
        return steps.run(self, context, lambda progress: steps.auto(
            context, steps.candidates(context), settings, progress))
