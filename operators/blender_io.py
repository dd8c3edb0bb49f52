# SPDX-License-Identifier: GPL-3.0-or-later
"""The one module that reads and writes Blender data. Everything else talks numpy.

Where things live:
- Points are read in world space from the original (undeformed) data of a mesh (with or
  without faces) or a Point Cloud object, with foreach_get into numpy buffers.
- The stored skeleton and slice correspondences are ID-property arrays inside the
  object's own property group (``obj.slice_rig["group_idx"]`` ...). ID properties are
  part of the object datablock, so they are saved in the .blend, restored by undo, copied
  with the object, and need no extra datablock; the arrays go in and out through the
  buffer protocol (no per-element Python). They are in world space together with the
  object's matrix at extraction, so a later move of the object is carried over.
- A new armature object sits unrotated at the middle of its bones (bone coordinates are
  float32: relative to a nearby origin they keep their precision however far the scan is
  from the world origin) and, when the scan has a parent of the user's, under that same
  parent, so moving the parent moves scan and rig together. A scan without a parent is
  parented to the armature with its world transform kept. The Armature modifier deforms
  in the scan's local space, which Blender maps through both world matrices: any rotation
  or non-uniform scale of the scan deforms correctly.
- The stored skeleton remembers a fingerprint of the points it was made from: Build and
  Bind refuse a skeleton whose points were edited since (same count, moved vertices).
- Vertex groups live in the mesh, so a mesh shared by several objects (linked duplicates)
  is refused for binding: its weights would be every object's.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..core.bones import Bones
from ..core.errors import SliceRigError
from ..panels.preferences import armature_look

MODIFIER_NAME = "Slice Rig"
WEIGHT_STEPS = 1024  # weights are written quantised to 1/1024: one add() call per value

_BONE_GROUP_KEY = "slice_rig_group"  # on each bone: the vertex group we wrote for it

# Roles of the objects Slice Rig makes for a scan (Object.slice_rig.source points back to it).
MADE = {"ARMATURE", "SKELETON", "SKIN", "METARIG"}

# Keys of the ID-property arrays inside Object.slice_rig.
_TREE = ("matrix", "nodes", "edges", "radius", "slice_centre", "slice_radius")
_STORED = _TREE + ("point_group", "group_ptr", "group_idx")
# stored before groups existed: the slices of each point (a point is its own group)
_PER_POINT = ("point_ptr", "point_idx")


def _has_point_clouds() -> bool:
    return getattr(bpy.types, "PointCloud", None) is not None


def source_types() -> set[str]:
    return {"MESH", "POINTCLOUD"} if _has_point_clouds() else {"MESH"}


def why_not_source(obj) -> str | None:
    """Why `obj` cannot be rigged, in words a user can act on; None when it can."""
    if obj.type not in source_types():
        kind = obj.type.replace("_", " ").title()
        return f"'{obj.name}' is a {kind}: select a mesh or point cloud (the scan)"
    if obj.mode != "OBJECT":
        return f"'{obj.name}' is in {obj.mode.replace('_', ' ').title()} Mode: switch to Object Mode first"
    return None


def why_not_bindable(obj) -> str | None:
    if obj.type == "POINTCLOUD":
        return (f"'{obj.name}' is a Point Cloud, which cannot hold vertex groups or an Armature modifier "
                "in Blender: convert it first (Object > Convert > Mesh), then bind")
    return why_shared(obj)


def why_deformed(obj) -> str | None:
    """Why the shape of `obj` on screen is not the one Slice Rig would rig: another rig's
    Armature modifier deforms it (a rigged character imported with its armature), or its
    shape keys move its vertices. Points are read from the mesh's own vertices (its Basis),
    so the new rig would fit a shape nobody sees, and its bones would pivot where the
    parts are not."""
    if obj.type != "MESH":
        return None
    ours = our_modifier(obj)
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None and (mod.show_viewport or mod.show_render) \
                and (ours is None or mod.name != ours.name):
            return (f"'{obj.name}' is already deformed by the armature '{mod.object.name}' (modifier '{mod.name}'), "
                    "and Slice Rig rigs the mesh's own undeformed vertices: the new rig would fit a shape you don't "
                    "see and both rigs would deform the mesh. To rig the shape as shown, apply that modifier first "
                    "(Modifier Properties > its menu > Apply); to rig the undeformed mesh, remove it or turn it off "
                    "in the viewport and in renders; then run again")
    key = _shaping_key(obj)
    if key is not None:
        return (f"'{obj.name}' is shaped by its shape key '{key}', and Slice Rig rigs the mesh's own vertices (its "
                "Basis): the rig would fit a shape you don't see. To rig the shape as shown, apply the keys first "
                "(Shape Keys menu > Apply All Shape Keys); to rig the Basis, set the keys to 0 or mute them; then "
                "run again")
    return None


def _shaping_key(obj) -> str | None:
    """The name of a shape key of `obj` that moves its vertices off the Basis as shown, or
    None: a relative key with a weight, unmuted, whose positions differ from its own
    relative key's (or the pinned one, with Shape Key Lock); any key of absolute ones."""
    keys = obj.data.shape_keys
    if keys is None or len(keys.key_blocks) < 2:
        return None
    blocks = list(keys.key_blocks)
    if not keys.use_relative:
        return blocks[1].name
    pinned = obj.show_only_shape_key
    for i, kb in enumerate(blocks):
        if kb == keys.reference_key or kb.mute:
            continue
        if (kb.value == 0.0 and not pinned) or (pinned and i != obj.active_shape_key_index):
            continue
        a = np.empty(len(kb.data) * 3, np.float32)
        b = np.empty_like(a)
        kb.data.foreach_get("co", a)
        kb.relative_key.data.foreach_get("co", b)
        if np.any(a != b):
            return kb.name
    return None


