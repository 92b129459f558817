"""Surfaces that move or deform over time, as the bake and the preview read them frame by frame.

A walk on a surface that moves by itself is simulated on the surface as it is at the walk's first frame (its
own frame: steering, wander, route and footholds happen there) and each frame's record is carried onto the
surface as that frame evaluates it (see ``sim.moving``):

* when every surface object moves by one common rigid transform (keys, parents, constraints, drivers) and
  none deforms, by that transform (nothing is read from the meshes): from the keys where only keys move the
  objects (no scene evaluation: the bake visits no frame, a render of the preview is right), else from the
  objects' evaluated world matrices;
* otherwise (an armature, shape keys, a Wave or another time-dependent modifier, objects moving differently,
  a scale animation) by the evaluated vertices of that frame, which must be the same triangles as at the
  start: a surface whose triangles change (a Remesh whose result changes, a Geometry Nodes scatter that
  grows) is refused with a message naming it.

A static surface never gets here (``session`` builds no motion for it): its walk is what it always was.
Targets and Look At points are mapped the other way: their world positions on each frame into the surface's
start frame, so a spider on a turntable walks to a target that stands beside it.
"""

from __future__ import annotations

import dataclasses

import bpy
import numpy as np
from mathutils.bvhtree import BVHTree

from ..sim.ik import IKSolver
from ..sim.moving import Deformation, MotionSettings, carry_rigid, common_transform, to_surface_frame
from ..sim.surface import canonical_triangles
from . import keys, scene_io
from .scene_io import InputError

#: Modifiers whose result follows other objects or textures (a Displace by an animated empty's coordinates, a
#: Shrinkwrap onto a moving target): on a surface that moves, they may deform it too. With
#: ``scene_io.TIME_MODIFIERS`` (those that change by themselves) they mark an object whose mesh is read again.
_FOLLOWING_MODIFIERS = {"DISPLACE", "SHRINKWRAP", "CAST", "SIMPLE_DEFORM", "SMOOTH", "LAPLACIANDEFORM", "WARP"}
_DEFORMING_MODIFIERS = scene_io.TIME_MODIFIERS | _FOLLOWING_MODIFIERS

#: Object properties whose animation moves the object without changing its mesh: its transform and the delta one.
_MOVING_PATHS = frozenset(scene_io.TRANSFORM_PATHS) | {f"delta_{path}" for path in scene_io.TRANSFORM_PATHS}


def deforms_by_itself(obj, self_updating: set[str]) -> bool:
    """Whether ``obj``'s evaluated mesh (not only its world matrix) may change over time: keys or drivers on
    anything of it but its transform (a modifier's settings), NLA strips, keyed shape keys or mesh data,
    modifiers that deform over time or follow other objects, or an object seen updating by itself
    (``self_updating``, names; see ``session.SELF_UPDATING``)."""
    if obj.name in self_updating:
        return True
    # Keys or drivers on anything but the transform (a modifier's setting, a custom property a driver reads):
    # the mesh may change with them (a keyed Solidify thickness, a Decimate ratio).
    anim = obj.animation_data
    if anim is not None:
        if any(d.data_path not in _MOVING_PATHS for d in anim.drivers):
            return True
        if anim.action is not None and any(fc.data_path not in _MOVING_PATHS
                                           for fc in keys.fcurves_of(obj, anim.action) or ()):
            return True
        if len(anim.nla_tracks):
            return True
    data = obj.data
    if data is not None and getattr(data, "animation_data", None) is not None:
        return True
    keys_anim = getattr(getattr(data, "shape_keys", None), "animation_data", None)
    if keys_anim is not None:
        return True
    return any(m.type in _DEFORMING_MODIFIERS for m in getattr(obj, "modifiers", ()))


def keyed_chain(obj) -> list | None:
    """``obj`` and its parents as [(object, its transform fcurves)] when nothing but keyframes on location,
    rotation and scale moves them (no constraints, drivers, NLA strips, delta transforms, or parents other
    than objects): their world matrix on any frame is then their keys evaluated there, with no scene
    evaluation. None otherwise."""
    chain = []
    while obj is not None:
        anim = obj.animation_data
        if len(obj.constraints) or (anim is not None and (len(anim.drivers) or len(anim.nla_tracks))):
            return None
        if any(abs(v) > 0.0 for v in (*obj.delta_location, *obj.delta_rotation_euler)) or \
                tuple(obj.delta_rotation_quaternion) != (1.0, 0.0, 0.0, 0.0) or tuple(obj.delta_scale) != (1, 1, 1):
            return None
        fcurves = scene_io.transform_fcurves(obj)
        action = anim.action if anim is not None else None
        if action is not None:
            every = keys.fcurves_of(obj, action) or ()
            if any(fc.data_path.startswith("delta_") for fc in every):
                return None
        chain.append((obj, fcurves))
        if obj.parent is not None and obj.parent_type != "OBJECT":
            return None
        obj = obj.parent
    return chain


