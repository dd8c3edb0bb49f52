# SPDX-License-Identifier: GPL-3.0-or-later
"""The work behind the operators, in three phases for every selected object at once:
read and validate, compute (core, numpy only), and only then write Blender data. A
problem with any object stops the whole batch before anything is written.

The compute phase takes a `cancel()` callback, polled by the extractor between batches,
so a modal operator can stop it with Esc; the blocking operators pass none."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from ..core.bones import Bones, skeleton_to_bones
from ..core.controls import Controls, basic_controls
from ..core.metarig import DEF, metarig
from ..core.errors import Cancelled, SliceRigError
from ..core.skeleton import extract_skeleton
from ..core.surface import nearest_points, skin_surface
from ..core.weights import Weights, bind_weights
from . import blender_io as io

Cancel = Callable[[], bool]

# names of the scans a background worker (operators/background.py) is busy with: no
# operator touches them until it is done or cancelled
BUSY: set[str] = set()


# ------------------------------------------------------------------- selection, polls


def candidates(context) -> list:
    """Selected objects (or the active one if none is selected), each replaced by the scan
    it belongs to when it is our armature or preview; sorted by name, no duplicates."""
    objs = list(context.selected_objects or ())
    if not objs and context.active_object is not None:
        objs = [context.active_object]
    seen = {}
    for obj in objs:
        src = io.source_of(obj)
        seen[src.name] = src
    return [seen[k] for k in sorted(seen)]


def poll(cls, context, need: Callable | None = None, need_message: str = "") -> bool:
    """Shared poll: Object Mode, something usable selected, and what the step `need`s."""
    if context.mode != "OBJECT":
        cls.poll_message_set("Switch to Object Mode first (Tab)")
        return False
    objs = candidates(context)
    if not objs:
        cls.poll_message_set("Select a mesh or point cloud (the scan) first")
        return False
    busy = sorted(BUSY.intersection(o.name for o in objs))
    if busy:
        cls.poll_message_set(f"Slice Rig is still working on {', '.join(busy)} (Esc cancels)")
        return False
    usable = [o for o in objs if io.why_not_source(o) is None]
    if not usable:
        cls.poll_message_set(io.why_not_source(objs[0]))
        return False
    if need is not None and not any(need(o) for o in usable):
        cls.poll_message_set(need_message)
        return False
    return True


def _usable(objs, extra: Callable | None = None) -> tuple[list, list[str]]:
    """(objects to process, warnings for the ones skipped because of their type)."""
    keep, skipped = [], []
    for obj in objs:
        reason = io.why_not_source(obj)
        if reason is None:
            keep.append(obj)
        elif obj.mode != "OBJECT":
            raise SliceRigError(reason)
        else:
            skipped.append(f"Skipped {reason}")
    if not keep:
        raise SliceRigError(skipped[0][len("Skipped "):] if skipped else "Select a mesh or point cloud first")
    if extra is not None:
        for obj in keep:
            reason = extra(obj)
            if reason:
                raise SliceRigError(reason)
    return keep, skipped


# ----------------------------------------------------------------------------- progress


class Progress:
    """window_manager.progress_* for one operator run, `overall(fraction)` of the whole
    batch. Works headless too (it is then silent)."""

    def __init__(self, context):
        self.wm = context.window_manager

    def __enter__(self) -> Progress:
        self.wm.progress_begin(0, 1000)
        return self

    def __exit__(self, *exc) -> None:
        self.wm.progress_end()

    def overall(self, fraction: float) -> None:
        self.wm.progress_update(int(1000 * min(max(float(fraction), 0.0), 1.0)))


# ------------------------------------------------------------------------------ results


@dataclass
class Outcome:
    """What one object got, for the operator's report line."""

    name: str
    points: int = 0
    nodes: int | None = None
    junctions: int | None = None
    bones: int | None = None
    unweighted: int | None = None
    skin: int | None = None  # vertices of the skin surface made over a point scan
    noisy: bool = False  # the points measured noisy: their positions were averaged before cutting
    smoothed: bool = False  # a noisy mesh: smoothed over its own edges before its faces were sampled
    coverage: float | None = None  # share of the points within reach of the skeleton
    spacing: float | None = None  # the point spacing the slabs were sized from, scene units
    thickness: float | None = None  # slab thickness used, in spacings
    seconds: float = 0.0
    note: str = ""
    started: float = field(default_factory=time.perf_counter, repr=False)

    def line(self) -> str:
        if self.note:
            return f"{self.name}: {self.note}"
        noise = [what for what, done in (("mesh smoothed over its edges", self.smoothed),
                                         ("positions averaged", self.noisy)) if done]
        parts = [f"{self.points} points" + (f" (noisy: {' and '.join(noise)} before cutting)" if noise else "")]
        if self.nodes is not None:
            parts.append(f"{self.nodes} skeleton nodes, {self.junctions} junctions")
        if self.coverage is not None:
            parts.append(f"{self.coverage:.0%} of the points reached, slabs {self.thickness:g} spacings "
                         f"of {self.spacing:.3g}")
        if self.bones is not None:
            parts.append(f"{self.bones} bones")
        if self.unweighted is not None:
            parts.append(f"{self.unweighted} unweighted points")
        if self.skin is not None:
            parts.append(f"skin surface of {self.skin} vertices")
        return f"{self.name}: " + ", ".join(parts) + f" in {self.seconds:.1f} s"


