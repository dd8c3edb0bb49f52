"""Blender operators (one per file, thin), the steps they share, and blender_io: the one
module that reads and writes Blender data."""

import bpy

from .auto import OBJECT_OT_slice_rig_auto
from .bind import OBJECT_OT_slice_rig_bind
from .bind_rigify import OBJECT_OT_slice_rig_bind_rigify
from .build import OBJECT_OT_slice_rig_build
from .extract import OBJECT_OT_slice_rig_extract
from .metarig import OBJECT_OT_slice_rig_metarig
from .rebind import OBJECT_OT_slice_rig_rebind
from .remove import OBJECT_OT_slice_rig_remove

classes = (
    OBJECT_OT_slice_rig_extract,
    OBJECT_OT_slice_rig_build,
    OBJECT_OT_slice_rig_bind,
    OBJECT_OT_slice_rig_rebind,
    OBJECT_OT_slice_rig_remove,
    OBJECT_OT_slice_rig_auto,
    OBJECT_OT_slice_rig_metarig,
    OBJECT_OT_slice_rig_bind_rigify,
)

register, unregister = bpy.utils.register_classes_factory(classes)
