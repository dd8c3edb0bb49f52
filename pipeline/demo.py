# SPDX-License-Identifier: GPL-3.0-or-later
"""The demo: rig a scan with one click, animate it, and write what a user would keep.

    python -m slice_rig.pipeline.demo [SCAN] [--out DIR]      (bash tools/demo.sh [SCAN])

Without SCAN the built-in quadruped sample (20 000 points) is used. SCAN may be .ply,
.obj, .stl, .glb/.gltf (Blender's importers) or .off, .xyz, .pts, .txt, .asc (Slice Rig's
reader: a mesh with the file's faces, or vertex-only). The add-on is registered in this process, Rig Selected runs
through bpy.ops like a click in the sidebar (with basic controls unless --controls none),
then the legs trot, the tail wags and the head turns over a 24-frame cycle. Written to
DIR (default ./out):

- <name>.blend  the scene: scan, armature (and its controls), the action; a point scan
                (no faces) also has its skin surface, a closed mesh over the points bound
                to the same bones (Rig Selected's "Skin Surface");
- <name>.glb    glTF binary with the skinned mesh and the animation: the scan's own mesh,
                or a point scan's skin surface (engines and web viewers skin triangles,
                never points). With --points-only a point scan has no skin and goes out
                as splats: a small triangle per point, weighted like the point, which
                three.js and the engines skin (none of them skins a POINTS primitive);
- <name>.abc    Alembic cache of the same mesh as posed at every frame of the cycle, the
                rig baked in, for tools that take no skinned glTF;
- rest.png, posed.png  Workbench renders with an auto-framed camera. With --points-only
                the loose vertices would not render, so the scan gets a display-only
                Geometry Nodes modifier ("Mesh to Points", small spheres) after the
                exports, which stays in the .blend (remove it before exporting the
                points yourself: the glTF exporter drops the skin of such a mesh).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..core.controls import CTRL
from ..core.errors import SliceRigError
from ..core.pointio import SUFFIXES

IMPORTERS = {".ply": "ply", ".obj": "obj", ".stl": "stl", ".glb": "gltf", ".gltf": "gltf"}
# the rest of what core/pointio reads comes in as a vertex-only mesh
POINT_FILES = set(SUFFIXES) - set(IMPORTERS)
CYCLE = 24  # frames of one walk cycle (1 s at 24 fps)
LEG_SWING = math.radians(25.0)
TAIL_WAG = math.radians(40.0)
HEAD_TURN = math.radians(15.0)
BRANCH_SWAY = math.radians(10.0)


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m slice_rig.pipeline.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("scan", nargs="?", help="scan file (default: the built-in quadruped sample)")
    ap.add_argument("--out", default="out", help="output folder (default: ./out)")
    ap.add_argument("--points", type=int, default=20000, help="points of the built-in sample")
    ap.add_argument("--up", choices=UP_CHOICES, default="auto",
                    help="the scan's up axis, turned to Blender's +Z (auto: y for OBJ and glTF, "
                         "the file's z for PLY, STL, OFF, XYZ)")
    ap.add_argument("--resolution", default="960x720", help="preview image size, WIDTHxHEIGHT")
    ap.add_argument("--no-render", action="store_true", help="skip the preview images")
    ap.add_argument("--points-only", action="store_true",
                    help="no skin surface for a point scan: export its points (in the .glb a small triangle per point)")
    ap.add_argument("--controls", choices=CONTROL_CHOICES, default="basic",
                    help="basic (default here): root, body, IK feet with knee poles, FK spine, neck and tail, "
                         "which the cycle keys; none: the deform bones only")
    return ap.parse_args(argv)


# --------------------------------------------------------------------------------- input


def link_cloud(bpy, name: str, points: np.ndarray, faces: np.ndarray | None = None):
    """`points` as a mesh object linked to the scene: vertex-only (how a point scan
    arrives), or with `faces` (triangles) when the file has them. Vertices are float32:
    when that would cost the scan precision (coordinates far from the origin for their
    size, such as georeferenced lidar), the object is placed at the middle of the points
    and its vertices stored relative to it, which keeps the shape exact."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    origin = np.zeros(3)
    finite = points[np.all(np.isfinite(points), axis=1)]
    if len(finite):
        lo, hi = finite.min(axis=0), finite.max(axis=0)
        if np.spacing(np.float32(np.abs(finite).max())) > 1e-6 * float((hi - lo).max()):
            origin = 0.5 * (lo + hi)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", (points - origin).astype(np.float32).ravel())
    if faces is not None and len(faces):
        mesh.loops.add(3 * len(faces))
        mesh.loops.foreach_set("vertex_index", np.asarray(faces, np.int32).ravel())
        mesh.polygons.add(len(faces))
        mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
        mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, np.int32))
        mesh.shade_smooth()  # a scan's surface is smooth (flat faces split every vertex in an export)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = origin
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()  # matrix_world follows the location
    return obj