def _named(name: str, ex: SliceRigError) -> SliceRigError:
    if isinstance(ex, Cancelled) or str(ex).startswith(f"'{name}'"):
        return ex
    return SliceRigError(f"'{name}': {ex}")


def _bones(name: str, nodes, edges, radius, bone_length: float, up: str) -> Bones:
    try:
        bones = skeleton_to_bones(nodes, edges, radius, bone_length=bone_length, up=up)
    except SliceRigError as ex:
        raise _named(name, ex) from None
    io.check_bones(name, bones)
    return bones


def _weights(name: str, points, stored, bones: Bones):
    try:
        return bind_weights(points, stored.point_group, stored.group_ptr, stored.group_idx, stored.slice_centre,
                            stored.slice_radius, bones)
    except SliceRigError as ex:
        raise _named(name, ex) from None


@dataclass(eq=False)
class _Skin:
    """A point scan's skin surface (world space) and its weights."""

    vertices: np.ndarray
    tris: np.ndarray | None  # None: the skin exists already, only its weights are new
    weights: object = None


def _skin(points, weights: Weights, vertices=None) -> _Skin:
    """The skin surface over `points` (or the existing one's `vertices`), each vertex
    weighted as its nearest point is (`weights`: the points')."""
    tris = None
    if vertices is None:
        vertices, tris = skin_surface(points)
    near = nearest_points(vertices, points)
    return _Skin(vertices, tris, Weights(weights.bone[near], weights.weight[near], 0))


def _write_skin(context, obj, arm, bones: Bones, skin: _Skin | None) -> None:
    """The skin's mesh (when new) and weights; without one, an old skin goes."""
    if skin is None:
        io.remove_skin(obj)
        return
    target = io.write_skin(context, obj, skin.vertices, skin.tris) if skin.tris is not None else io.our_skin(obj)
    io.write_weights(target, arm, bones, skin.weights.bone, skin.weights.weight,
                     context.scene.slice_rig.preserve_volume)


def _mark_source(obj, state: str) -> None:
    obj.slice_rig.role = "SOURCE"
    obj.slice_rig.state = state


# -------------------------------------------------------------------------------- steps


