"""Sidebar panel, property groups and the add-on preferences (how new armatures look)."""

import bpy

from .main import VIEW3D_PT_slice_rig_advanced, VIEW3D_PT_slice_rig_main
from .preferences import SLICE_RIG_AP_preferences
from .properties import SLICE_RIG_PG_group, SLICE_RIG_PG_object, SLICE_RIG_PG_settings

# Property groups first: a group must be registered before a pointer or collection uses it.
classes = (
    SLICE_RIG_PG_settings,
    SLICE_RIG_PG_group,
    SLICE_RIG_PG_object,
    VIEW3D_PT_slice_rig_main,
    VIEW3D_PT_slice_rig_advanced,
    SLICE_RIG_AP_preferences,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    bpy.types.Scene.slice_rig = bpy.props.PointerProperty(type=SLICE_RIG_PG_settings)
    bpy.types.Object.slice_rig = bpy.props.PointerProperty(type=SLICE_RIG_PG_object)


def unregister() -> None:
    del bpy.types.Object.slice_rig
    del bpy.types.Scene.slice_rig
    _unregister_classes()
