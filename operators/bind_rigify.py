# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import blender_io, steps


class OBJECT_OT_slice_rig_bind_rigify(bpy.types.Operator):
    """Weight the scan to the DEF- bones of the rig Rigify generated from its metarig, from the stored slices, and deform it with that rig"""

    bl_idname = "object.slice_rig_bind_rigify"
    bl_label = "Bind to Rigify Rig"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context, lambda o: blender_io.rigify_rig(o) is not None,
                          "No generated rig yet: write the Rigify Metarig, then Generate Rig in its Armature properties")

    def execute(self, context):
        return steps.run(self, context, lambda progress: steps.bind_rigify(context, steps.candidates(context), progress))
