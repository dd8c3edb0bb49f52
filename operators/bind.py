# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import blender_io, steps


class OBJECT_OT_slice_rig_bind(bpy.types.Operator):
    """Weight every point to the armature's bones from its cutting slices, and deform the scan with the armature"""

    bl_idname = "object.slice_rig_bind"
    bl_label = "Bind"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context, lambda o: blender_io.our_armature(o) is not None,
                          "No Slice Rig armature yet: run Build Armature first")

    def execute(self, context):
        return steps.run(self, context, lambda progress: steps.bind(context, steps.candidates(context), progress))