@dataclass(eq=False)
class _Scan:
    """One object's input, read on the main thread, and what the core made of it."""

    obj: object
    name: str
    points: np.ndarray
    faces: np.ndarray | None
    matrix: np.ndarray
    fingerprint: str
    out: Outcome
    skeleton: object = None
    bones: Bones | None = None
    controls: Controls | None = None
    weights: object = None
    wants_skin: bool = False
    skin: _Skin | None = None


class Job:
    """Extract Skeleton (`rig=False`) or Rig Selected (`rig=True`) for the given objects, in three
    phases so that a modal operator can run the long one in a worker thread:

    - the constructor validates every object and reads its points (main thread);
    - `compute()` runs the core on those copies and touches no Blender data (any thread;
      `cancel()` is polled by the extractor, Cancelled is raised within a second);
    - `write()` stores the results (main thread), after checking that every object is
      still there and unchanged. Any problem raises before the first write."""

    def __init__(self, context, objs, settings, rig: bool):
        def check(obj):
            if rig:
                return io.why_deformed(obj) or io.why_not_bindable(obj) or io.why_not_editable(context, obj)
            return io.why_deformed(obj)

        objs, self.warnings = _usable(objs, check)
        self.params = settings.skeleton_params()
        self.params.check()
        self.bone_length, self.up = float(settings.bone_length), settings.up
        self.controls = settings.controls == "BASIC"
        self.rig = rig
        self.scans = []
        for obj in objs:
            self.scans.append(_Scan(obj, obj.name, io.read_points(obj), io.read_faces(obj), io.world_matrix(obj),
                                    io.fingerprint(obj), Outcome(obj.name),
                                    wants_skin=rig and io.wants_skin(obj, settings)))
        self.fraction = 0.0

    @property
    def names(self) -> str:
        return ", ".join(s.name for s in self.scans)

    def compute(self, update: Callable[[float], None] | None = None, cancel: Cancel | None = None) -> None:
        count = len(self.scans)
        share = 0.9 if self.rig else 1.0  # weights take the last tenth of Rig Selected

        def report(fraction: float) -> None:
            self.fraction = fraction
            if update is not None:
                update(fraction)

        for i, scan in enumerate(self.scans):
            def part(fraction: float, message: str = "", i=i) -> None:
                report((i + share * min(max(float(fraction), 0.0), 1.0)) / count)

            try:
                scan.skeleton = extract_skeleton(scan.points, None, self.params, progress=part, cancel=cancel,
                                                 faces=scan.faces)
            except SliceRigError as ex:
                raise _named(scan.name, ex) from None
            sk = scan.skeleton
            scan.out.points, scan.out.nodes, scan.out.junctions = len(scan.points), len(sk.nodes), sk.junctions
            scan.out.noisy, scan.out.smoothed = sk.noisy, sk.meta["mesh_smoothed"]
            scan.out.coverage, scan.out.spacing = sk.meta["coverage"], sk.meta["spacing"]
            scan.out.thickness = sk.meta["thickness"]
            if self.rig:
                scan.bones = _bones(scan.name, sk.nodes, sk.edges, sk.radius, self.bone_length, self.up)
                scan.controls = basic_controls(scan.bones) if self.controls else None
                scan.weights = _weights(scan.name, scan.points, sk, scan.bones)
                scan.out.bones, scan.out.unweighted = len(scan.bones.names), int(scan.weights.fallback)
                if scan.wants_skin:
                    part(0.95)
                    scan.skin = _skin(scan.points, scan.weights)
                    scan.out.skin = len(scan.skin.vertices)
            report((i + 1) / count)

    def _check_unchanged(self) -> None:
        """The objects may have changed while a worker thread computed (the viewport stays
        live): writing then would store slices that no longer match the points."""
        for scan in self.scans:
            try:
                obj = scan.obj
                obj.name  # noqa: B018 - raises ReferenceError once the object is deleted
            except ReferenceError:
                raise SliceRigError(f"'{scan.name}' was deleted while Slice Rig worked; nothing was changed") from None
            if obj.mode != "OBJECT":
                raise SliceRigError(f"'{obj.name}' is in {obj.mode.replace('_', ' ').title()} Mode now: "
                                    "switch back to Object Mode and run again; nothing was changed")
            if (io.point_count(obj) != len(scan.points) or not np.allclose(io.world_matrix(obj), scan.matrix)
                    or io.fingerprint(obj) != scan.fingerprint):
                raise SliceRigError(f"'{obj.name}' was edited or moved while Slice Rig worked: "
                                    "run again; nothing was changed")

    def write(self, context) -> tuple[list, list[str]]:
        self._check_unchanged()
        if self.rig:
            for scan in self.scans:
                io.check_groups(scan.obj, io.deforming(scan.bones))
        for scan in self.scans:
            obj = scan.obj
            io.store_skeleton(obj, scan.skeleton)
            if self.rig:
                io.remove_weights(obj)  # before the bones are replaced: renamed groups are found by them
                arm = _armature(context, obj, scan.bones, scan.controls)
                _write_binding(context, obj, arm, scan.bones, scan.weights, scan.skin, scan.out)
            else:  # the armature shows the skeleton once bound: the preview is for Extract alone
                io.write_preview(context, obj, io.load_skeleton(obj))
                _mark_source(obj, "EXTRACTED" if io.our_armature(obj) is None else obj.slice_rig.state)
                scan.out.seconds = time.perf_counter() - scan.out.started
        return [s.out for s in self.scans], self.warnings


