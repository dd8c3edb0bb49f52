# SPDX-License-Identifier: GPL-3.0-or-later
"""Property groups: the rig settings (Scene.slice_rig) and the per-object rig state
(Object.slice_rig). Defaults come from SkeletonParams so that core and UI never drift."""

import dataclasses
import math

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..core.params import SkeletonParams

_DEFAULTS = SkeletonParams()
BONE_LENGTH_DEFAULT = 2.5


def _advanced(defaults: SkeletonParams) -> dict:
    """UI for the extractor's finer parameters, only for those SkeletonParams has (the
    core owns the list and the checks; a field without UI here keeps its default)."""
    have = {f.name for f in dataclasses.fields(SkeletonParams)}
    table = {
        "neighbours": lambda d: IntProperty(
            name="Neighbours", description="Points used to estimate normals and borders around each point",
            default=d, min=6, soft_max=64),
        "ball": lambda d: FloatProperty(
            name="Search Ball", description="Radius of the neighbourhood each cutting plane looks at, "
            "in local radii; larger holds wider cross-sections but is slower", default=d, min=2.2, max=12.0),
        "seed_spacing": lambda d: FloatProperty(
            name="Seed Spacing", description="Distance between the points whose cutting planes are searched, "
            "in local radii; smaller is denser and slower", default=d, min=0.1, max=3.0),
        "prune": lambda d: FloatProperty(
            name="Prune Twigs", description="Side branches shorter than this many junction radii are noise and removed",
            default=d, min=0.0, soft_max=10.0),
        "merge": lambda d: FloatProperty(
            name="Merge Joints", description="Junctions closer than this many local radii become one joint",
            default=d, min=0.0, soft_max=5.0),
        "smooth": lambda d: IntProperty(
            name="Smoothing", description="Smoothing passes along each skeleton chain",
            default=d, min=0, soft_max=100),
        "max_points": lambda d: IntProperty(
            name="Plane Points", description="Cutting planes are evaluated on at most this many "
            "representative points; more is slower", default=d, min=1, soft_max=200000),
    }
    return {name: make(getattr(defaults, name)) for name, make in table.items() if name in have}


ADVANCED = tuple(_advanced(_DEFAULTS))


def _decimal(value):
    """A float property's value to the 6 significant digits single precision holds."""
    return float(f"{value:.6g}") if isinstance(value, float) else value


class SLICE_RIG_PG_settings(bpy.types.PropertyGroup):
    """How skeletons, bones and weights are made for the objects of this scene."""

    __annotations__ = {
        "thickness": FloatProperty(
            name="Slice Thickness",
            description="Thickness of each cutting slab, in point spacings (of the resolution each part is cut at, "
                        "so one value suits every scan and every part of it)",
            default=_DEFAULTS.thickness, min=0.5, max=6.0, precision=2),
        "angle_step": FloatProperty(
            name="Angle Step",
            description="Angle between candidate cutting planes in both sweeps; smaller is slower and finer",
            default=math.radians(_DEFAULTS.angle_step), min=math.radians(0.5), max=math.radians(30.0),
            subtype="ANGLE"),
        "bone_length": FloatProperty(
            name="Bone Length",
            description="Target bone length, in local tube radii (a leg 4 cm thick with 2.5 gives 5 cm bones)",
            default=BONE_LENGTH_DEFAULT, min=0.5, max=50.0),
        "preserve_volume": BoolProperty(
            name="Preserve Volume",
            description="Skin with dual quaternions in Blender (bent joints keep their volume). Off by default: "
                        "glTF, FBX and game engines skin linearly, so with it on an exported pose no longer "
                        "matches Blender's",
            default=False),
        "up_axis": EnumProperty(
            name="Up Axis",
            description="Which way is up for the scan: the chains' names (legs reach the ground), the root on the "
                        "ground and the controls are read against it",
            items=(("AUTO", "Auto", "Z, unless another axis stands the skeleton on its legs far better (a "
                                    "four-legged scan imported lying or with another up axis)"),
                   ("Z", "Z", ""), ("NEG_Z", "-Z", ""), ("Y", "Y", ""), ("NEG_Y", "-Y", ""),
                   ("X", "X", ""), ("NEG_X", "-X", "")),
            default="AUTO"),
        "controls": EnumProperty(
            name="Controls",
            description="What the armature gets besides its deform bones",
            items=(("NONE", "Deform Only", "The deform skeleton and one root bone: pose the bones themselves"),
                   ("BASIC", "Basic Controls", "A control tree the deform bones follow: root, body, IK feet with "
                                               "knee poles, FK spine, neck, tail and branches; bone collections "
                                               "Controls, Deform and Mechanism (only Controls shown)")),
            default="NONE"),
        "skin_surface": BoolProperty(
            name="Skin Surface",
            description="For a scan without faces (a point cloud), also make a closed surface mesh over the points, "
                        "bound to the same bones: glTF, FBX, game engines and web viewers skin triangles, not points. "
                        "Exports use it; the points stay rigged too",
            default=True),
        **_advanced(_DEFAULTS),
    }

    @property
    def up(self) -> str:
        """The up direction for core.bones.skeleton_to_bones: "auto", "+z", "-y", ..."""
        return "auto" if self.up_axis == "AUTO" else ("-" if self.up_axis.startswith("NEG_") else "+") + \
            self.up_axis[-1].lower()

    def skeleton_params(self) -> SkeletonParams:
        """The extractor's parameters from these settings (SkeletonParams.check() judges them),
        each the decimal it was set to: Blender keeps floats in single precision (0.35 comes
        back as 0.3499999940, 5 degrees as 4.99999985), and the defaults must rig a scan as
        the command line's do."""
        values = {name: _decimal(getattr(self, name)) for name in ADVANCED}
        return SkeletonParams(
            thickness=_decimal(self.thickness),
            angle_step=_decimal(math.degrees(self.angle_step)),
            **values,
        )