def why_shared(obj) -> str | None:
    """Why the weights of `obj` cannot be written or removed on their own: its mesh is
    shared with other objects (linked duplicates, Alt+D), and vertex groups live in the mesh."""
    if obj.type != "MESH":
        return None
    others = [o.name for o in bpy.data.objects if o.data == obj.data and o != obj]
    if not others:
        return None
    named = ", ".join(f"'{n}'" for n in sorted(others)[:3]) + (" ..." if len(others) > 3 else "")
    return (f"'{obj.name}' shares its mesh '{obj.data.name}' with {named} (linked duplicates): vertex groups live "
            "in the mesh, so its weights would be theirs too. Make it single-user first (Object > Relations > "
            "Make Single User > Object & Data), then run again")


def source_of(obj):
    """The scan an object belongs to: itself, or the source of our armature / preview
    (an orphan stands for itself)."""
    state = obj.slice_rig
    if state.role in MADE and not is_orphan(obj):
        return state.source
    return obj


def is_orphan(obj) -> bool:
    """Our armature, skeleton preview or skin whose scan is gone (deleted, or in no scene)."""
    state = obj.slice_rig
    return state.role in MADE and (state.source is None or not state.source.users_scene)


def remove_orphan(obj) -> None:
    """Delete an orphaned armature, preview or skin (and its data, once nothing else uses it)."""
    src = obj.slice_rig.source
    if src is not None:
        if src.slice_rig.armature == obj:
            src.slice_rig.armature = None
        if src.slice_rig.skeleton == obj:
            src.slice_rig.skeleton = None
        if src.slice_rig.skin == obj:
            src.slice_rig.skin = None
        if src.slice_rig.metarig == obj:
            src.slice_rig.metarig = None
    _delete(obj)


def _delete(obj) -> None:
    """Delete an object Slice Rig made, and its mesh or armature once nothing else uses it."""
    data = obj.data
    store = bpy.data.armatures if obj.type == "ARMATURE" else bpy.data.meshes
    bpy.data.objects.remove(obj)
    if data is not None and data.users == 0:
        store.remove(data)


def world_matrix(obj) -> np.ndarray:
    return np.array(obj.matrix_world, dtype=np.float64)


def _apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ matrix[:3, :3].T + matrix[:3, 3]


# ------------------------------------------------------------------------------ reading


def point_count(obj) -> int:
    data = obj.data
    return len(data.vertices) if obj.type == "MESH" else len(data.points)


def _local_co(obj) -> np.ndarray:
    """The object's own point coordinates (N,3) float32, as Blender stores them."""
    n = point_count(obj)
    co = np.empty(n * 3, dtype=np.float32)
    if obj.type == "MESH":
        obj.data.vertices.foreach_get("co", co)
    else:
        obj.data.attributes["position"].data.foreach_get("vector", co)
    return co.reshape(n, 3)


def read_points(obj) -> np.ndarray:
    """World-space points (N,3) float64 of a mesh / point cloud. Refuses coordinates whose
    float32 precision is coarser than the scan's sampling (vertices stored far from the
    object's origin: at 1e7 a float32 steps by 1)."""
    co = _local_co(obj)
    n = len(co)
    if n >= 2 and np.all(np.isfinite(co)):
        step = float(np.spacing(np.abs(co).max()))
        extent = float(np.ptp(co, axis=0).max())
        if extent / np.sqrt(n) < 4.0 * step:  # a surface's spacing against the float32 step
            raise SliceRigError(
                f"'{obj.name}': its vertices lie up to {float(np.abs(co).max()):.3g} from the object's origin, "
                f"where single-precision coordinates step by {step:.3g}, too coarse for a scan {extent:.3g} across: "
                "the points have lost their shape. Re-import the scan with its coordinates shifted near the origin "
                "(most scanners and importers offer an offset), then rig")
    return _apply(world_matrix(obj), co.astype(np.float64))


def fingerprint(obj) -> str:
    """A checksum of the object's own point coordinates (not its transform): equal when no
    vertex moved, different after any edit."""
    import zlib

    co = _local_co(obj)
    return f"{len(co)}:{zlib.crc32(co.tobytes()):08x}"


def read_faces(obj) -> np.ndarray | None:
    """A mesh's faces as triangles (F,3) of vertex indices, or None (no faces, a point
    cloud): the extractor samples them, so a coarse mesh still has rings to cut."""
    if obj.type != "MESH" or not len(obj.data.polygons):
        return None
    data = obj.data
    data.calc_loop_triangles()
    tris = np.empty(len(data.loop_triangles) * 3, dtype=np.int32)
    data.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3).astype(np.int64)


