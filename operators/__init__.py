"""Blender operators (thin) and the one module that reads and writes Blender data."""

import bpy

classes: tuple = ()

register, unregister = bpy.utils.register_classes_factory(classes)
