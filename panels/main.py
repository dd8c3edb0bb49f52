# SPDX-License-Identifier: GPL-3.0-or-later
"""The sidebar panel (View3D > Sidebar > Slice Rig)."""

import bpy

from .properties import ADVANCED


class VIEW3D_PT_slice_rig_main(bpy.types.Panel):
    """Turn a scan into a skeleton, an armature and vertex weights"""

    bl_label = "Slice Rig"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Slice Rig"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.slice_rig

        col = layout.column()
        col.prop(settings, "thickness")
        col.prop(settings, "angle_step")
        col.prop(settings, "bone_length")  # in local radii: the tooltip says so
        row = layout.row()
        row.use_property_split = False  # a checkbox with its label beside it, at any sidebar width
        row.prop(settings, "preserve_volume")
        row = layout.row()
        row.use_property_split = False
        row.prop(settings, "skin_surface")
        col = layout.column()
        col.prop(settings, "up_axis")
        col.prop(settings, "controls")

        layout.operator("object.slice_rig_auto", icon="ARMATURE_DATA")
        col = layout.column(align=True)
        col.operator("object.slice_rig_extract", icon="OUTLINER_DATA_CURVES")
        col.operator("object.slice_rig_build", icon="BONE_DATA")
        col.operator("object.slice_rig_bind", icon="GROUP_VERTEX")
        col.operator("object.slice_rig_rebind", icon="FILE_REFRESH")
        col.operator("object.slice_rig_remove", icon="TRASH")
        col = layout.column(align=True)
        col.operator("object.slice_rig_metarig", icon="OUTLINER_OB_ARMATURE")
        col.operator("object.slice_rig_bind_rigify", icon="CON_ARMATURE")

        obj = context.active_object
        if obj is not None:
            from ..operators.blender_io import source_of  # here: blender_io imports panels' preferences

            source = source_of(obj)  # the scan of our armature, preview or skin
            box = layout.box()
            box.use_property_split = False
            row = box.row()
            row.label(text=source.name, icon="OBJECT_DATA")
            row.label(text=source.slice_rig.bl_rna.properties["state"].enum_items[source.slice_rig.state].name)
            if source.slice_rig.armature is not None:
                box.label(text=f"Armature: {source.slice_rig.armature.name}", icon="ARMATURE_DATA")
            if source.slice_rig.state != "NONE":
                box.prop(source.slice_rig, "show_skeleton")
            if source.slice_rig.skin is not None:
                box.label(text=f"Skin: {source.slice_rig.skin.name}", icon="MESH_DATA")
            if source.slice_rig.metarig is not None:
                box.label(text=f"Metarig: {source.slice_rig.metarig.name}", icon="OUTLINER_OB_ARMATURE")


class VIEW3D_PT_slice_rig_advanced(bpy.types.Panel):
    """Finer control over the cutting planes and the skeleton tree"""

    bl_label = "Advanced"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Slice Rig"
    bl_parent_id = "VIEW3D_PT_slice_rig_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.slice_rig
        col = layout.column()
        for name in ADVANCED:
            col.prop(settings, name)