# ------------------------------------------------------------- stored skeleton and slices


@dataclass(frozen=True, eq=False)
class Stored:
    """The skeleton and slices of an object, in world space for its current transform."""

    nodes: np.ndarray
    edges: np.ndarray
    radius: np.ndarray
    slice_centre: np.ndarray
    slice_radius: np.ndarray
    point_group: np.ndarray
    group_ptr: np.ndarray
    group_idx: np.ndarray

    @property
    def n_points(self) -> int:
        return len(self.point_group)


def has_skeleton(obj) -> bool:
    group = obj.slice_rig
    keys = set(group.keys())
    return keys.issuperset(_STORED) or keys.issuperset(_TREE + _PER_POINT)


def store_skeleton(obj, skeleton) -> None:
    """Keep what Build and Rebind need: the tree, and the slices with their members."""
    if len(skeleton.group_idx) >= 2**31:
        raise SliceRigError(f"'{obj.name}': too many slice memberships to store ({len(skeleton.group_idx)}); "
                            "lower Plane Points")
    # removed first, never overwritten: assigning an array to an ID-property array keeps
    # the old length (Blender 4.5 and 5.3 copy into it in place), which truncated a new
    # skeleton of another size and crashed Blender on a longer one
    clear_skeleton(obj)
    group = obj.slice_rig
    group["fingerprint"] = fingerprint(obj)
    group["matrix"] = world_matrix(obj).ravel()
    group["nodes"] = np.ascontiguousarray(skeleton.nodes, dtype=np.float64).ravel()
    group["edges"] = np.ascontiguousarray(skeleton.edges, dtype=np.int32).ravel()
    group["radius"] = np.ascontiguousarray(skeleton.radius, dtype=np.float64)
    group["slice_centre"] = np.ascontiguousarray(skeleton.slice_centre, dtype=np.float64).ravel()
    group["slice_radius"] = np.ascontiguousarray(skeleton.slice_radius, dtype=np.float64)
    group["point_group"] = np.ascontiguousarray(skeleton.point_group, dtype=np.int32)
    group["group_ptr"] = np.ascontiguousarray(skeleton.group_ptr, dtype=np.int32)
    group["group_idx"] = np.ascontiguousarray(skeleton.group_idx, dtype=np.int32)


def _array(group, key, dtype, width=None) -> np.ndarray:
    # An empty ID-property array comes back as a plain list.
    value = group[key]
    a = np.asarray(value, dtype=dtype) if len(value) else np.zeros(0, dtype=dtype)
    return a.reshape(-1, width) if width else a


def load_skeleton(obj) -> Stored:
    """The stored skeleton, moved along if the object moved since extraction."""
    if not has_skeleton(obj):
        raise SliceRigError(f"'{obj.name}' has no skeleton yet: run Extract Skeleton first")
    g = obj.slice_rig
    try:  # arrays whose sizes do not fit their shapes are damaged like ones that disagree
        then = _array(g, "matrix", np.float64).reshape(4, 4)
        nodes = _array(g, "nodes", np.float64, 3)
        centre = _array(g, "slice_centre", np.float64, 3)
        edges = _array(g, "edges", np.int64, 2)
    except ValueError:
        raise _damaged(obj) from None
    radius = _array(g, "radius", np.float64)
    slice_radius = _array(g, "slice_radius", np.float64)
    now = world_matrix(obj)
    if not np.allclose(now, then, rtol=0, atol=1e-9):
        moved = now @ np.linalg.inv(then)
        scale = abs(np.linalg.det(moved[:3, :3])) ** (1 / 3)
        nodes, centre = _apply(moved, nodes), _apply(moved, centre)
        radius, slice_radius = radius * scale, slice_radius * scale
    if "point_group" in g:
        groups = _array(g, "point_group", np.int32), _array(g, "group_ptr", np.int64), _array(g, "group_idx", np.int32)
    else:
        ptr = _array(g, "point_ptr", np.int64)
        groups = np.arange(len(ptr) - 1, dtype=np.int32), ptr, _array(g, "point_idx", np.int32)
    stored = Stored(nodes, edges, radius, centre, slice_radius, *groups)
    if not _whole(stored):
        raise _damaged(obj)
    return stored


def _whole(s: Stored) -> bool:
    """Whether the stored arrays agree with each other (sizes, and indices in range)."""
    n, m, groups = len(s.nodes), len(s.slice_centre), len(s.group_ptr) - 1

    def within(a, size):
        return not len(a) or (int(a.min()) >= 0 and int(a.max()) < size)

    return (len(s.radius) == n and len(s.slice_radius) == m and groups >= 0 and within(s.edges, n)
            and int(s.group_ptr[-1]) == len(s.group_idx) and bool(np.all(np.diff(s.group_ptr) >= 0))
            and within(s.group_idx, m) and within(s.point_group, groups))


def _damaged(obj) -> SliceRigError:
    return SliceRigError(f"'{obj.name}': its stored skeleton is damaged (its arrays disagree in size; an earlier "
                         "Slice Rig wrote a second extraction into the first one's arrays): run Extract Skeleton "
                         "again")