# Blender is Z-up. A file's up axis becomes +Z through these rotations (scene = R @ file):
# y-up the way Blender's OBJ and glTF importers convert (file -z becomes +y), x-up by a
# cyclic permutation.
UP_ROTATIONS = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
}
UP_CHOICES = ("auto", "x", "y", "z")
CONTROL_CHOICES = ("none", "basic")  # the armature's Controls setting (core/controls.py)


def file_up(path: str | None, up: str = "auto") -> str:
    """The up axis of a scan file: `up` unless "auto", which is the format's convention:
    OBJ and glTF are y-up, PLY, STL, OFF and XYZ are taken as stored (z-up)."""
    if up != "auto":
        return up
    return "y" if path is not None and Path(path).suffix.lower() in (".obj", ".glb", ".gltf") else "z"


def load_scan(bpy, path: str | None, n_points: int, external: bool = False, up: str = "auto",
              rotation: np.ndarray | None = None):
    """The scan as one mesh object in an empty scene, its `up` axis (see file_up) turned to
    Blender's +Z: scene coordinates are `rotation` (default UP_ROTATIONS[file_up(path, up)]) @ the file's.
    Every file is read by Slice Rig's own reader first, even one Blender's importer then
    loads (for its UVs, materials and normals): a damaged file, NaN coordinates (which the
    importers would turn into the origin), a pipe or a file named outside the scan's
    folder is refused before Blender sees it."""
    if path is None:
        from ..core.samples import quadruped_cloud

        return link_cloud(bpy, "quadruped", quadruped_cloud(n_points).points)
    from ..core.pointio import read_scan

    p = Path(path)
    ext = p.suffix.lower()
    if ext not in IMPORTERS and ext not in POINT_FILES:
        known = ", ".join(sorted(set(IMPORTERS) | POINT_FILES))
        raise SliceRigError(f"Cannot read {p.name}: use one of {known}")
    if up not in UP_CHOICES:
        raise SliceRigError(f"Unknown up axis {up!r}: use one of {', '.join(UP_CHOICES)}")
    if rotation is None:
        rotation = UP_ROTATIONS[file_up(path, up)]
    scan = read_scan(p, external=external)
    if ext in POINT_FILES:
        return link_cloud(bpy, p.stem, scan.points @ rotation.T, scan.faces)
    del scan  # checked; Blender's importer reads it again (UVs, materials, normals)
    kind = IMPORTERS[ext]
    if kind == "gltf":  # always converts its y-up to Blender's z-up
        bpy.ops.import_scene.gltf(filepath=str(p))
        rotation = rotation @ UP_ROTATIONS["y"].T
    else:  # the file's own axes, turned below
        importer = {"ply": bpy.ops.wm.ply_import, "obj": bpy.ops.wm.obj_import, "stl": bpy.ops.wm.stl_import}[kind]
        importer(filepath=str(p), forward_axis="Y", up_axis="Z")
    # the scan's meshes, not an imported rig's bone shapes (the glTF importer's Icosphere)
    shapes = {pb.custom_shape for o in bpy.context.scene.objects if o.type == "ARMATURE" for pb in o.pose.bones}
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH" and o not in shapes]
    if not meshes:
        raise SliceRigError(f"{p.name} holds no mesh")
    # a skinned mesh (a glTF character) is taken as its rig poses it, as Slice Rig's reader
    # takes it (its own vertices are the bind pose, which may lie on its back)
    for o in bpy.context.scene.objects:
        if o.type == "ARMATURE":
            o.animation_data_clear()
    skinned = [o for o in meshes if any(mod.type == "ARMATURE" and mod.object is not None for mod in o.modifiers)]
    for o in skinned:
        for mod in [m for m in o.modifiers if m.type != "ARMATURE"]:
            o.modifiers.remove(mod)
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for o in skinned:
        o.data = bpy.data.meshes.new_from_object(o.evaluated_get(depsgraph))
    world = {o: o.matrix_world.copy() for o in meshes}  # before its parents go
    for o in list(bpy.context.scene.objects):  # an imported rig or empties would get in the way
        if o not in meshes:
            bpy.data.objects.remove(o)
    bpy.context.view_layer.update()  # else view_layer.objects still lists the removed ones as None
    from mathutils import Matrix

    turn = Matrix(rotation.tolist()).to_4x4()
    for o in meshes:
        o.parent = None
        if o.data.users > 1:  # an instanced mesh: each object gets its own copy to transform
            o.data = o.data.copy()
        o.data.transform(turn @ world[o])  # into the mesh data: the object at the identity
        o.matrix_world = Matrix.Identity(4)
        for mod in list(o.modifiers):
            o.modifiers.remove(mod)
        o.vertex_groups.clear()
        if len(o.data.polygons) and not o.data.has_custom_normals:
            o.data.shade_smooth()  # no normals in the file: smooth, so exports keep shared vertices
    select(bpy, meshes)
    if len(meshes) > 1:
        bpy.ops.object.join()
    obj = bpy.context.view_layer.objects.active
    obj.name = p.stem
    return obj


