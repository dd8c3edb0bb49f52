# SPDX-License-Identifier: GPL-3.0-or-later
"""Add-on preferences: only how new armatures look (a matter of taste, not of the scan).
Everything that shapes the rig is a scene setting in the sidebar instead."""

import bpy

# the extension's own package (bl_ext.<repo>.slice_rig installed, slice_rig from a checkout)
PACKAGE = __package__.rpartition(".")[0]

DISPLAY = (
    ("OCTAHEDRAL", "Octahedral", "Blender's default bone shape"),
    ("STICK", "Stick", "Thin sticks: the scan stays visible around the bones"),
    ("BBONE", "B-Bone", "Boxes"),
    ("ENVELOPE", "Envelope", "Envelope spheres"),
    ("WIRE", "Wire", "Lines only"),
)


class SLICE_RIG_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = PACKAGE

    bone_display: bpy.props.EnumProperty(
        name="Bone Display", items=DISPLAY, default="STICK",
        description="How the bones of a new Slice Rig armature are drawn (Armature > Viewport Display)")
    in_front: bpy.props.BoolProperty(
        name="Bones In Front", default=True,
        description="Draw new armatures in front of the scan, so bones inside a dense cloud stay visible")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "bone_display")
        layout.prop(self, "in_front")


def armature_look(context) -> tuple[str, bool]:
    """(display type, in front) for a new armature: the user's preference when Slice Rig
    is enabled as an add-on or extension, else the defaults (registered from a script)."""
    addon = context.preferences.addons.get(PACKAGE)
    prefs = addon.preferences if addon is not None else None
    if prefs is None:
        return DISPLAY[1][0], True
    return prefs.bone_display, prefs.in_front
