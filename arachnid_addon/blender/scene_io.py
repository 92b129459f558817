"""Reading the Blender scene for the simulation: which rigs are spiders, their settings, the surface meshes.

Everything here reads; nothing changes the scene.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from ..sim.behaviour import PauseSettings
from ..sim.model import SpiderParams
from ..sim.rig_fit import ADOPTED_TOP_SPEED_SPANS
from ..sim.skeleton import SPECIES
from . import adopted, keyed, keys

MAX_SPEED = 1.0e6
"""m/s; a Speed above this is taken for an infinite one (Blender stores infinity as the largest float)."""
SPAN_RANGE_M = (1.0e-5, 1.0e4)
"""The leg spans (metres, after the rig's scale) a walk is simulated for."""
FAR_FROM_ORIGIN_SPANS = 1.0e4
"""Farther than this many leg spans from the world origin, Blender's single-precision geometry (its BVH)
is coarser than a thousandth of a span: a walk there is refused."""

#: Modifiers whose result may change from frame to frame by themselves (a surface with one may move).
TIME_MODIFIERS = frozenset({"WAVE", "NODES", "OCEAN", "DYNAMIC_PAINT", "CLOTH", "SOFT_BODY", "FLUID", "EXPLODE",
                            "PARTICLE_SYSTEM", "MESH_CACHE", "MESH_SEQUENCE_CACHE", "ARMATURE", "HOOK",
                            "SURFACE_DEFORM", "MESH_DEFORM", "LATTICE", "CURVE", "COLLISION"})


class InputError(ValueError):
    """Bad input, with a message meant for the user's status bar."""


def is_spider(obj) -> bool:
    """True for an armature made by Arachnid."""
    return obj is not None and obj.type == "ARMATURE" and getattr(obj, "arachnid", None) is not None \
        and obj.arachnid.is_spider


def spider_of(obj):
    """The spider rig an object belongs to (the rig itself, or the rig of its body mesh), else None."""
    while obj is not None:
        if is_spider(obj):
            return obj
        obj = obj.parent
    return None


def selected_spiders(context) -> list:
    """The selected spider rigs (a selected body mesh counts as its rig).

    Raises InputError when nothing selected is a spider, or when a selected object is not part of one.
    """
    rigs, strangers = [], []
    for obj in context.selected_objects:
        rig = spider_of(obj)
        if rig is None:
            strangers.append(obj.name)
        elif rig not in rigs:
            rigs.append(rig)
    if strangers:
        raise InputError(f"Not an Arachnid spider: {', '.join(sorted(strangers))}. Select only spider rigs")
    if not rigs:
        raise InputError("Select a spider rig first (add one with Add > Spider)")
    return rigs


def linked_problem(obj) -> str | None:
    """Why ``obj`` cannot keep a bake: linked from a library without an override (keys written on it would
    be lost on save), or None."""
    if obj.library is not None and obj.override_library is None:
        return (f"{obj.name} is linked from {obj.library.filepath or obj.library.name} and cannot keep a bake; "
                "make a library override of it first (Object > Library Override > Make)")
    return None


@contextlib.contextmanager
def at_frame(scene, frame: int, evaluate: bool = False):
    """The scene evaluated at ``frame`` inside the block, and put back at its own frame afterwards.

    ``evaluate``: evaluate it even when it is at ``frame`` already (in a frame-change-pre handler the new
    frame is not evaluated yet).
    """
    current, subframe = scene.frame_current, scene.frame_subframe
    if current == frame and subframe == 0.0:
        if evaluate:
            scene.frame_set(frame)
        yield
        return
    scene.frame_set(frame)
    try:
        yield
    finally:
        scene.frame_set(current, subframe=subframe)


def is_surface_source(obj) -> bool:
    """A mesh, or an object that instances a collection (whose meshes are walked on as they are rendered);
    not a spider's own mesh (its child, or a skin an Armature modifier binds to a spider rig)."""
    if not (obj.type == "MESH" or (obj.instance_type == "COLLECTION" and obj.instance_collection is not None)):
        return False  # checked first: the cheapest test, and most objects of a crowd's scene fail it
    if spider_of(obj) is not None:
        return False
    return not any(m.type == "ARMATURE" and is_spider(m.object) for m in getattr(obj, "modifiers", ()))


def surface_objects(scene, view_layer, rig) -> list:
    """The objects ``rig`` walks on: meshes and collection instancers in its surface collection
    (recursively), else every visible one in the scene. Instances they make (a collection instance, a
    geometry-nodes scatter) count as surface too (see :func:`read_surface`)."""
    coll = rig.arachnid.surface
    if coll is not None:
        objects = [o for o in coll.all_objects if is_surface_source(o)]
        if not objects:
            raise InputError(f"The surface collection '{coll.name}' of {rig.name} has no mesh objects")
        return sorted(objects, key=lambda o: o.name)
    objects = [o for o in scene.objects if is_surface_source(o) and o.visible_get(view_layer=view_layer)]
    if not objects:
        raise InputError(f"No surface for {rig.name}: the scene has no visible mesh to walk on "
                         "(add one, or set a Surface collection)")
    return sorted(objects, key=lambda o: o.name)


def _mesh_arrays(ev, matrix) -> tuple[np.ndarray, np.ndarray] | None:
    """World-space vertices (V, 3) and triangles (T, 3) of evaluated object ``ev`` placed by ``matrix``."""
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        n_v, n_t = len(mesh.vertices), len(mesh.loop_triangles)
        if n_v == 0 or n_t == 0:
            return None
        # float32 and int32 buffers as Blender stores them (read without a per-item conversion), widened
        # after: the same values as reading them into float64 and int64 arrays.
        co = np.empty(n_v * 3, dtype=np.float32)
        position = mesh.attributes.get("position")
        if position is not None and position.data_type == "FLOAT_VECTOR" and position.domain == "POINT":
            position.data.foreach_get("vector", co)
        else:
            mesh.vertices.foreach_get("co", co)
        tri = np.empty(n_t * 3, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", tri)
    finally:
        ev.to_mesh_clear()
    m = np.array(matrix, dtype=np.float64)
    return co.astype(np.float64).reshape(-1, 3) @ m[:3, :3].T + m[:3, 3], tri.astype(np.int64).reshape(-1, 3)


def read_surface(depsgraph, objects) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) and triangles (T, 3) of the evaluated meshes (modifiers, shape keys) of
    ``objects``, and of the mesh instances they make, as the depsgraph places them (as rendered)."""
    parts = []
    for obj in objects:
        if obj.type == "MESH":
            parts.append(_mesh_arrays(obj.evaluated_get(depsgraph), obj.matrix_world))
    sources = {o.name for o in objects}
    for inst in depsgraph.object_instances:
        if not inst.is_instance or inst.parent is None or inst.parent.original.name not in sources:
            continue
        ob = inst.object
        if ob.type == "MESH" and spider_of(ob.original) is None:
            parts.append(_mesh_arrays(ob, inst.matrix_world.copy()))
    parts = [part for part in parts if part is not None]
    if not parts:
        names = ", ".join(o.name for o in objects)
        raise InputError(f"The surface meshes ({names}) have no faces to walk on")
    offsets = np.cumsum([0] + [len(v) for v, _t in parts[:-1]])
    return (np.concatenate([v for v, _t in parts]),
            np.concatenate([t + off for (_v, t), off in zip(parts, offsets, strict=True)]))


def rig_scale(rig) -> float:
    """The rig's uniform world scale; raises InputError for non-uniform, mirrored or non-finite scale."""
    m = np.array(rig.matrix_world, dtype=np.float64)
    if not np.isfinite(m).all():
        raise InputError(f"{rig.name} has an infinite or undefined location, rotation or scale; reset its transform")
    m = m[:3, :3]
    cols = np.linalg.norm(m, axis=0)
    if cols.min() <= 1e-9 or cols.max() - cols.min() > 1e-4 * cols.max() or np.linalg.det(m) < 0:
        raise InputError(f"{rig.name} has a non-uniform or negative scale; apply or reset its scale")
    return float(cols.mean())


def spider_params(rig, scene, frames: tuple[int, int] | None = None) -> SpiderParams:
    """The simulation parameters of ``rig`` from its ``arachnid`` settings, in world units.

    ``frames`` (first, last) is the range simulated (default: the scene's); a keyframed target is sampled
    over it, so the spider follows where the target goes.
    """
    s = rig.arachnid
    scale = rig_scale(rig)
    creature = adopted.creature_of(rig) if adopted.is_adopted(rig) else None
    span = (creature.span if creature is not None else s.span) * scale
    if not SPAN_RANGE_M[0] <= span <= SPAN_RANGE_M[1]:
        raise InputError(f"{rig.name} is {span:.3g} m across (its Leg Span times its scale): Arachnid walks "
                         f"spiders from {SPAN_RANGE_M[0] * 1e3:g} mm to {SPAN_RANGE_M[1] / 1e3:g} km; "
                         "change its scale")
    problem = moving_parent(rig)
    if problem:
        raise InputError(problem)
    _near_origin(rig.name, rig.matrix_world.translation, span)
    target, path = _followed(rig, live_target(rig, scene), "target", scene, frames, span)
    if s.pause_max < s.pause_min:
        raise InputError(f"{rig.name}: Pause Max ({s.pause_max:.2f} s) is shorter than Pause Min")
    speed, speed_keys, bias_keys = _keyed_settings(rig, scene, frames)
    look_at, look_at_path = _followed(rig, in_scene(s.look_at, scene), "Look At", scene, frames, span)
    return SpiderParams(
        span=span, species=s.species, speed=speed, seed=s.seed, target=target, target_path=path,
        speed_keys=speed_keys, bias_keys=bias_keys, look_at=look_at, look_at_path=look_at_path,
        wander_size=s.wander_size, wander_rate=s.wander_rate, wander_bias=s.wander_bias, gait=s.gait,
        stride=s.stride, step_height=s.step_height, body_height=s.body_height,
        pause=PauseSettings(enabled=s.pause, rate_hz=s.pause_rate, min_s=s.pause_min, max_s=s.pause_max),
        orient_interp=s.orient_interp, orient_time=s.orient_time, creature=creature,
        **direction_params(rig, scene, span),
    )


def _followed(rig, obj, what: str, scene, frames, span: float) -> tuple[tuple | None, tuple | None]:
    """Where ``obj`` (``rig``'s target or Look At object, named ``what``; None for none) is: its world position
    at the start, and (keyframed) its positions frame by frame over ``frames``, else None. Raises InputError
    for the spider itself or a non-finite or far-away position."""
    if obj is None:
        return None, None
    if obj == rig or spider_of(obj) == rig:
        raise InputError(f"{rig.name}'s {what} is the spider itself; pick another object")
    first, last = frames if frames is not None else (scene.frame_start, scene.frame_end)
    path = target_path(obj, first, last)
    here = path[0] if path is not None else tuple(float(c) for c in obj.matrix_world.translation)
    points = np.asarray(path if path is not None else [here], dtype=np.float64)
    if not np.isfinite(points).all():
        raise InputError(f"{rig.name}'s {what} {obj.name} has an infinite or undefined location; "
                         "fix its transform (or its keys)")
    _near_origin(obj.name, points[np.abs(points).max(axis=1).argmax()], span)
    return here, path


def _keyed_settings(rig, scene, frames) -> tuple[float, tuple | None, tuple | None]:
    """``rig``'s cruising speed (m/s; with a keyed Speed, the fastest of its keys), and its keyed Speed and
    Wander Bias frame by frame over ``frames`` (each capped at the top speed), or None where not keyed."""
    first, last = frames if frames is not None else (scene.frame_start, scene.frame_end)
    speed, top, _capped = speed_limit(rig)
    speed_keys = keyed.sampled(rig, "speed", first, last)
    if speed_keys is not None:
        values = np.asarray(speed_keys)
        if not np.isfinite(values).all() or values.max() > MAX_SPEED:
            raise InputError(f"{rig.name}: its keyed Speed is not a finite number of metres per second on every "
                             "frame; fix the keys")
        # A curve overshooting below 0 between keys stops the spider there.
        speed_keys = tuple(np.clip(values, 0.0, top).tolist())
        speed = max(max(speed_keys), 1e-9)
    bias_keys = keyed.sampled(rig, "wander_bias", first, last)
    if bias_keys is not None and not np.isfinite(bias_keys).all():
        raise InputError(f"{rig.name}: its keyed Wander Bias is not a finite number on every frame; fix the keys")
    return speed, speed_keys, bias_keys


def in_scene(obj, scene):
    """``obj``, or None when it is None or not in ``scene`` (deleted, or unlinked from every collection of the
    scene, still set in a field): such an object counts as none."""
    return obj if obj is not None and scene.objects.get(obj.name) == obj else None


def live_target(rig, scene):
    """``rig``'s target object, or None when it has none or it is not in ``scene`` (see :func:`in_scene`)."""
    return in_scene(rig.arachnid.target, scene)


def speed_limit(rig) -> tuple[float, float, bool]:
    """``rig``'s cruising speed (m/s) as walked, its species' top speed at its size (m/s), and whether the
    setting was above the top speed (then it is capped to it). Raises InputError for a non-finite speed."""
    s = rig.arachnid
    if not math.isfinite(s.speed) or s.speed > MAX_SPEED:  # Blender stores an infinite speed as 3.4e38
        raise InputError(f"{rig.name}: Speed is not a finite number of metres per second; set a speed")
    top = top_speed_spans(rig) * s.span * rig_scale(rig)
    # Blender stores the speed as a single-precision float: a speed set to the top speed may read a hair above.
    capped = s.speed > top * (1.0 + 1e-6)
    return (top if capped else s.speed), top, capped


def top_speed_spans(rig) -> float:
    """``rig``'s top cruising speed in leg spans per second."""
    return ADOPTED_TOP_SPEED_SPANS if adopted.is_adopted(rig) else SPECIES[rig.arachnid.species].top_speed_spans


def creature_name(rig) -> str:
    """What ``rig`` is, for messages: its species, or 'adopted rig'."""
    return "adopted rig" if adopted.is_adopted(rig) else rig.arachnid.species


def moving_parent(rig) -> str | None:
    """Why ``rig`` cannot walk because something moves it as a whole (an animated parent, a constraint on it
    or a parent), or None. The walk is simulated in world space from where the rig stands at the start."""
    obj = rig
    while obj is not None:
        anim = obj.animation_data
        animated = obj is not rig and anim is not None and (anim.action is not None or len(anim.drivers)
                                                             or len(anim.nla_tracks))
        if animated or len(obj.constraints):
            what = "has constraints" if len(obj.constraints) else "is animated"
            whose = "it" if obj is rig else f"its parent {obj.name}"
            return (f"{rig.name} would be carried along while it walks: {whose} {what}. Clear the parent "
                    "(Alt+P, keep transform) or the constraints, then bake (a spider on a moving surface rides "
                    "it by itself: no parent needed)")
        obj = obj.parent
    return None


def _near_origin(name: str, point, span: float) -> None:
    """Raises InputError when ``point`` (3,) is too far from the world origin for a walk of span ``span``."""
    far = float(np.abs(np.asarray(point, dtype=np.float64)).max())
    if far > FAR_FROM_ORIGIN_SPANS * span:
        raise InputError(f"{name} is {far:.0f} m from the world origin: for a spider of {span:.3g} m span Blender's "
                         f"single-precision geometry is too coarse beyond {FAR_FROM_ORIGIN_SPANS * span:.0f} m; "
                         "move the scene nearer the origin")


TRANSFORM_PATHS = ("location", "rotation_euler", "rotation_quaternion", "rotation_axis_angle", "scale")


def transform_fcurves(obj) -> list:
    """The fcurves of ``obj``'s own action that move it (layered actions on 4.4+, legacy on 4.2)."""
    anim = obj.animation_data
    action = anim.action if anim is not None else None
    fcurves = keys.fcurves_of(obj, action) if action is not None else None
    return [fc for fc in fcurves or () if fc.data_path in TRANSFORM_PATHS and not fc.mute]


def _local_matrix_at(obj, fcurves, frame: float):
    """``obj``'s own transform (location, rotation, scale) at ``frame``, its fcurves evaluated there."""
    from mathutils import Matrix, Vector

    loc, scale = obj.location.copy(), obj.scale.copy()
    euler, quat, axis_angle = obj.rotation_euler.copy(), obj.rotation_quaternion.copy(), list(obj.rotation_axis_angle)
    channels = {"location": loc, "scale": scale, "rotation_euler": euler, "rotation_quaternion": quat,
                "rotation_axis_angle": axis_angle}
    for fc in fcurves:
        channels[fc.data_path][fc.array_index] = fc.evaluate(frame)
    mode = obj.rotation_mode
    if mode == "QUATERNION":
        rotation = quat.normalized().to_matrix()
    elif mode == "AXIS_ANGLE":
        rotation = Matrix.Rotation(axis_angle[0], 3, Vector(axis_angle[1:]))
    else:
        euler.order = mode
        rotation = euler.to_matrix()
    return Matrix.LocRotScale(loc, rotation, scale)


def target_path(obj, first: int, last: int) -> tuple | None:
    """Where ``obj`` is at each frame ``first``..``last`` (world space), or None when nothing moves it.

    Keyframes on the object and its parents (object parenting) are evaluated frame by frame. Constraints,
    drivers and NLA strips are not (an object moved only by them is taken to stay where it is now).
    """
    chain, o = [], obj
    while o is not None:
        chain.append((o, transform_fcurves(o)))
        o = o.parent if o.parent_type == "OBJECT" else None
    if not any(fcurves for _o, fcurves in chain):
        return None
    # The live preview asks every frame: sample again only when a key, a transform or the range changed.
    key = (first, last, *(_animation_signature(o, fcurves) for o, fcurves in chain))
    found = _paths.get(key)
    if found is None:
        if len(_paths) > 64:
            _paths.clear()
        found = _paths[key] = _sample_path(chain, first, last)
    return found


_paths: dict[tuple, tuple] = {}


def _animation_signature(obj, fcurves) -> tuple:
    """Everything that decides where ``obj`` is over time, as a hashable value."""
    signatures = [keys.fcurve_signature(fc) for fc in fcurves]
    # The channels no key drives (the keyed ones show the current frame's value: not part of the path).
    driven = {(fc.data_path, fc.array_index) for fc in fcurves}
    static = tuple(round(float(v), 9) for path in TRANSFORM_PATHS
                   for i, v in enumerate(getattr(obj, path)) if (path, i) not in driven)
    parent = tuple(round(v, 9) for row in obj.matrix_parent_inverse for v in row)
    held = obj.parent.matrix_world if obj.parent is not None and obj.parent_type != "OBJECT" else ()
    return (obj.name, obj.rotation_mode, static, parent, tuple(round(v, 9) for row in held for v in row),
            tuple(signatures))


def _sample_path(chain, first: int, last: int) -> tuple:
    """World positions of ``chain[0]`` over frames ``first``..``last`` (see :func:`target_path`)."""
    # After the last key every channel holds still (unless it extrapolates or cycles): sample up to it.
    ends = [fc.range()[1] for _o, fcurves in chain for fc in fcurves]
    if any(fc.modifiers or fc.extrapolation != "CONSTANT" for _o, fcurves in chain for fc in fcurves):
        stop = last
    else:
        stop = max(first, min(last, int(np.ceil(max(ends)))))
    top = chain[-1][0]
    base = top.parent.matrix_world if top.parent is not None else None  # a bone or vertex parent: held still
    path = []
    for frame in range(first, stop + 1):
        world = None
        for o, fcurves in reversed(chain):
            local = _local_matrix_at(o, fcurves, frame)
            if world is None:
                world = base @ o.matrix_parent_inverse @ local if base is not None else local
            else:
                world = world @ o.matrix_parent_inverse @ local
        path.append(tuple(float(c) for c in world.translation))
    return tuple(path)


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def rig_start(rig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rig origin (3,), its forward +Y (3,) and up +Z (3,) in world space: where the walk starts."""
    m = np.array(rig.matrix_world, dtype=np.float64)
    return m[:3, 3].copy(), m[:3, 1] / np.linalg.norm(m[:3, 1]), m[:3, 2] / np.linalg.norm(m[:3, 2])


# ---------------------------------------------------------------------- directing the walk: path, waypoints

def live_path(rig, scene):
    """``rig``'s path object, or None when it has none or it is not in ``scene`` (see :func:`in_scene`)."""
    return in_scene(rig.arachnid.path, scene)


def waypoint_objects(rig) -> list:
    """The empties of ``rig``'s waypoints collection (recursively) in visiting order: by their Order
    (``obj.arachnid.waypoint_order``), then by name. Empty when it has no waypoints collection; raises
    InputError when the collection holds no empties."""
    coll = rig.arachnid.waypoints
    if coll is None:
        return []
    empties = [o for o in coll.all_objects if o.type == "EMPTY"]
    if not empties:
        raise InputError(f"The waypoints collection '{coll.name}' of {rig.name} has no empties; add empties "
                         "to it (Add > Empty) or clear the field")
    return sorted(empties, key=lambda o: (o.arachnid.waypoint_order, o.name))


def direction_objects(rig, scene) -> list:
    """The objects ``rig``'s path and waypoints are read from: its path curve (when in ``scene``) and its
    waypoint empties; raises InputError as :func:`waypoint_objects`."""
    curve = live_path(rig, scene)
    return ([] if curve is None else [curve]) + waypoint_objects(rig)


def direction_params(rig, scene, span: float) -> dict:
    """The SpiderParams fields of ``rig``'s path and waypoints (``path``, ``path_cyclic``, ``waypoints``,
    ``waypoint_waits``), in world space as they are now; raises InputError for a path that is not a curve or
    has no points, a waypoints collection without empties, non-finite or far-away points."""
    out: dict = {}
    curve = live_path(rig, scene)
    if curve is not None:
        if curve.type != "CURVE":
            raise InputError(f"{rig.name}'s path {curve.name} is a {curve.type.lower()}, not a curve; "
                             "pick a Curve object (Add > Curve)")
        chains, cyclic = curve_chains(curve, span)
        if not chains:
            raise InputError(f"{rig.name}'s path {curve.name} has no points; draw the curve, or clear the field")
        points = np.concatenate([np.asarray(c, dtype=np.float64) for c in chains])
        if not np.isfinite(points).all():
            raise InputError(f"{rig.name}'s path {curve.name} has an infinite or undefined point; fix its "
                             "transform or points")
        _near_origin(curve.name, points[np.abs(points).max(axis=1).argmax()], span)
        out.update(path=chains, path_cyclic=cyclic)
    empties = waypoint_objects(rig)
    if empties:
        points = []
        for o in empties:
            p = tuple(float(c) for c in o.matrix_world.translation)
            if not np.isfinite(p).all():
                raise InputError(f"{rig.name}'s waypoint {o.name} has an infinite or undefined location; fix "
                                 "its transform")
            _near_origin(o.name, p, span)
            points.append(p)
        out.update(waypoints=tuple(points), waypoint_waits=tuple(float(o.arachnid.waypoint_wait) for o in empties))
    return out


def curve_chains(obj, span: float) -> tuple[tuple, tuple[bool, ...]]:
    """The curve object ``obj`` as world-space point chains, one per spline, and whether each is closed.

    Read from the evaluated curve (modifiers, NURBS and Bezier evaluated as Blender draws them) as its
    wire mesh; a curve drawn as a surface (bevel, extrude, a filled 2D curve) is evaluated from its splines
    instead (Bezier and poly exactly, NURBS along their control points; modifiers then do not apply).
    Cached by everything that decides the result (the live preview asks every frame).
    """
    key = _curve_signature(obj, span)
    found = _curves.get(key)
    if found is None:
        if len(_curves) > 32:
            _curves.clear()
        found = _curves[key] = _read_curve(obj, span)
    return found


_curves: dict[tuple, tuple] = {}


def _rna_signature(struct) -> tuple:
    """The plain values (numbers, flags, enums, strings, linked names) of an RNA struct, as a hashable."""
    values = []
    for prop in struct.bl_rna.properties:
        if prop.identifier == "rna_type":
            continue
        if prop.type in {"BOOLEAN", "INT", "FLOAT", "ENUM", "STRING"}:
            value = getattr(struct, prop.identifier, None)
            if prop.type == "ENUM" and isinstance(value, set):
                value = tuple(sorted(value))
            elif hasattr(value, "__len__") and not isinstance(value, str):
                value = tuple(value)
            values.append((prop.identifier, value))
        elif prop.type == "POINTER":
            value = getattr(struct, prop.identifier, None)
            values.append((prop.identifier, getattr(value, "name", None)))
    return tuple(values)


def _curve_signature(obj, span: float) -> tuple:
    data = obj.data
    splines = []
    for sp in data.splines:
        if sp.type == "BEZIER":
            pts = sp.bezier_points
            arr = np.empty((3, 3 * len(pts)), dtype=np.float32)
            for row, attr in zip(arr, ("co", "handle_left", "handle_right"), strict=True):
                pts.foreach_get(attr, row)
        else:
            pts = sp.points
            arr = np.empty(4 * len(pts), dtype=np.float32)
            pts.foreach_get("co", arr)
        splines.append((sp.type, sp.use_cyclic_u, sp.resolution_u, sp.order_u, sp.use_endpoint_u, sp.use_bezier_u,
                        arr.tobytes()))
    shape = (data.dimensions, data.resolution_u, data.bevel_depth, data.extrude, data.bevel_mode,
             getattr(data.bevel_object, "name", None), data.fill_mode, data.offset)
    modifiers = tuple((m.type, _rna_signature(m)) for m in obj.modifiers)
    return (obj.name, round(span, 9), tuple(round(v, 9) for row in obj.matrix_world for v in row), shape,
            tuple(splines), modifiers)


def _read_curve(obj, span: float) -> tuple[tuple, tuple[bool, ...]]:
    import bpy

    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    chains = None
    mesh = ev.to_mesh()
    try:
        if mesh is not None and len(mesh.polygons) == 0:
            n_v, n_e = len(mesh.vertices), len(mesh.edges)
            co = np.empty(3 * n_v, dtype=np.float64)
            mesh.vertices.foreach_get("co", co)
            edges = np.empty(2 * n_e, dtype=np.int64)
            mesh.edges.foreach_get("vertices", edges)
            chains = _edge_chains(co.reshape(-1, 3), edges.reshape(-1, 2))
    finally:
        ev.to_mesh_clear()
    if chains is None:
        chains = _spline_chains(obj.data, span)
    m = np.array(ev.matrix_world, dtype=np.float64)
    world = tuple(tuple(map(tuple, (pts @ m[:3, :3].T + m[:3, 3]).tolist())) for pts, _closed in chains)
    return world, tuple(closed for _pts, closed in chains)


def _edge_chains(co: np.ndarray, edges: np.ndarray) -> list[tuple[np.ndarray, bool]]:
    """The chains of a wire mesh (vertices (V, 3), edges (E, 2)) in vertex order: each connected piece from
    its lowest-numbered end (or, closed, its lowest vertex toward the next one), and whether it is closed."""
    n = len(co)
    neighbours: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges.tolist():
        if a != b:
            neighbours[a].append(b)
            neighbours[b].append(a)
    seen = np.zeros(n, dtype=bool)
    chains = []
    ends = [v for v in range(n) if len(neighbours[v]) != 2]
    for first in ends + list(range(n)):
        if seen[first]:
            continue
        closed = len(neighbours[first]) == 2
        order, prev, here = [first], -1, first
        seen[first] = True
        while True:
            options = [v for v in neighbours[here] if v != prev and not seen[v]]
            if not options:
                break
            nxt = min(options) if here != first else min(options, key=lambda v: (v < first, v))
            order.append(nxt)
            seen[nxt] = True
            prev, here = here, nxt
        closed = closed and first in neighbours[here] and len(order) > 2
        chains.append((co[order], closed))
    return chains


def _spline_chains(data, span: float) -> list[tuple[np.ndarray, bool]]:
    """The splines of curve data ``data`` as object-space chains (Bezier segments sampled at least every
    0.05 leg spans and at the curve's resolution), and whether each is closed."""
    from mathutils.geometry import interpolate_bezier

    chains = []
    for sp in data.splines:
        if sp.type == "BEZIER":
            pts = list(sp.bezier_points)
            if not pts:
                continue
            pairs = list(zip(pts[:-1], pts[1:], strict=True)) + ([(pts[-1], pts[0])] if sp.use_cyclic_u else [])
            out = [np.array(pts[0].co)]
            for a, b in pairs:
                hull = (b.handle_left - a.handle_right).length + (a.handle_right - a.co).length \
                    + (b.co - b.handle_left).length
                n = int(min(1024, max(sp.resolution_u, math.ceil(hull / (0.05 * span)))))
                seg = interpolate_bezier(a.co, a.handle_right, b.handle_left, b.co, n + 1)
                out.extend(np.array(v) for v in seg[1:])
            points = np.array(out)
            if sp.use_cyclic_u and len(points) > 2:
                points = points[:-1]  # the closing point is the first again
        else:
            points = np.array([tuple(p.co)[:3] for p in sp.points], dtype=np.float64).reshape(-1, 3)
        if len(points):
            chains.append((points, bool(sp.use_cyclic_u) and len(points) > 2))
    return chains


def course_problem(rig, exc) -> str:
    """The message for a ``direct.CourseError`` raised walking ``rig``'s path or waypoints, naming them."""
    text = str(exc)
    if exc.waypoint is not None:
        empties = waypoint_objects(rig)
        if exc.waypoint < len(empties):
            text = text.replace(f"waypoint {exc.waypoint + 1}", f"waypoint {empties[exc.waypoint].name}")
    elif rig.arachnid.path is not None:
        text = text.replace("the path", f"the path {rig.arachnid.path.name}", 1)
    return f"{rig.name}: {text[:1].upper()}{text[1:]}"