def select(bpy, objs) -> None:
    """Select exactly `objs`, the first one active."""
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]


def world_points(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world)
    return co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def spacing(points: np.ndarray, rng=np.random.default_rng(0)) -> float:
    """Median distance to the nearest other point (from a sample: no index needed)."""
    pool = points if len(points) <= 40000 else points[rng.choice(len(points), 40000, replace=False)]
    probe = pool[rng.choice(len(pool), min(300, len(pool)), replace=False)]
    d = np.linalg.norm(probe[:, None] - pool[None], axis=2)
    d[d == 0] = np.inf
    return float(np.median(d.min(axis=1))) * math.sqrt(len(pool) / len(points))


# ------------------------------------------------------------------------ rig and write


@contextmanager
def addon_session(bpy):
    """An empty factory scene with the add-on registered; unregistered on the way out
    (bpy 4.5 hangs at interpreter exit while an add-on class is registered)."""
    from .. import register, unregister

    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    try:
        yield
    finally:
        unregister()


def rig_scan(bpy, path: str | None, n_points: int, external: bool = False, up: str = "auto", skin: bool = True,
             controls: str = "none"):
    """Load and rig a scan: (object, armature, rotation, note). Scene coordinates are
    `rotation` @ the file's. With `up` auto, a scan whose skeleton stands on its legs far
    better with another axis up (core/bones.upright_rotation: a four-legged scan stored
    lying, upside down or against its format's convention) is turned that way and rigged
    again; `note` then says which of the file's axes became up."""
    rotation = UP_ROTATIONS[file_up(path, up)]
    obj = load_scan(bpy, path, n_points, external=external, rotation=rotation)
    arm = auto_rig(bpy, obj, skin=skin, controls=controls)
    note = ""
    if up == "auto" and path is not None:
        from ..core.bones import upright_rotation
        from ..operators import blender_io

        stored = blender_io.load_skeleton(obj)
        found = upright_rotation(stored.nodes, stored.edges, stored.radius)
        if found is not None:
            rotation = found[1] @ rotation
            up_in_file = rotation.T @ np.array([0.0, 0.0, 1.0])
            k = int(np.argmax(np.abs(up_in_file)))
            note = f"stood on its legs: the file's {'+' if up_in_file[k] > 0 else '-'}{'xyz'[k]} axis is up"
            blender_io.remove_all(obj)
            mesh = obj.data
            bpy.data.objects.remove(obj)
            bpy.data.meshes.remove(mesh)  # the new import gets the scan's own names back
            obj = load_scan(bpy, path, n_points, external=external, rotation=rotation)
            arm = auto_rig(bpy, obj, skin=skin, controls=controls)
    return obj, arm, rotation, note


