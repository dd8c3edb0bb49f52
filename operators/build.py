# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import blender_io, steps


class OBJECT_OT_slice_rig_build(bpy.types.Operator):
    """Build an armature from the extracted skeleton: one chain of bones per branch, rolled to follow the tube"""

    bl_idname = "object.slice_rig_build"
    bl_label = "Build Armature"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context, blender_io.has_skeleton, "No skeleton yet: run Extract Skeleton first")

    def execute(self, context):
        settings = context.scene.slice_rig
        return steps.run(self, context, lambda progress: steps.build(
            context, steps.candidates(context), settings, progress))