def check_unchanged(obj, stored: Stored) -> None:
    """The stored slices still describe the object's points (skeletons stored before
    fingerprints existed are checked by their point count only)."""
    n = point_count(obj)
    if n != stored.n_points:
        raise SliceRigError(f"'{obj.name}' has {n} points now but had {stored.n_points} when its skeleton "
                            "was extracted: run Extract Skeleton again")
    then = obj.slice_rig.get("fingerprint")
    if then is not None and then != fingerprint(obj):
        raise SliceRigError(f"'{obj.name}' was edited since its skeleton was extracted (its points moved): "
                            "run Extract Skeleton again")


def clear_skeleton(obj) -> None:
    group = obj.slice_rig
    for key in (*_STORED, *_PER_POINT, "fingerprint"):
        if key in group:
            del group[key]


# ------------------------------------------------------------------------ new objects


def _link_visible(context, new_obj, like) -> None:
    """Link next to `like` (same collection); the scene's own collection if that one is
    hidden, since edit mode needs a visible object."""
    collection = like.users_collection[0] if like.users_collection else context.scene.collection
    collection.objects.link(new_obj)
    if not new_obj.visible_get(view_layer=context.view_layer) and collection != context.scene.collection:
        collection.objects.unlink(new_obj)
        context.scene.collection.objects.link(new_obj)


PREVIEW_COLOUR = (1.0, 0.45, 0.05, 1.0)  # orange: reads over a grey cloud and a grey background
PREVIEW_TUBE = 0.12  # the preview's tubes are this many of the skeleton's median radius thick


def write_preview(context, obj, stored: Stored):
    """The skeleton preview: a mesh of the skeleton tree (its first vertices and edges) and
    one loose vertex per slice centre, with the radius as a point attribute, drawn as thin
    orange tubes in front of everything (a Geometry Nodes modifier), never rendered."""
    remove_preview(obj)
    name = f"{obj.name}_skeleton"
    mesh = bpy.data.meshes.new(name)
    co = np.concatenate([stored.nodes, stored.slice_centre]).astype(np.float32)
    mesh.vertices.add(len(co))
    mesh.vertices.foreach_set("co", co.ravel())
    mesh.edges.add(len(stored.edges))
    mesh.edges.foreach_set("vertices", stored.edges.astype(np.int32).ravel())
    radius = mesh.attributes.new("radius", "FLOAT", "POINT")
    radius.data.foreach_set("value", np.concatenate([stored.radius, stored.slice_radius]).astype(np.float32))
    node = mesh.attributes.new("skeleton_node", "BOOLEAN", "POINT")
    node.data.foreach_set("value", np.arange(len(co)) < len(stored.nodes))
    mesh.update()
    preview = bpy.data.objects.new(name, mesh)
    preview.show_in_front = True
    preview.hide_render = True
    preview.slice_rig.role = "SKELETON"
    preview.slice_rig.source = obj
    thickness = PREVIEW_TUBE * float(np.median(stored.radius)) if len(stored.radius) else 0.0
    mod = preview.modifiers.new("Skeleton Tubes", "NODES")
    mod.node_group = _tubes(thickness)
    mesh.materials.append(_preview_material())
    _link_visible(context, preview, obj)
    obj.slice_rig.skeleton = preview
    return preview