def run_job(context, objs, settings, progress: Progress, rig: bool) -> tuple[list, list[str]]:
    """A Job start to finish on the main thread (the operators' execute)."""
    job = Job(context, objs, settings, rig)
    job.compute(progress.overall)
    return job.write(context)

def build(context, objs, settings, progress: Progress):
    """An armature from each object's stored skeleton; an old binding goes with the old bones."""
    def ready(obj):
        if not io.has_skeleton(obj):
            return f"'{obj.name}' has no skeleton yet: run Extract Skeleton first"
        return io.why_not_editable(context, obj)

    objs, warnings = _usable(objs, ready)
    computed = []
    for i, obj in enumerate(objs):
        out = Outcome(obj.name, points=io.point_count(obj))
        stored = io.load_skeleton(obj)
        io.check_unchanged(obj, stored)
        bones = _bones(obj.name, stored.nodes, stored.edges, stored.radius, settings.bone_length, settings.up)
        controls = basic_controls(bones) if settings.controls == "BASIC" else None
        out.nodes, out.junctions, out.bones = len(stored.nodes), _junctions(stored.edges, len(stored.nodes)), len(bones.names)
        computed.append((obj, bones, controls, out))
        progress.overall((i + 1) / len(objs))
    for obj, bones, controls, out in computed:
        io.remove_skin(obj)
        io.remove_weights(obj)
        _armature(context, obj, bones, controls)
        _mark_source(obj, "BUILT")
        out.seconds = time.perf_counter() - out.started
    return [c[3] for c in computed], warnings


def _armature(context, obj, bones: Bones, controls: Controls | None):
    """The deform armature, and its control tree when asked for (core/controls.py)."""
    arm = io.build_armature(context, obj, bones)
    if controls is not None:
        io.write_controls(context, arm, controls)
    return arm


