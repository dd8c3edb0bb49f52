# SPDX-License-Identifier: GPL-3.0-or-later
import bpy

from . import blender_io as io
from . import steps


def _has_rig(obj) -> bool:
    state = obj.slice_rig
    return state.role == "SOURCE" or state.armature is not None or state.skeleton is not None


class OBJECT_OT_slice_rig_remove(bpy.types.Operator):
    """Delete what Slice Rig made for the selected scans (armature, skeleton preview, its vertex groups and modifier); your own vertex groups and modifiers stay"""

    bl_idname = "object.slice_rig_remove"
    bl_label = "Remove Rig"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.mode == "OBJECT" and any(io.is_orphan(o) for o in context.selected_objects or ()):
            return True  # an armature or preview left behind by a deleted scan
        return steps.poll(cls, context, _has_rig, "Nothing to remove: the selection has no Slice Rig data")

    def execute(self, context):
        return steps.run(self, context, lambda progress: steps.remove(context, steps.candidates(context)))