def _tubes(radius: float):
    """Geometry Nodes: the mesh's edges as tubes of `radius`, with the mesh's material."""
    name = "Slice Rig Skeleton Tubes"
    group = bpy.data.node_groups.new(name, "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    to_curve = group.nodes.new("GeometryNodeMeshToCurve")
    profile = group.nodes.new("GeometryNodeCurvePrimitiveCircle")
    profile.inputs["Resolution"].default_value = 6
    profile.inputs["Radius"].default_value = radius
    to_mesh = group.nodes.new("GeometryNodeCurveToMesh")
    material = group.nodes.new("GeometryNodeSetMaterial")
    material.inputs["Material"].default_value = _preview_material()
    group.links.new(gin.outputs[0], to_curve.inputs["Mesh"])
    group.links.new(to_curve.outputs["Curve"], to_mesh.inputs["Curve"])
    group.links.new(profile.outputs["Curve"], to_mesh.inputs["Profile Curve"])
    group.links.new(to_mesh.outputs["Mesh"], material.inputs["Geometry"])
    group.links.new(material.outputs["Geometry"], gout.inputs[0])
    return group


def _preview_material():
    name = "Slice Rig Skeleton"
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
        mat.diffuse_color = PREVIEW_COLOUR  # Solid shading's colour
    return mat


def remove_preview(obj) -> None:
    """The skeleton preview goes (also once the scan is bound: the armature shows the
    skeleton then, the preview would not follow a pose and no exporter should meet it;
    the Skeleton Preview toggle brings it back)."""
    preview = obj.slice_rig.skeleton
    if preview is not None and preview.slice_rig.role == "SKELETON" and preview.slice_rig.source == obj:
        group = preview.modifiers[0].node_group if preview.modifiers and preview.modifiers[0].type == "NODES" else None
        _delete(preview)
        if group is not None and group.users == 0:
            bpy.data.node_groups.remove(group)
    obj.slice_rig.skeleton = None


# ------------------------------------------------------------------------ skin surface


def wants_skin(obj, settings) -> bool:
    """A skin surface is made for a mesh without faces (a point scan) when the setting is on."""
    return bool(settings.skin_surface) and obj.type == "MESH" and not len(obj.data.polygons)


def our_skin(obj):
    skin = obj.slice_rig.skin
    if skin is not None and skin.slice_rig.role == "SKIN" and skin.slice_rig.source == obj:
        return skin
    return None


def read_skin(skin) -> np.ndarray:
    """World-space vertices of a skin surface (its original data, not the deformed)."""
    return _apply(world_matrix(skin), _local_co(skin).astype(np.float64))


def triangle_mesh(name: str, vertices: np.ndarray, tris: np.ndarray):
    """A new mesh of these vertices and triangles, written in bulk."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.asarray(vertices, np.float32).ravel())
    mesh.loops.add(3 * len(tris))
    mesh.loops.foreach_set("vertex_index", np.asarray(tris, np.int32).ravel())
    mesh.polygons.add(len(tris))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(tris), 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(tris), 3, np.int32))
    mesh.update()
    return mesh


def write_skin(context, obj, vertices: np.ndarray, tris: np.ndarray):
    """The closed surface (world-space vertices, outward triangles) of point scan `obj` as
    a mesh object beside it, with the scan's parent and transform, smooth-shaded; it
    replaces an earlier one. Bind it with `write_weights` after the scan."""
    remove_skin(obj)
    name = f"{obj.name}_skin"
    mesh = triangle_mesh(name, _apply(np.linalg.inv(world_matrix(obj)), np.asarray(vertices, np.float64)), tris)
    mesh.shade_smooth()
    skin = bpy.data.objects.new(name, mesh)
    skin.slice_rig.role = "SKIN"
    skin.slice_rig.source = obj
    _link_visible(context, skin, obj)
    skin.parent, skin.parent_type = obj.parent, obj.parent_type
    if obj.parent_type == "BONE":
        skin.parent_bone = obj.parent_bone
    skin.matrix_parent_inverse = obj.matrix_parent_inverse.copy()
    skin.matrix_basis = obj.matrix_basis.copy()
    obj.slice_rig.skin = skin
    return skin


def remove_skin(obj) -> None:
    skin = our_skin(obj)
    if skin is not None:
        _delete(skin)
    obj.slice_rig.skin = None


# --------------------------------------------------------------------------- armature


def our_armature(obj):
    arm = obj.slice_rig.armature
    if arm is not None and arm.slice_rig.role == "ARMATURE" and arm.slice_rig.source == obj:
        return arm
    return None


def check_bones(name: str, bones: Bones) -> None:
    """What Blender would reject or silently drop, found before anything is written."""
    if len(bones.names) == 0:
        raise SliceRigError(f"'{name}': the skeleton gave no bones (too short for the bone length?); "
                            "lower Bone Length or extract again")
    length = np.linalg.norm(np.asarray(bones.tail) - np.asarray(bones.head), axis=1)
    if np.any(~np.isfinite(length)) or np.any(length < 1e-6):
        bad = bones.names[int(np.argmin(np.where(np.isfinite(length), length, -1.0)))]
        raise SliceRigError(f"'{name}': bone '{bad}' has no length; extract again with other settings")
    if len(set(bones.names)) != len(bones.names):
        raise SliceRigError(f"'{name}': the bones have duplicate names")
    long_names = [n for n in bones.names if len(n.encode("utf-8")) > 63]
    if long_names:
        raise SliceRigError(f"'{name}': bone name '{long_names[0]}' is longer than Blender's 63 bytes")


def _in_edit_mode(context, arm):
    """Enter edit mode on `arm` alone; returns a function that restores the selection."""
    view_layer = context.view_layer
    active = view_layer.objects.active
    selected = [o for o in view_layer.objects if o.select_get(view_layer=view_layer)]
    hidden = arm.hide_get(view_layer=view_layer)
    for o in selected:
        o.select_set(False, view_layer=view_layer)
    arm.hide_set(False, view_layer=view_layer)
    arm.select_set(True, view_layer=view_layer)
    view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")

    def restore():
        bpy.ops.object.mode_set(mode="OBJECT")
        arm.select_set(False, view_layer=view_layer)
        arm.hide_set(hidden, view_layer=view_layer)
        for o in selected:
            o.select_set(True, view_layer=view_layer)
        view_layer.objects.active = active

    return restore


def why_not_editable(context, obj) -> str | None:
    """Edit mode needs our armature visible in this view layer."""
    arm = our_armature(obj)
    if arm is None:
        return None
    view_layer = context.view_layer
    if arm.name not in view_layer.objects:
        return f"'{arm.name}' (the armature of '{obj.name}') is not in this view layer: link it back or remove the rig"
    if not arm.hide_get(view_layer=view_layer) and not arm.visible_get(view_layer=view_layer):
        return f"'{arm.name}' (the armature of '{obj.name}') is in a hidden collection: show it first"
    return None


def build_armature(context, obj, bones: Bones):
    """Create (or refill, keeping the object, its animation and its parenting) the armature
    of `obj`, with `bones` given in world space."""
    arm = our_armature(obj)
    if arm is not None:
        clear_controls(context, arm)
    if arm is None:
        name = f"{obj.name}_rig"
        arm = bpy.data.objects.new(name, bpy.data.armatures.new(name))
        arm.data.display_type, arm.show_in_front = armature_look(context)
        arm.slice_rig.role = "ARMATURE"
        arm.slice_rig.source = obj
        _link_visible(context, arm, obj)
        obj.slice_rig.armature = arm
        ends = np.concatenate([np.asarray(bones.head), np.asarray(bones.tail)])
        middle = 0.5 * (ends.min(axis=0) + ends.max(axis=0))
        if obj.parent is not None:  # the user's parent: the rig moves with it, like the scan
            arm.parent, arm.parent_type = obj.parent, obj.parent_type
            if obj.parent_type == "BONE":
                arm.parent_bone = obj.parent_bone
        arm.matrix_world = Matrix.Translation(Vector(middle))
    _fill(context, arm, bones.names, bones.head, bones.tail, bones.parent, bones.connected, bones.z_axis, bones.deform)
    return arm


def _fill(context, arm, names, head, tail, parent, connected, z_axis, deform) -> list[str]:
    """Replace the armature's bones by these (world space; parent -1 for none); returns
    the names Blender gave them."""
    head, tail, z_axis = _in_armature(arm, head, tail, z_axis)
    restore = _in_edit_mode(context, arm)
    try:
        edit_bones = arm.data.edit_bones
        for eb in list(edit_bones):
            edit_bones.remove(eb)
        created = []
        for name, h, t in zip(names, head, tail):
            eb = edit_bones.new(name)
            eb.head, eb.tail = Vector(h), Vector(t)
            created.append(eb.name)
        for i, name in enumerate(created):
            eb = edit_bones[name]
            p = int(parent[i])
            if p >= 0:
                eb.parent = edit_bones[created[p]]
                eb.use_connect = bool(connected[i])
            eb.use_deform = bool(deform[i])
            eb.align_roll(Vector(z_axis[i]))
    finally:
        restore()
    return created


def _in_armature(arm, head, tail, z_axis):
    """World-space bone heads, tails and Z axes in the armature's own space."""
    to_arm = np.linalg.inv(world_matrix(arm))
    return _apply(to_arm, np.asarray(head)), _apply(to_arm, np.asarray(tail)), np.asarray(z_axis) @ to_arm[:3, :3].T


COLLECTIONS = ("Controls", "Deform", "Mechanism")  # of an armature with controls; only Controls shown


def write_controls(context, arm, controls) -> None:
    """Add a core.controls.Controls tree (world space) to the armature just built: the
    bones, Copy Transforms on the deform bones, IK with pole targets, bone collections
    and custom shapes (widget meshes kept out of every scene, so no exporter sees them)."""
    head, tail, z_axis = _in_armature(arm, controls.head, controls.tail, controls.z_axis)
    restore = _in_edit_mode(context, arm)
    try:
        edit_bones = arm.data.edit_bones
        for i, name in enumerate(controls.names):
            eb = edit_bones.new(name)
            eb.head, eb.tail = Vector(head[i]), Vector(tail[i])
            eb.use_deform = False
        for i, name in enumerate(controls.names):
            eb = edit_bones[name]
            if controls.parent[i]:
                eb.parent = edit_bones[controls.parent[i]]
            eb.align_roll(Vector(z_axis[i]))
    finally:
        restore()
    data = arm.data
    for name in COLLECTIONS:
        coll = data.collections.get(name) or data.collections.new(name)
        coll.is_visible = name == "Controls"
    deform, made = data.collections["Deform"], set(controls.names)
    for bone in data.bones:
        if bone.name not in made:
            deform.assign(bone)
    for name, coll in zip(controls.names, controls.collection):
        data.collections[coll].assign(data.bones[name])
    pose = arm.pose.bones
    for bone, source in controls.copy.items():
        con = pose[bone].constraints.new("COPY_TRANSFORMS")
        con.name, con.target, con.subtarget = "Slice Rig control", arm, source
    for ik in controls.ik:
        con = pose[ik["bone"]].constraints.new("IK")
        con.name, con.target, con.subtarget = "Slice Rig IK", arm, ik["target"]
        con.pole_target, con.pole_subtarget, con.pole_angle = arm, ik["pole"], ik["pole_angle"]
        con.chain_count = ik["chain_count"]
    shapes = {}
    for name, shape, size in zip(controls.names, controls.shape, controls.size):
        if not shape:
            continue
        if shape not in shapes:
            shapes[shape] = _widget(arm, shape)
        pb = pose[name]
        pb.custom_shape = shapes[shape]
        pb.use_custom_shape_bone_size = False
        pb.custom_shape_scale_xyz = (size, size, size)
        data.bones[name].show_wire = True


def _widget(arm, shape: str):
    """A unit wire shape (radius 1, around the bone's Y axis), linked to no scene."""
    name = f"WGT-{arm.name}-{shape}"
    old = bpy.data.objects.get(name)
    if old is not None and old.slice_rig.role == "WIDGET":
        return old
    a = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    circle_xz = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], 1)
    if shape == "circle":
        verts, loops = circle_xz, [circle_xz]
    elif shape == "square":
        verts = np.array([[1.0, 0, 1], [-1, 0, 1], [-1, 0, -1], [1, 0, -1]])
        loops = [verts]
    else:  # sphere: three great circles
        loops = [circle_xz, np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1),
                 np.stack([np.zeros_like(a), np.cos(a), np.sin(a)], 1)]
        verts = np.concatenate(loops)
    edges, start = [], 0
    for loop in loops:
        k = len(loop)
        edges += [(start + j, start + (j + 1) % k) for j in range(k)]
        start += k
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in verts], edges, [])
    obj = bpy.data.objects.new(name, mesh)
    obj.slice_rig.role = "WIDGET"
    obj.slice_rig.source = arm
    return obj