def bind(context, objs, progress: Progress, rebind: bool = False):
    """Weights from the stored slices and the armature's bones as they are now."""

    def ready(obj):
        if rebind and obj.slice_rig.state != "BOUND":
            return f"'{obj.name}' is not bound yet: use Bind first"
        if io.our_armature(obj) is None:
            return f"'{obj.name}' has no Slice Rig armature: run Build Armature first"
        if not io.has_skeleton(obj):
            return f"'{obj.name}' has no stored slices: run Extract Skeleton first"
        return io.why_not_bindable(obj)

    objs, warnings = _usable(objs, ready)
    computed = []
    for i, obj in enumerate(objs):
        out = Outcome(obj.name)
        stored = io.load_skeleton(obj)
        io.check_unchanged(obj, stored)
        arm = io.our_armature(obj)
        bones = io.read_bones(arm)
        if not io.deforming(bones):
            raise SliceRigError(f"'{arm.name}' has no deforming bones left to bind to: "
                                "add a bone or enable Deform on one, then bind again")
        io.check_groups(obj, io.deforming(bones))
        computed.append(_binding(obj, arm, stored, bones, out, new_skin=io.wants_skin(obj, context.scene.slice_rig)))
        progress.overall((i + 1) / len(objs))
    for obj, arm, bones, weights, skin, out in computed:
        _write_binding(context, obj, arm, bones, weights, skin, out)
    return [c[5] for c in computed], warnings


def _binding(obj, arm, stored, bones: Bones, out: Outcome, new_skin: bool) -> tuple:
    """Weights of the scan's points (and of its skin: the existing one's surface, or a new
    one when `new_skin`) to `bones` from the stored slices; nothing is written yet."""
    points = io.read_points(obj)
    weights = _weights(obj.name, points, stored, bones)
    out.points, out.bones, out.unweighted = len(points), len(bones.names), int(weights.fallback)
    old = io.our_skin(obj)
    skin = None
    if old is not None:
        skin = _skin(points, weights, io.read_skin(old))
    elif new_skin:
        skin = _skin(points, weights)
    out.skin = None if skin is None else len(skin.vertices)
    return obj, arm, bones, weights, skin, out


def _write_binding(context, obj, arm, bones: Bones, weights, skin: _Skin | None, out: Outcome) -> None:
    io.write_weights(obj, arm, bones, weights.bone, weights.weight, context.scene.slice_rig.preserve_volume)
    _write_skin(context, obj, arm, bones, skin)
    io.remove_preview(obj)
    _mark_source(obj, "BOUND")
    out.seconds = time.perf_counter() - out.started


def write_metarig(context, objs, settings):
    """A Rigify metarig from each object's stored skeleton (core/metarig.py)."""
    if not io.rigify_enabled():
        raise SliceRigError("The Rigify add-on is not enabled: enable it in Edit > Preferences > Add-ons "
                            "(it ships with Blender), then write the metarig again")

    def ready(obj):
        if not io.has_skeleton(obj):
            return f"'{obj.name}' has no skeleton yet: run Extract Skeleton first"
        return None

    objs, warnings = _usable(objs, ready)
    computed = []
    for obj in objs:
        out = Outcome(obj.name)
        stored = io.load_skeleton(obj)
        io.check_unchanged(obj, stored)
        meta = metarig(_bones(obj.name, stored.nodes, stored.edges, stored.radius, settings.bone_length, settings.up))
        kinds = sorted({t.split(".")[-1] for t in meta.rigify_type if t})
        out.bones = len(meta.names)
        out.note = f"metarig of {len(meta.names)} bones ({', '.join(kinds)}): generate it with Rigify, then Bind to Rigify Rig"
        computed.append((obj, meta, out))
    for obj, meta, out in computed:
        io.write_metarig(context, obj, meta)
        out.seconds = time.perf_counter() - out.started
    return [c[2] for c in computed], warnings


