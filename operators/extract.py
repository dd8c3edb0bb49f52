# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import steps


class OBJECT_OT_slice_rig_extract(bpy.types.Operator):
    """Find the curve-skeleton of the selected scans by optimal cutting planes, and show it as a wire preview"""

    bl_idname = "object.slice_rig_extract"
    bl_label = "Extract Skeleton"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context)

    def execute(self, context):
        settings = context.scene.slice_rig
        return steps.run(self, context, lambda progress: steps.extract(
            context, steps.candidates(context), settings, progress))