def _remove_widgets(arm) -> None:
    for pb in arm.pose.bones:
        shape = pb.custom_shape
        if shape is not None and shape.slice_rig.role == "WIDGET":
            pb.custom_shape = None
            if shape.users == 0:
                _delete(shape)


def clear_controls(context, arm) -> None:
    """An armature about to be refilled loses its collections and widgets too."""
    _remove_widgets(arm)
    for name in COLLECTIONS:
        coll = arm.data.collections.get(name)
        if coll is not None:
            arm.data.collections.remove(coll)


def read_bones(arm) -> Bones:
    """The armature's bones as they are now (after the user's edits), in world space."""
    bones = arm.data.bones
    names = [b.name for b in bones]
    index = {name: i for i, name in enumerate(names)}
    m = world_matrix(arm)
    head = np.array([b.head_local for b in bones], dtype=np.float64).reshape(-1, 3)
    tail = np.array([b.tail_local for b in bones], dtype=np.float64).reshape(-1, 3)
    z_axis = np.array([b.matrix_local.col[2][:3] for b in bones], dtype=np.float64).reshape(-1, 3)
    parent = np.array([index[b.parent.name] if b.parent else -1 for b in bones], dtype=np.int64)
    connected = np.array([b.use_connect for b in bones], dtype=bool)
    deform = np.array([b.use_deform for b in bones], dtype=bool)
    chain = np.where(deform, _chains(parent, connected), -1)
    z_axis = z_axis @ m[:3, :3].T
    z_axis /= np.maximum(np.linalg.norm(z_axis, axis=1, keepdims=True), 1e-12)
    return Bones(names=tuple(names), head=_apply(m, head), tail=_apply(m, tail), parent=parent,
                 connected=connected, z_axis=z_axis, chain=chain, deform=deform)