def bind_rigify(context, objs, progress: Progress):
    """Weights from the stored slices to the DEF- bones of the rig Rigify generated from
    the metarig (one per metarig bone, as the metarig is now); the scan (and its skin)
    then follows that rig, and Slice Rig's own armature and the metarig are hidden."""
    def ready(obj):
        if io.our_metarig(obj) is None:
            return f"'{obj.name}' has no Slice Rig metarig: use Rigify Metarig first"
        if io.rigify_rig(obj) is None:
            return (f"'{obj.name}': its metarig has no generated rig yet: select '{io.our_metarig(obj).name}' "
                    "and click Generate Rig (Armature properties > Rigify)")
        if not io.has_skeleton(obj):
            return f"'{obj.name}' has no stored slices: run Extract Skeleton first"
        return io.why_not_bindable(obj)

    objs, warnings = _usable(objs, ready)
    computed = []
    for i, obj in enumerate(objs):
        out = Outcome(obj.name)
        stored = io.load_skeleton(obj)
        io.check_unchanged(obj, stored)
        rig = io.rigify_rig(obj)
        meta = io.read_bones(io.our_metarig(obj))
        bones = replace(meta, names=tuple(DEF + n for n in meta.names))
        missing = [n for n in bones.names if n not in rig.data.bones]
        if missing:
            raise SliceRigError(f"'{rig.name}' has no bone {missing[0]} (of {len(missing)} missing): the metarig "
                                "changed since the rig was generated; generate the rig again, then bind")
        io.check_groups(obj, bones.names)
        computed.append(_binding(obj, rig, stored, bones, out, new_skin=False))
        progress.overall((i + 1) / len(objs))
    for obj, rig, bones, weights, skin, out in computed:
        io.unparent(obj)
        _write_binding(context, obj, rig, bones, weights, skin, out)
        for made in (io.our_armature(obj), io.our_metarig(obj)):
            if made is not None:
                made.hide_set(True)
        out.note = (f"{out.points} points bound to {out.bones} DEF- bones of '{rig.name}'"
                    f"{f', {out.unweighted} unweighted' if out.unweighted else ''}"
                    f"{f', skin surface of {out.skin} vertices' if out.skin else ''}")
    return [c[5] for c in computed], warnings


def remove(context, objs):
    """Everything Slice Rig made for each object, and any orphaned armature, preview or
    skin selected (its scan deleted); returns (outcomes, warnings)."""
    orphans = [o for o in objs if io.is_orphan(o)]
    outs = []
    for obj in orphans:
        name, kind = obj.name, {"ARMATURE": "armature", "SKIN": "skin surface"}.get(obj.slice_rig.role, "skeleton preview")
        io.remove_orphan(obj)
        outs.append(Outcome(name, note=f"removed this orphaned {kind} (its scan is gone)"))
    objs = [o for o in objs if o not in orphans]
    if not objs:
        return outs, []
    objs, warnings = _usable(objs, lambda o: io.why_shared(o) if o.type == "MESH" and o.slice_rig.groups else None)
    for obj in objs:
        arm = io.our_armature(obj)
        made = [f"armature '{arm.name}' ({len(arm.data.bones)} bones)"] if arm else []
        if obj.type == "MESH" and obj.slice_rig.groups:
            made.append(f"{len(obj.slice_rig.groups)} vertex groups and the Armature modifier")
        if obj.slice_rig.skeleton is not None:
            made.append("the skeleton preview")
        if io.our_skin(obj) is not None:
            made.append(f"skin surface '{io.our_skin(obj).name}'")
        io.remove_all(obj)
        outs.append(Outcome(obj.name, note="removed " + (", ".join(made) or "the stored skeleton")))
    return outs, warnings


def _junctions(edges: np.ndarray, n: int) -> int:
    return int(np.sum(np.bincount(edges.ravel(), minlength=n) >= 3))


def run(op, context, work: Callable[[Progress], tuple[list, list[str]]]) -> set[str]:
    """Run `work(progress)` for an operator: a SliceRigError becomes one ERROR report and
    {'CANCELLED'} (the work raises before it writes anything); otherwise one INFO line per
    object, and a WARNING per skipped object."""
    try:
        with Progress(context) as progress:
            outcomes, warnings = work(progress)
    except SliceRigError as ex:
        op.report({"ERROR"}, str(ex))
        return {"CANCELLED"}
    for warning in warnings:
        op.report({"WARNING"}, warning)
    for outcome in outcomes:
        op.report({"INFO"}, outcome.line())
    return {"FINISHED"}
