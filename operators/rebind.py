# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import steps


class OBJECT_OT_slice_rig_rebind(bpy.types.Operator):
    """Recompute the weights after editing the armature (moved, added, removed or renamed bones), from the stored slices, without extracting again"""

    bl_idname = "object.slice_rig_rebind"
    bl_label = "Rebind"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return steps.poll(cls, context, lambda o: o.slice_rig.state == "BOUND", "Not bound yet: use Bind first")

    def execute(self, context):
        return steps.run(self, context, lambda progress: steps.bind(
            context, steps.candidates(context), progress, rebind=True))