def _chains(parent: np.ndarray, connected: np.ndarray) -> np.ndarray:
    """Chain id per bone: a connected bone that is its parent's only child continues the
    parent's chain."""
    children = np.bincount(parent[parent >= 0], minlength=len(parent))
    chain = np.full(len(parent), -1, dtype=np.int64)
    next_id = 0
    for i in range(len(parent)):  # Blender lists parents before their children
        p = parent[i]
        if p >= 0 and connected[i] and children[p] == 1 and chain[p] >= 0:
            chain[i] = chain[p]
        else:
            chain[i] = next_id
            next_id += 1
    return chain


def remove_armature(obj) -> None:
    arm = our_armature(obj)
    unparent(obj)
    if arm is not None:
        _remove_widgets(arm)
        _delete(arm)
    obj.slice_rig.armature = None


# ------------------------------------------------------------------------------ binding


def our_groups(obj) -> set[str]:
    """Names of the vertex groups Slice Rig wrote. Renaming a bone makes Blender rename its
    vertex group too, so each bone also remembers the group it was given: a recorded
    group that vanished while its bone's new name appeared is still ours."""
    names = {item.name for item in obj.slice_rig.groups}
    arm = our_armature(obj)
    if arm is not None:
        for bone in arm.data.bones:
            wrote = bone.get(_BONE_GROUP_KEY)
            if wrote in names and wrote not in obj.vertex_groups and bone.name in obj.vertex_groups:
                names.add(bone.name)
    return names


def check_groups(obj, names) -> None:
    """A vertex group of the user's with a bone's name would be overwritten: refuse."""
    ours = our_groups(obj)
    clash = [n for n in names if n in obj.vertex_groups and n not in ours]
    if clash:
        raise SliceRigError(f"'{obj.name}' already has vertex group(s) {', '.join(clash[:5])} of its own, "
                            "named like the new bones: rename them, then bind again")


def remove_weights(obj) -> None:
    """Our Armature modifier and our vertex groups; the user's stay."""
    mod = our_modifier(obj)
    if mod is not None:
        obj.modifiers.remove(mod)
    obj.slice_rig.modifier = ""
    if obj.type == "MESH":
        for name in our_groups(obj):
            group = obj.vertex_groups.get(name)
            if group is not None:
                obj.vertex_groups.remove(group)
    obj.slice_rig.groups.clear()