def auto_rig(bpy, obj, skin: bool = True, controls: str = "none"):
    """Rig Selected on `obj` through bpy.ops, like the sidebar button (with `skin`, a point
    scan also gets its skin surface; `controls` one of CONTROL_CHOICES); returns the armature."""
    if controls not in CONTROL_CHOICES:
        raise SliceRigError(f"Unknown controls {controls!r}: use one of {', '.join(CONTROL_CHOICES)}")
    bpy.context.scene.slice_rig.skin_surface = skin
    bpy.context.scene.slice_rig.controls = controls.upper()
    select(bpy, [obj])
    result = bpy.ops.object.slice_rig_auto()
    if result != {"FINISHED"}:
        raise SliceRigError(f"Rig Selected did not finish: {result}")
    return obj.slice_rig.armature


def exported(obj):
    """What the exports carry for a scan: its skin surface if it has one, else itself."""
    return obj.slice_rig.skin or obj


SPLAT = 0.5  # a points-only .glb draws each point as a triangle this many point spacings across


def export_glb(bpy, obj, arm, path: Path) -> None:
    """glTF binary of the skinned scan (and its animation, if any, sampled through the
    controls' constraints) with the deform bones under the root: the scan's mesh or its
    skin surface; a point scan without a skin (--points-only) as splats, a small triangle
    per point facing its normal and weighted like the point, because glTF clients (three.js,
    engines) skin triangles and never a POINTS primitive."""
    mesh = exported(obj)
    splats = _splats(bpy, mesh, arm) if not len(mesh.data.polygons) else None
    shown = splats or mesh
    select(bpy, [shown, arm])
    # deform bones only (no controls, no mechanism) and the one root: glTF's "deform bones
    # only" drops every bone that does not deform, so the root deforms while it writes (it
    # has no vertex group, so no vertex follows it)
    roots = [b for b in arm.data.bones if b.parent is None and not b.use_deform and any(c.use_deform for c in b.children)]
    for b in roots:
        b.use_deform = True
    # the skinned mesh at the top of the scene, as glTF wants it (a mesh under its
    # armature's node is valid, but the validator warns: NODE_SKINNED_MESH_NON_ROOT)
    parent, parent_inverse, world = shown.parent, shown.matrix_parent_inverse.copy(), shown.matrix_world.copy()
    if parent == arm:
        shown.parent = None
        shown.matrix_world = world
    try:
        bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", use_selection=True,
                                  export_animations=True, export_def_bones=True)
    finally:
        if parent == arm:
            shown.parent, shown.matrix_parent_inverse = parent, parent_inverse
            shown.matrix_world = world
        for b in roots:
            b.use_deform = False
        if splats is not None:
            data = splats.data
            bpy.data.objects.remove(splats)
            bpy.data.meshes.remove(data)


def _splats(bpy, obj, arm):
    """A temporary mesh object: each point of `obj` an equilateral triangle SPLAT spacings
    across, in the plane of its neighbours (PCA), its three corners carrying the point's
    own vertex-group weights, so the triangle's centre skins exactly as the point does."""
    from ..core.levels import sample_spacing
    from ..core.neighbours import Grid
    from ..core.normals import local_frames
    from ..operators import blender_io as io

    points = io.read_points(obj)
    h = sample_spacing(points, np.random.default_rng(0))
    normal = local_frames(Grid(points, 2.0 * h), points)[0]
    e1 = np.cross(normal, np.eye(3)[np.argmin(np.abs(normal), axis=1)])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normal, e1)
    turn = 2.0 * np.pi * np.arange(3) / 3.0
    corners = points[:, None] + SPLAT * h / np.sqrt(3.0) * (
        np.cos(turn)[None, :, None] * e1[:, None] + np.sin(turn)[None, :, None] * e2[:, None])
    tris = np.arange(3 * len(points)).reshape(-1, 3)
    splats = bpy.data.objects.new(f"{obj.name}_points", io.triangle_mesh(f"{obj.name}_points", corners.reshape(-1, 3), tris))
    bpy.context.scene.collection.objects.link(splats)
    bones = io.read_bones(arm)
    bone_of, weight = _vertex_weights(obj, bones)
    io.write_weights(splats, arm, bones, np.repeat(bone_of, 3, axis=0), np.repeat(weight, 3, axis=0))
    return splats