class SLICE_RIG_PG_group(bpy.types.PropertyGroup):
    """One vertex group that Slice Rig wrote (the name is the bone's)."""


def _is_armature(self, obj) -> bool:
    return obj.type == "ARMATURE"


def _preview_shown(self) -> bool:
    return self.skeleton is not None


def _show_preview(self, value: bool) -> None:
    from ..operators import blender_io  # here: blender_io imports this package's preferences

    obj = self.id_data
    if value and self.skeleton is None and blender_io.has_skeleton(obj):
        blender_io.write_preview(bpy.context, obj, blender_io.load_skeleton(obj))
    elif not value:
        blender_io.remove_preview(obj)


class SLICE_RIG_PG_object(bpy.types.PropertyGroup):
    """What Slice Rig made for (or from) this object.

    The stored skeleton and slice correspondences live as ID-property arrays inside this
    group (see operators/blender_io.py): they are saved with the .blend and restored by
    undo, and Rebind uses them without extracting again."""

    role: EnumProperty(
        name="Role",
        items=(
            ("NONE", "None", "Not touched by Slice Rig"),
            ("SOURCE", "Scan", "A scan or mesh that Slice Rig rigs"),
            ("SKELETON", "Skeleton Preview", "The skeleton preview of a scan"),
            ("ARMATURE", "Armature", "The armature Slice Rig built for a scan"),
            ("SKIN", "Skin Surface", "The surface mesh Slice Rig made over a point scan, bound to its armature"),
            ("METARIG", "Rigify Metarig", "The Rigify metarig Slice Rig wrote from a scan's skeleton"),
            ("WIDGET", "Control Shape", "A custom shape of a control bone (linked to no scene)"),
        ),
        default="NONE",
    )
    state: EnumProperty(
        name="State",
        items=(
            ("NONE", "Not Rigged", "No skeleton yet"),
            ("EXTRACTED", "Skeleton", "Skeleton extracted"),
            ("BUILT", "Armature", "Armature built, not bound"),
            ("BOUND", "Bound", "Armature built and weights bound"),
        ),
        default="NONE",
    )
    source: PointerProperty(name="Source", type=bpy.types.Object,
                            description="The scan this skeleton or armature was made from")
    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                              description="The armature Slice Rig built for this object")
    skeleton: PointerProperty(name="Skeleton Preview", type=bpy.types.Object,
                              description="The skeleton preview object of this scan")
    show_skeleton: BoolProperty(name="Skeleton Preview", get=_preview_shown, set=_show_preview,
                                description="Show the extracted skeleton as thin orange tubes in front of the scan "
                                            "(it goes once the scan is bound: the armature shows the skeleton then)")
    skin: PointerProperty(name="Skin Surface", type=bpy.types.Object,
                          description="The surface mesh Slice Rig made over this point scan")
    metarig: PointerProperty(name="Rigify Metarig", type=bpy.types.Object, poll=_is_armature,
                             description="The Rigify metarig Slice Rig wrote from this object's skeleton")
    modifier: StringProperty(name="Modifier", description="Name of the Armature modifier Slice Rig added")
    parented: BoolProperty(name="Parented", description="Slice Rig parented this object to its armature")
    groups: CollectionProperty(type=SLICE_RIG_PG_group, name="Vertex Groups",
                               description="The vertex groups Slice Rig wrote; other groups are never touched")