def our_modifier(obj):
    if obj.type != "MESH":
        return None
    name = obj.slice_rig.modifier
    mod = obj.modifiers.get(name) if name else None
    if mod is not None and mod.type == "ARMATURE":
        return mod
    return None


def deforming(bones: Bones) -> list[str]:
    """Names of the bones that get a vertex group (control bones such as the root do not)."""
    return [name for name, d in zip(bones.names, bones.deform) if d]


def write_weights(obj, arm, bones: Bones, bone_of: np.ndarray, weight: np.ndarray,
                  preserve_volume: bool = False) -> None:
    """Vertex groups named after the deforming bones, written in bulk: per bone and per
    quantised weight one `add(indices, w, 'REPLACE')`, never a per-vertex loop; then our
    Armature modifier at the end of the stack (linear skinning, as every exporter and
    engine skins, unless `preserve_volume`) and the parenting. One bone's entries are
    gathered at a time, so five million points never need a table of all of them."""
    remove_weights(obj)
    names = bones.names
    level = np.rint(np.asarray(weight, dtype=np.float32) * np.float32(WEIGHT_STEPS)).astype(np.int16)
    groups = {}
    for name in deforming(bones):
        groups[name] = obj.vertex_groups.new(name=name)
        obj.slice_rig.groups.add().name = groups[name].name
        if name in arm.data.bones:
            arm.data.bones[name][_BONE_GROUP_KEY] = groups[name].name
    for b in np.flatnonzero(np.asarray(bones.deform, bool)):
        vert, col = np.nonzero((bone_of == b) & (level > 0))
        if not len(vert):
            continue
        q = level[vert, col]
        order = np.argsort(q, kind="stable")  # vertices ascending within each weight
        q, vert = q[order], vert[order]
        starts = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
        for s, e in zip(starts, np.r_[starts[1:], len(q)]):
            groups[names[b]].add(vert[s:e].tolist(), int(q[s]) / WEIGHT_STEPS, "REPLACE")

    mod = obj.modifiers.new(MODIFIER_NAME, "ARMATURE")
    mod.object = arm
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mod.use_deform_preserve_volume = preserve_volume
    obj.slice_rig.modifier = mod.name
    parent_to(obj, arm)


def parent_to(obj, arm) -> None:
    """Parent to the armature with the world transform kept, unless the user parented it."""
    if obj.parent is None:
        world = obj.matrix_world.copy()
        obj.parent = arm
        obj.matrix_parent_inverse = arm.matrix_world.inverted()
        obj.matrix_world = world
        obj.slice_rig.parented = True


def unparent(obj) -> None:
    """Undo our parenting (to our armature, or to the Rigify rig it was bound to)."""
    if obj.slice_rig.parented and obj.parent is not None and obj.parent.type == "ARMATURE":
        world = obj.matrix_world.copy()
        obj.parent = None
        obj.matrix_world = world
    obj.slice_rig.parented = False


def remove_all(obj) -> None:
    """Everything Slice Rig made for `obj`; the object and the user's data stay."""
    remove_skin(obj)
    remove_weights(obj)
    remove_armature(obj)
    remove_metarig(obj)
    remove_preview(obj)
    clear_skeleton(obj)


# ------------------------------------------------------------------------------ Rigify


def rigify_enabled() -> bool:
    """Rigify registers `rigify_type` on pose bones when it is enabled."""
    return hasattr(bpy.types.PoseBone, "rigify_type")


def our_metarig(obj):
    meta = obj.slice_rig.metarig
    return meta if meta is not None and meta.type == "ARMATURE" and meta.slice_rig.source == obj else None


def rigify_rig(obj):
    """The rig Rigify generated from `obj`'s metarig, or None."""
    meta = our_metarig(obj)
    rig = getattr(meta.data, "rigify_target_rig", None) if meta is not None else None
    return rig if rig is not None and rig.type == "ARMATURE" and rig.users_scene else None


def write_metarig(context, obj, meta) -> object:
    """Create (or refill) `META-<scan>` from a core.metarig.MetaRig in world space: the
    bones, their rolls, and each chain's rigify_type and parameters."""
    arm = our_metarig(obj)
    if arm is None:
        name = f"META-{obj.name}"  # Rigify names the rig it generates RIG-<scan>
        arm = bpy.data.objects.new(name, bpy.data.armatures.new(name))
        arm.show_in_front = True
        arm.slice_rig.role = "METARIG"
        arm.slice_rig.source = obj
        _link_visible(context, arm, obj)
        obj.slice_rig.metarig = arm  # at the origin: Rigify generates its rig from the bones' local coordinates
    created = _fill(context, arm, meta.names, meta.head, meta.tail, meta.parent, meta.connected, meta.z_axis,
                    np.ones(len(meta.names), bool))
    for name, rig_type, params in zip(created, meta.rigify_type, meta.params):
        pb = arm.pose.bones[name]
        pb.rigify_type = rig_type
        for key, value in params.items():
            setattr(pb.rigify_parameters, key, value)
    return arm


def remove_metarig(obj) -> None:
    meta = our_metarig(obj)
    if meta is not None:
        _delete(meta)
    obj.slice_rig.metarig = None
    obj.slice_rig.state = "NONE"
    obj.slice_rig.role = "NONE"