def _vertex_weights(obj, bones) -> tuple[np.ndarray, np.ndarray]:
    """The (N,4) bone indices and weights of `obj`'s vertex groups named after `bones`
    (a loop over the vertices: Blender has no bulk read of vertex-group weights)."""
    index = {name: i for i, name in enumerate(bones.names)}
    of_group = {g.index: index[g.name] for g in obj.vertex_groups if g.name in index}
    n = len(obj.data.vertices)
    bone_of, weight = np.zeros((n, 4), np.int32), np.zeros((n, 4), np.float32)
    for v in obj.data.vertices:
        slot = 0
        for g in v.groups:
            if g.group in of_group and slot < 4 and g.weight > 0:
                bone_of[v.index, slot], weight[v.index, slot] = of_group[g.group], g.weight
                slot += 1
    return bone_of, weight


def export_fbx(bpy, obj, arm, path: Path) -> None:
    """FBX of the skinned scan (its skin surface, if it has one) and the armature's deform
    bones only (no control root, no leaf bones), animation baked when there is one, for
    Unity and Unreal as they import it: units scaled into the file (a 1.5 m scan is 150
    cm, scale 1 on every object), Y up and -Z forward, the bones' own axes kept (Y along
    the bone). The mesh goes out as stored, the Armature modifier not applied."""
    select(bpy, [exported(obj), arm])
    animated = arm.animation_data is not None and arm.animation_data.action is not None
    bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={"ARMATURE", "MESH"},
                             apply_scale_options="FBX_SCALE_ALL", axis_forward="-Z", axis_up="Y",
                             use_mesh_modifiers=False, mesh_smooth_type="FACE", add_leaf_bones=False,
                             use_armature_deform_only=True, primary_bone_axis="Y", secondary_bone_axis="X",
                             bake_anim=animated, bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                             bake_anim_force_startend_keying=True)


def export_abc(bpy, obj, path: Path) -> None:
    """Alembic cache of the scan as posed (its skin surface, if it has one): the deformed
    mesh at every frame of the scene's range when the armature is animated, else the
    current frame only. The rig is baked in, so any tool that reads Alembic (Houdini,
    Maya, Nuke, Unreal, Blender's Mesh Sequence Cache) plays the motion back; a vertex-only
    cloud stays points. Call it before adding a Geometry Nodes display modifier (it would
    be baked in too)."""
    select(bpy, [exported(obj)])
    scene = bpy.context.scene
    arm = obj.slice_rig.armature
    animated = arm is not None and arm.animation_data is not None and arm.animation_data.action is not None
    start, end = (scene.frame_start, scene.frame_end) if animated else (scene.frame_current,) * 2
    bpy.ops.wm.alembic_export(filepath=str(path), selected=True, start=start, end=end, uvs=False,
                              export_hair=False, export_particles=False, as_background_job=False)


def save_blend(bpy, path: Path) -> None:
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)


# ---------------------------------------------------------------------------------- pose


def chains(arm) -> dict[str, list[str]]:
    """The armature's deform chains by name base (core/chains.py: "leg_fore.L", "tail",
    "neck", "branch.03"), each chain's bones in order from the body outwards."""
    out: dict[str, list[str]] = {}
    for b in arm.data.bones:
        if b.use_deform:
            out.setdefault("neck" if b.name == "head" else b.name.rsplit(".", 1)[0], []).append(b.name)
    return out


