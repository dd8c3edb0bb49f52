"""Sidebar panel, property groups and preferences."""

import bpy

classes: tuple = ()

register, unregister = bpy.utils.register_classes_factory(classes)
