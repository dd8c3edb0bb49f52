# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import blender_io, steps


class OBJECT_OT_slice_rig_metarig(bpy.types.Operator):
    """Write a Rigify metarig from the skeleton (spine, neck and head, tail, paws, arms, branches), ready for Rigify's Generate Rig"""

    bl_idname = "object.slice_rig_metarig"
    bl_label = "Rigify Metarig"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context, blender_io.has_skeleton, "No skeleton yet: run Extract Skeleton first")

    def execute(self, context):
        return steps.run(self, context, lambda progress: steps.write_metarig(
            context, steps.candidates(context), context.scene.slice_rig))