def keyed_matrix(chain: list, frame: float) -> np.ndarray:
    """(4, 4) the world matrix at ``frame`` of the first object of ``chain`` (from :func:`keyed_chain`)."""
    world = None
    for obj, fcurves in reversed(chain):
        local = scene_io._local_matrix_at(obj, fcurves, frame)  # as a keyed target's path is sampled
        world = local if world is None else world @ obj.matrix_parent_inverse @ local
    return np.array(world, dtype=np.float64)


class SurfaceMotion:
    """How one surface moves from the walk's first frame: its objects and their world matrices there, and the
    :class:`~..sim.moving.Deformation` of the simulated surface (its triangles are the first frame's).

    Built at the first frame (the scene evaluated there) by :func:`for_surface`.
    """

    def __init__(self, scene, objects, world, depsgraph, self_updating: set[str],
                 settings: MotionSettings | None = None):
        self.names = tuple(o.name for o in objects)
        self.starts = [np.array(o.matrix_world, dtype=np.float64) for o in objects]
        self.deforming = [deforms_by_itself(o, self_updating) for o in objects]
        self.deforms = any(self.deforming)
        self.settings = settings or MotionSettings()
        # Moved only by keys: their matrices on any frame without evaluating the scene (checked against the
        # evaluated ones here, at the first frame).
        chains = None if self.deforms else [keyed_chain(o) for o in objects]
        frame = scene.frame_current + scene.frame_subframe
        if chains is not None and (any(c is None for c in chains) or any(
                np.abs(keyed_matrix(c, frame) - m).max() > 1e-5 * (1.0 + np.abs(m[:3, 3]).max())
                for c, m in zip(chains, self.starts, strict=True))):
            chains = None
        if chains is not None:  # the start as the keys give it: at the first frame the surface has not moved
            self.starts = [keyed_matrix(c, frame) for c in chains]
        # Only the chains' lengths are kept (see :meth:`matrices`): no fcurve outlives this call.
        self.chain_lengths = None if chains is None else [len(c) for c in chains]
        self.deformation = Deformation(world.surface, self.settings)
        # Each object's vertices in the simulated surface (None when instances or meshes without faces make the
        # blocks unknowable): an object that does not deform is placed by its own matrix, never read again.
        self.blocks = _vertex_blocks(objects, depsgraph, len(world.surface.vertices))
        self._block_triangles = None if self.blocks is None else [
            self._keys(world.surface.triangles[(world.surface.triangles[:, 0] >= a)
                                               & (world.surface.triangles[:, 0] < b)]) for a, b in self.blocks]

    def _keys(self, triangles: np.ndarray) -> np.ndarray:
        """One integer per canonical triangle (T, 3) of this surface's vertex indices; above 2**21 vertices (three
        indices no longer fit one int64) one row each, compared as rows."""
        n = len(self.deformation.rest.vertices)
        if n < 2**21:
            return (triangles[:, 0] * n + triangles[:, 1]) * n + triangles[:, 2]
        rows = np.ascontiguousarray(triangles, dtype=np.int64)
        return rows.view(np.dtype((np.void, 24))).ravel()

    def objects(self, scene) -> list:
        """The surface objects in ``scene`` now; raises InputError when one is gone (a modal bake)."""
        found = [scene.objects.get(name) for name in self.names]
        missing = [name for name, obj in zip(self.names, found, strict=True) if obj is None]
        if missing:
            raise InputError(f"The surface object {missing[0]} was removed or renamed during the bake; "
                             "nothing was written")
        return found

    def _same_triangles(self, verts: np.ndarray, tris: np.ndarray) -> bool:
        """Whether ``verts`` (V, 3) and ``tris`` (T, 3), read at some frame, are the first frame's vertices
        (their number) and triangles (any order): the simulated surface's, and as many dropped for no area."""
        rest = self.deformation.rest
        canon = canonical_triangles(tris)
        if len(verts) != len(rest.vertices) or len(canon) != len(rest.triangles) + rest.dropped:
            return False
        if not rest.dropped:
            return bool(np.array_equal(canon, rest.triangles))
        return bool(np.isin(self._keys(rest.triangles), self._keys(canon)).all())

    def _block_vertices(self, scene, objects, depsgraph, frame) -> np.ndarray | None:
        """(V, 3) the surface's vertices now, object by object: an object that does not deform placed by its
        matrix (its first-frame vertices moved with it), one that does read from its evaluated mesh (checked to
        keep its triangles). None when a mesh must be read and ``depsgraph`` is None (see :meth:`now`)."""
        rest = self.deformation.rest.vertices
        nows = self.matrices(scene, objects, frame)
        if nows is None:
            return None
        parts = []
        for k, (obj, (a, b)) in enumerate(zip(objects, self.blocks, strict=True)):
            if b == a:
                continue
            if not self.deforming[k]:
                t = nows[k] @ np.linalg.inv(self.starts[k])
                parts.append(rest[a:b] if np.abs(t - np.eye(4)).max() <= self.settings.rigid_tol
                             else rest[a:b] @ t[:3, :3].T + t[:3, 3])
                continue
            if callable(depsgraph):
                depsgraph = depsgraph()
            if depsgraph is None:
                return None
            found = scene_io._mesh_arrays(obj.evaluated_get(depsgraph), obj.matrix_world)  # as read_surface
            verts, tris = found if found is not None else (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
            kept = self._block_triangles[k]
            canon = canonical_triangles(tris + a) if len(tris) else tris
            if len(verts) != b - a or not len(kept) <= len(canon) <= len(kept) + self.deformation.rest.dropped \
                    or not np.isin(kept, self._keys(canon)).all():
                self._refuse(scene, len(tris), obj.name)
            parts.append(verts)
        return np.concatenate(parts)

    def _refuse(self, scene, count: int, name: str | None = None) -> None:
        rest = self.deformation.rest
        raise InputError(f"The surface ({name or ', '.join(self.names)}) changes its triangles between frames "
                         f"(frame {scene.frame_current} has {count} where the first frame had "
                         f"{len(rest.triangles) + rest.dropped if name is None else 'others'}): Arachnid walks on "
                         "surfaces that move and deform but keep their triangles; apply or fix the modifier that "
                         "rebuilds the mesh, or bake the frames where it holds still")

    def decided_alike(self, objects, self_updating: set[str]) -> bool:
        """Whether ``objects`` would be judged as when this motion was built: the same objects deforming, and
        moved by keys alone or not (cheap: nothing is evaluated)."""
        deforming = [deforms_by_itself(o, self_updating) for o in objects]
        if deforming != self.deforming:
            return False
        return self.deforms or (self.chain_lengths is not None) == all(keyed_chain(o) is not None for o in objects)

    @property
    def keyed(self) -> bool:
        """Whether only keys move the surface (rigidly or not, it is read without evaluating the scene)."""
        return self.chain_lengths is not None

    def matrices(self, scene, objects, frame: float | None = None) -> list[np.ndarray]:
        """The surface objects' (4, 4) world matrices at ``frame`` (default: the scene's current frame): from
        their keys when only keys move them (right even where the scene is not evaluated at that frame, as under
        a render), else as evaluated; None when ``frame`` is not the current one and the keys alone no longer
        place them (edited since: the scene must be evaluated there)."""
        if self.chain_lengths is not None:
            frame = scene.frame_current + scene.frame_subframe if frame is None else frame
            # The chains are found again from the objects each time: this motion is cached across operator
            # calls, and an undo or an edit may have freed the fcurves found when it was built.
            chains = [keyed_chain(o) for o in objects]
            if all(c is not None and len(c) == n for c, n in zip(chains, self.chain_lengths, strict=True)):
                return [keyed_matrix(chain, frame) for chain in chains]
            if frame != scene.frame_current + scene.frame_subframe:
                return None  # no longer moved by keys alone: the scene must be evaluated at that frame
        return [np.array(o.matrix_world, dtype=np.float64) for o in objects]

    def now(self, scene, depsgraph, frame: float | None = None) -> FrameSurface | None:
        """The surface as the scene is evaluated now (at the frame wanted). ``depsgraph``: the evaluated
        depsgraph, or a function returning it (fetched only when a deformed mesh must be read: fetching it may
        evaluate the scene), or None when it must not be fetched: then None where the meshes must be read.
        ``frame``: only for a surface that only keys move (:attr:`keyed`), the frame wanted when the scene is not
        evaluated there (None: the current one)."""
        objects = self.objects(scene)
        if not self.deforms:
            matrices = self.matrices(scene, objects, frame)
            if matrices is None:
                return None
            t = common_transform(self.starts, matrices, self.settings.rigid_tol)
            if t is not None:
                still = np.abs(t - np.eye(4)).max() <= self.settings.rigid_tol
                return FrameSurface(self, None if still else t, None)
        if self.blocks is not None:
            verts = self._block_vertices(scene, objects, depsgraph, frame)
            if verts is None:
                return None
        else:
            if callable(depsgraph):
                depsgraph = depsgraph()
            if depsgraph is None:
                return None
            verts, tris = scene_io.read_surface(depsgraph, objects)
            if not self._same_triangles(verts, tris):
                self._refuse(scene, len(tris))
        if np.array_equal(verts, self.deformation.rest.vertices):
            return FrameSurface(self, None, None)
        return FrameSurface(self, None, verts)


class FrameSurface:
    """The surface of one frame relative to the walk's first frame: unmoved, moved rigidly by ``transform``
    (4, 4), or deformed to ``vertices`` (V, 3, world)."""

    __slots__ = ("motion", "transform", "vertices", "_bvh")

    def __init__(self, motion: SurfaceMotion, transform: np.ndarray | None, vertices: np.ndarray | None):
        self.motion, self.transform, self.vertices = motion, transform, vertices
        self._bvh = None

    def carry(self, spider, rec):
        """The frame record ``rec`` (simulated on the first frame's surface) on this frame's surface."""
        if self.transform is not None:
            return carry_rigid(rec, self.transform)
        if self.vertices is not None:
            return self.motion.deformation.carry(spider, rec, self.vertices)
        return rec

    def carry_all(self, spiders: list, recs: list, solver=None) -> list:
        """:meth:`carry` for several spiders (legs solved in one batch; ``solver``: see
        ``Deformation.carry_all``)."""
        if self.vertices is not None:
            return self.motion.deformation.carry_all(spiders, recs, self.vertices, solver)
        return [self.carry(spider, rec) for spider, rec in zip(spiders, recs, strict=True)]

    def to_surface(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) of this frame in the surface's first-frame world space (N, 3)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.transform is not None:
            return to_surface_frame(points, self.transform)
        if self.vertices is not None:
            if self._bvh is None:
                tris = self.motion.deformation.triangles
                self._bvh = BVHTree.FromPolygons(self.vertices.tolist(), tris.tolist(), all_triangles=True)
            return self.motion.deformation.to_rest(points, self.vertices, self._bvh)
        return points


_motions: dict = {}
_MAX_MOTIONS = 4


def _vertex_blocks(objects, depsgraph, total: int) -> list[tuple[int, int]] | None:
    """Where each of ``objects``' vertices are in the surface ``scene_io.read_surface`` reads from them (``total``
    vertices): [(first, end)] per object in order; None when the objects are not all meshes or something else
    adds vertices (instances they make)."""
    if any(o.type != "MESH" for o in objects):
        return None
    counts = []
    for obj in objects:
        mesh = obj.evaluated_get(depsgraph).data
        counts.append(len(mesh.vertices) if len(mesh.polygons) else 0)  # read_surface skips meshes without faces
    if sum(counts) != total:
        return None
    ends = np.cumsum(counts)
    return [(int(e - c), int(e)) for c, e in zip(counts, ends, strict=True)]


def for_surface(scene, key, objects, world, depsgraph, self_updating: set[str], keep: bool = True) -> SurfaceMotion:
    """The motion of the surface of these ``objects`` fingerprinted ``key`` (``session.SurfaceKey``) whose
    first-frame world is ``world``; built once per key (``scene`` evaluated at the first frame), and cached only
    with ``keep`` (False: the scene is not at that frame, as under a render)."""
    if not keep:
        return SurfaceMotion(scene, objects, world, depsgraph, self_updating)
    found = _motions.get(key)
    # What decided how it moves (which objects deform, whether keys alone move it) may have changed since it
    # was built with the same fingerprint (a modifier keyed, an object's animation cleared): then build it anew.
    if found is None or found.deformation.rest is not world.surface or not found.decided_alike(objects, self_updating):
        if len(_motions) >= _MAX_MOTIONS:
            _motions.pop(next(iter(_motions)))
        found = _motions[key] = SurfaceMotion(scene, objects, world, depsgraph, self_updating)
    return found


def clear() -> None:
    _motions.clear()


def surface_frame_params(scene, motion: SurfaceMotion, params, first: int, last: int):
    """``params`` with its target and Look At (world points, frame by frame from ``first``) mapped into the
    surface's first-frame world space over ``first``..``last``; ``params`` itself when it follows neither.
    Evaluates the scene at every frame of the range and leaves it at ``first``; not while a render runs (the
    preview's walk is then provisional, rebuilt after it: the render must not see frames jump)."""
    wanted = [(name, getattr(params, name), getattr(params, f"{name}_path"))
              for name in ("target", "look_at") if getattr(params, name) is not None]
    if not wanted or bpy.app.is_job_running("RENDER"):
        return params
    n = last - first + 1
    paths = {name: np.array([path[min(k, len(path) - 1)] if path is not None else point for k in range(n)],
                            dtype=np.float64) for name, point, path in wanted}
    mapped = {name: np.empty_like(p) for name, p in paths.items()}
    from .preview import held  # (preview imports this module)

    with held():  # the frames visited pose no previewed spider
        _map_paths(scene, motion, paths, mapped, first, n)
    changes = {}
    for name in mapped:
        pts = tuple(tuple(float(c) for c in row) for row in mapped[name])
        changes[name] = pts[0]
        changes[f"{name}_path"] = pts
    return dataclasses.replace(params, **changes)


def _map_paths(scene, motion: SurfaceMotion, paths: dict, mapped: dict, first: int, n: int) -> None:
    """``mapped[name][k]`` = ``paths[name][k]`` (world, frame ``first + k``) in the surface's first-frame space."""
    moved = False
    try:
        for k, frame in enumerate(range(first, first + n)):
            surface = _surface_at(scene, motion, frame)
            if surface is None:
                scene.frame_set(frame)
                moved = True
                surface = motion.now(scene, bpy.context.evaluated_depsgraph_get)
            for name, p in paths.items():
                mapped[name][k] = surface.to_surface(p[k])[0]
    finally:
        if moved:
            scene.frame_set(first)


def carry_bake(scene, sims, start: int) -> None:
    """Carry the kept records of every written spider of ``sims`` ([(group of session.Prepared, Simulation)])
    onto its surface frame by frame from ``start`` (the scene evaluated at each; put back at its frame after).
    Raises InputError (nothing written yet) when a surface's triangles change."""
    jobs = [(p, sim.spiders[i], sim.records[i]) for group, sim in sims for i, p in enumerate(group)
            if p.write and p.motion is not None]
    if not jobs:
        return
    from .preview import held  # (preview imports this module)

    with held():  # the frames visited pose no previewed spider (the rigs being baked among them)
        _carry_records(scene, jobs, start)


def _carry_records(scene, jobs, start: int) -> None:
    # The spiders on each moving surface, carried together (one leg solve a frame for all of them whose legs
    # have as many bones: one solver batch holds one leg shape).
    by_motion: dict[tuple, list] = {}
    for job in jobs:
        by_motion.setdefault((id(job[0].motion), job[1].solver.lengths.shape[1]), []).append(job)
    groups = []
    for members in by_motion.values():
        spiders = [spider for _p, spider, _records in members]
        solver = spiders[0].solver if len(spiders) == 1 else IKSolver.concat([sp.solver for sp in spiders])
        groups.append((members[0][0].motion, spiders, [records for _p, _sp, records in members], solver))
    count = max(len(records) for _p, _sp, records in jobs)
    current, subframe = scene.frame_current, scene.frame_subframe
    evaluated = None  # the frame the scene was last evaluated at here
    try:
        for k in range(count):
            for motion, spiders, records, solver in groups:
                surface = _surface_at(scene, motion, start + k)
                if surface is None:  # the scene evaluated at this frame (once for every surface)
                    if evaluated != start + k:
                        scene.frame_set(start + k)
                        evaluated = start + k
                    surface = motion.now(scene, bpy.context.evaluated_depsgraph_get)
                alive = [i for i, recs in enumerate(records) if k < len(recs)]
                carried = surface.carry_all([spiders[i] for i in alive], [records[i][k] for i in alive],
                                            solver if len(alive) == len(spiders) else None)
                for i, rec in zip(alive, carried, strict=True):
                    records[i][k] = rec
    finally:
        if evaluated is not None:
            scene.frame_set(current, subframe=subframe)


def _surface_at(scene, motion: SurfaceMotion, frame: int) -> FrameSurface | None:
    """The surface at ``frame`` without evaluating the scene, where only keys move it rigidly; else None."""
    return motion.now(scene, None, frame) if motion.keyed else None


def carried(prepared, rec, scene, depsgraph, memo: dict):
    """The preview's record ``rec`` of ``prepared`` (a session.Prepared) on its surface as the scene is
    evaluated now (``depsgraph``: see :meth:`SurfaceMotion.now`; with None a deforming surface is not read and
    ``rec`` is returned as simulated); ``memo`` (a dict for one moment) reads each moving surface once."""
    motion = prepared.motion
    if motion is None:
        return rec
    if id(motion) not in memo:
        memo[id(motion)] = motion.now(scene, depsgraph)
    surface = memo[id(motion)]
    return rec if surface is None else surface.carry(prepared.spider, rec)