def _body_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(long, lateral, up) unit vectors: up is the world's Z, long the main horizontal axis."""
    flat = points[:, :2] - points[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(flat[:: max(1, len(flat) // 20000)], full_matrices=False)
    long = np.array([vt[0, 0], vt[0, 1], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    return long, np.cross(up, long), up


def _key_rotation(bpy, arm, name: str, axis_world: np.ndarray, angle: float, frame: int) -> None:
    from mathutils import Quaternion, Vector

    pb = arm.pose.bones[name]
    rest = (arm.matrix_world @ arm.data.bones[name].matrix_local).to_3x3()
    local_axis = rest.inverted() @ Vector(axis_world)
    pb.rotation_mode = "QUATERNION"
    pb.rotation_quaternion = Quaternion(local_axis.normalized(), angle)
    pb.keyframe_insert("rotation_quaternion", frame=frame)


def _key_location(arm, name: str, offset_world: np.ndarray, frame: int) -> None:
    """Key bone `name` moved by `offset_world` from its rest place."""
    from mathutils import Matrix, Vector

    pb = arm.pose.bones[name]
    offset = arm.matrix_world.inverted().to_3x3() @ Vector(offset_world)
    pb.matrix = Matrix.Translation(offset) @ pb.bone.matrix_local
    pb.keyframe_insert("location", frame=frame)


def animate(bpy, obj, arm) -> dict:
    """A 24-frame cycle from the chains' names: legs swing in a trot (diagonal pairs), the
    tail wags, the head (neck) turns; a skeleton with none of these (a plant, a neuron)
    sways its branches. With controls (core/controls.py) the controls are keyed: each IK
    foot steps forward and back along the body, lifted while it moves forward, and the FK
    controls turn as the bones would. Returns what was posed."""
    points = world_points(obj)
    long, lateral, up = _body_axes(points)
    centre = points.mean(axis=0)
    m = np.array(arm.matrix_world)

    def world(v):
        return m[:3, :3] @ np.array(v) + m[:3, 3]

    named = chains(arm)
    legs = [c for base, c in named.items() if base.split(".")[0].startswith("leg")]
    tail = named.get("tail")
    head = named.get("neck")
    branches = [c for base, c in named.items() if base.startswith("branch")] if not (legs or tail or head) else []

    # keys at frames 0, 6, 12, 18 and 24 (= 0 again): the clip runs from 0 to 1 s and loops
    # without a held pose; the scene plays 0..23, so frame 24 (frame 0's pose) never shows twice
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 0, CYCLE - 1
    scene.render.fps = 24
    def posable(name: str) -> str:  # the FK control a deform bone follows, if it has one
        return CTRL + name if CTRL + name in arm.pose.bones else name

    for k in range(5):
        frame = k * CYCLE // 4
        for leg in legs:
            foot = world(arm.data.bones[leg[-1]].tail_local) - centre  # a leg may start on the spine
            phase = np.sign(foot @ long) * np.sign(foot @ lateral) or 1.0  # a trot: diagonal pairs
            stem, _, side = leg[0].rsplit(".", 1)[0].partition(".")
            ik = f"{CTRL}{stem}_ik" + (f".{side}" if side else "")
            if ik in arm.pose.bones:
                reach = math.sin(LEG_SWING) * sum(arm.data.bones[b].length for b in leg)
                lift = 0.15 * sum(arm.data.bones[b].length for b in leg) * max(0.0, phase * math.sin(math.pi * k / 2))
                _key_location(arm, ik, -long * phase * reach * math.cos(math.pi * k / 2) + up * lift, frame)
            else:
                _key_rotation(bpy, arm, leg[0], lateral, phase * LEG_SWING * math.cos(math.pi * k / 2), frame)
        if tail is not None:
            for name in tail:
                _key_rotation(bpy, arm, posable(name), up, TAIL_WAG / len(tail) * math.cos(math.pi * k), frame)
        if head is not None:
            _key_rotation(bpy, arm, posable(head[0]), up, HEAD_TURN * math.cos(math.pi * k / 2), frame)
        for branch in branches:
            _key_rotation(bpy, arm, posable(branch[0]), lateral, BRANCH_SWAY * math.cos(math.pi * k / 2), frame)
    scene.frame_set(0)
    return {"legs": [c[0] for c in legs], "tail": tail or [], "head": head or [], "branches": [c[0] for c in branches]}


# -------------------------------------------------------------------------------- output


def show_points(bpy, obj, radius: float) -> None:
    """Display-only Geometry Nodes 'Mesh to Points' after the Armature modifier, so a
    vertex-only scan is visible in the viewport and in renders."""
    group = bpy.data.node_groups.new("Slice Rig Demo Points", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    to_points = group.nodes.new("GeometryNodeMeshToPoints")
    to_points.inputs["Radius"].default_value = radius
    group.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    group.links.new(to_points.outputs["Points"], gout.inputs[0])
    mod = obj.modifiers.new("Show Points", "NODES")
    mod.node_group = group


def frame_camera(bpy, points: np.ndarray, aspect: float):
    """An orthographic camera looking at the scan's side, a little from the front and above."""
    from mathutils import Vector

    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    long, lateral, up = _body_axes(points)
    if long @ np.array([1.0, 1.0, 0.0]) < 0:  # the sample faces +x: keep that view
        long, lateral = -long, -lateral
    view = 0.55 * long - 1.0 * lateral + 0.45 * up
    view /= np.linalg.norm(view)
    right = np.cross(-view, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    upv = np.cross(right, -view)
    rel = points[:: max(1, len(points) // 20000)] - centre
    half_w, half_h = np.abs(rel @ right).max(), np.abs(rel @ upv).max()
    size = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    cam_data = bpy.data.cameras.new("Demo Camera")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = 2.2 * max(half_w, half_h * aspect)
    cam_data.clip_end = 10 * size + 10
    cam = bpy.data.objects.new("Demo Camera", cam_data)
    bpy.context.scene.collection.objects.link(cam)
    cam.location = Vector(centre + view * 2 * size)
    cam.rotation_euler = Vector(-view).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.camera = cam
    return cam


def render(bpy, path: Path) -> None:
    scene = bpy.context.scene
    scene.render.filepath = str(path)
    scene.render.image_settings.file_format = "PNG"
    bpy.ops.render.render(write_still=True)


def setup_render(bpy, obj, width: int, height: int) -> None:
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    obj.color = (0.85, 0.55, 0.3, 1.0)
    world = bpy.data.worlds.new("Demo World")
    world.color = (0.92, 0.92, 0.92)
    scene.world = world


def _fallback_engine(bpy) -> None:
    engines = [e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items]
    bpy.context.scene.render.engine = next(e for e in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE") if e in engines)


# ---------------------------------------------------------------------------------- main


def run(args) -> Path:
    import bpy

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    obj, arm, _, note = rig_scan(bpy, args.scan, args.points, up=args.up, skin=not args.points_only,
                                 controls=args.controls)
    name = obj.name
    n = len(obj.data.vertices)
    vertex_only = len(obj.data.polygons) == 0
    print(f"scan: {name}, {n} points{' (vertex-only)' if vertex_only else ''}" + (f"; {note}" if note else ""),
          flush=True)
    posed = animate(bpy, obj, arm)
    print(f"rigged in {time.perf_counter() - start:.1f} s: {len(arm.data.bones)} bones; "
          f"legs {', '.join(posed['legs']) or 'none found'}; "
          f"tail {posed['tail'][0] + '...' if posed['tail'] else 'none found'}; "
          f"head {posed['head'][-1] if posed['head'] else 'none found'}"
          + (f"; branches {', '.join(posed['branches'])} sway" if posed["branches"] else ""),
          flush=True)

    # glTF and Alembic first: the exporter drops the skin of a mesh that has a Geometry
    # Nodes modifier, and Alembic would bake the display spheres in
    glb, abc = out / f"{name}.glb", out / f"{name}.abc"
    export_glb(bpy, obj, arm, glb)
    export_abc(bpy, obj, abc)
    points = world_points(obj)
    shown = exported(obj)
    if not len(shown.data.polygons):
        show_points(bpy, obj, 0.8 * spacing(points))
    blend = out / f"{name}.blend"
    save_blend(bpy, blend)
    written = [blend, glb, abc]

    if not args.no_render:
        width, height = (int(v) for v in args.resolution.lower().split("x"))
        setup_render(bpy, shown, width, height)
        frame_camera(bpy, points, width / height)
        for png, pose in ((out / "rest.png", "REST"), (out / "posed.png", "POSE")):
            arm.data.pose_position = pose
            try:
                render(bpy, png)
            except RuntimeError:
                _fallback_engine(bpy)
                render(bpy, png)
            written.append(png)
        arm.data.pose_position = "POSE"

    for path in written:
        print(f"  wrote {path}")
    print(f"done in {time.perf_counter() - start:.1f} s; output folder: {out}", flush=True)
    return out


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    import bpy

    try:
        with addon_session(bpy):
            run(args)
    except (SliceRigError, RuntimeError) as ex:  # an operator's ERROR report arrives as RuntimeError
        print(f"slice_rig demo: {ex}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
