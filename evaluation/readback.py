"""A spider's walk read back from its rig, frame by frame, from the evaluated bones (a bake, the preview, or
keys alone), with the add-on enabled, disabled or absent: it needs only the rig's bones (named as in the
INTERFACE, or listed in its leg list) and the settings stored on it, which survive as plain ID properties
without the add-on."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from arachnid_addon.blender.adopted import leg_chain, rest_bones
from arachnid_addon.properties import FORWARD_ITEMS
from arachnid_addon.sim.rig_detect import LegChain, mapped
from arachnid_addon.sim.rig_fit import LegRanges, adopted_skeleton, creature_build, default_ranges
from arachnid_addon.sim.skeleton import SPECIES, build_skeleton
from arachnid_addon.sim.skin_radii import SKIN_RADIUS, SkinRadiusSettings, bone_radii, chain_radii
from evaluation.metrics import Recording

_KEYS = ("span", "species", "adopted", "body_bone", "forward_axis", "abdomen_bone")


def stored_settings(rig) -> dict:
    """``rig.arachnid`` as a plain dict (span at object scale 1, species, adopted, body_bone, forward_axis,
    legs: a list of dicts), read through the add-on when it is registered, else from the raw ID properties
    (Blender 5 keeps them apart from the user's custom properties). Raises KeyError when the rig has none."""
    settings = getattr(rig, "arachnid", None)
    if settings is not None:
        out = {k: getattr(settings, k) for k in _KEYS}
        out["legs"] = [{k: getattr(leg, k) for k in ("name", "root_bone", "tip_bone", "hip_range", "knee_range",
                                                     "hip_hinge")} for leg in settings.legs]
        return out
    getter = getattr(rig, "bl_system_properties_get", None)
    holder = getter() if getter is not None else rig
    raw = holder.get("arachnid") if holder is not None else None
    if raw is None:
        raise KeyError(f"{rig.name} has no Arachnid settings")
    species = raw.get("species", 0)
    names = list(SPECIES)
    axis = raw.get("forward_axis", 0)
    return {"span": float(raw.get("span", 0.25)),
            "species": names[species] if isinstance(species, int) and 0 <= species < len(names) else "huntsman",
            "adopted": bool(raw.get("adopted", False)), "body_bone": str(raw.get("body_bone", "thorax")),
            "abdomen_bone": str(raw.get("abdomen_bone", "")),
            "forward_axis": FORWARD_ITEMS[axis][0] if isinstance(axis, int) else str(axis),
            "legs": [{k: leg.get(k, d) for k, d in (("name", ""), ("root_bone", ""), ("tip_bone", ""),
                                                    ("hip_range", 0.87), ("knee_range", 1.05), ("hip_hinge", 0))}
                     for leg in raw.get("legs", [])]}


def _adopted_creature(rig, settings: dict):
    """The creature of an adopted ``rig`` as the add-on builds it, from its stored settings."""
    legs = [LegChain(leg["name"], leg_chain(rig, SimpleNamespace(**leg))) for leg in settings["legs"]]
    bones = rest_bones(rig)
    m = np.array(rig.matrix_world, dtype=np.float64)[:3, :3]
    up = np.linalg.solve(m, np.array([0.0, 0.0, 1.0]))
    adoption = mapped(settings["body_bone"], legs, bones, up, settings["forward_axis"])
    ranges = {leg["name"]: LegRanges(hip_deg=float(np.degrees(leg["hip_range"])),
                                     knee_deg=float(np.degrees(leg["knee_range"])),
                                     hip_roll_deg=default_ranges(len(chain.bones)).hip_roll_deg)
              for leg, chain in zip(settings["legs"], legs, strict=True)}
    hinges = {leg["name"]: bool(leg["hip_hinge"]) for leg in settings["legs"]}
    return creature_build(adoption, bones, ranges, hinges, abdomen_bone=settings["abdomen_bone"])


class RigReader:
    """Reads one rig's walk frame by frame: call :meth:`read` once per frame (after ``scene.frame_set``),
    then :meth:`recording`."""

    def __init__(self, rig):
        self.rig = rig
        settings = stored_settings(rig)
        scale = float(np.cbrt(abs(np.linalg.det(np.array(rig.matrix_world)[:3, :3]))))
        bones = rig.data.bones
        if settings["adopted"]:
            build = _adopted_creature(rig, settings)
            skel = adopted_skeleton(build, 1.0)  # armature units
            self.body = build.body_bone
            self.chains = [leg.bones for leg in build.legs]
            self.legs = [leg.name for leg in build.legs]
            to_arm = np.eye(4)
            to_arm[:3, :3] = np.array(build.axes).T
            to_arm[:3, 3] = build.origin
            self.span = build.span * scale
        else:
            skel = build_skeleton(settings["span"], settings["species"])
            self.body = "thorax"
            self.legs = list(skel.legs.names)
            self.chains = [[f"{name}.{seg}" for seg in skel.segment_names] for name in self.legs]
            to_arm = np.eye(4)
            self.span = settings["span"] * scale
        pts = skel.body_points()
        self.centre = np.array([0.0, 0.0, skel.body_height, 1.0])
        self.points = np.c_[pts, np.ones(len(pts))]  # (P, 4) homogeneous, body frame
        self.on_abdomen = pts[:, 1] < skel.pedicel_y
        self.abdomen = (build.abdomen_bone or None) if settings["adopted"] else "abdomen"
        # Rest body frame in armature space, seen from the body bone (and the abdomen): pose @ this = posed.
        self.rest_inv = {n: np.linalg.inv(np.array(bones[n].matrix_local)) @ to_arm
                         for n in (self.body, self.abdomen) if n is not None}
        self.frames: dict[str, list] = {k: [] for k in ("centre", "up", "forward", "body", "joints", "contact")}

    def read(self) -> None:
        """Append the rig's pose at the scene's current frame (world space, metres)."""
        rig, out = self.rig, self.frames
        mw = np.array(rig.matrix_world)
        pose = rig.pose.bones
        body = mw @ np.array(pose[self.body].matrix) @ self.rest_inv[self.body]  # body frame -> world
        out["centre"].append((body @ self.centre)[:3])
        out["up"].append(body[:3, 2] / np.linalg.norm(body[:3, 2]))
        out["forward"].append(body[:3, 1] / np.linalg.norm(body[:3, 1]))
        points = (self.points @ body.T)[:, :3]
        if self.abdomen is not None:
            abdomen = mw @ np.array(pose[self.abdomen].matrix) @ self.rest_inv[self.abdomen]
            points = np.where(self.on_abdomen[:, None], (self.points @ abdomen.T)[:, :3], points)
        out["body"].append(points)
        legs = []
        for chain_names in self.chains:
            chain = [np.array(pose[n].head) for n in chain_names]
            chain.append(np.array(pose[chain_names[-1]].tail))
            legs.append((np.c_[np.array(chain), np.ones(len(chain))] @ mw.T)[:, :3])
        out["joints"].append(legs)
        out["contact"].append([float(rig.get(f"contact_{name}", 1.0)) > 0.5 for name in self.legs])

    def recording(self, fps: float, target=None) -> Recording:
        f = self.frames
        joints = f["joints"]
        width = max(len(leg) for frame in joints for leg in frame)
        if any(len(leg) != width for frame in joints for leg in frame):  # legs of fewer bones: repeat the tip
            joints = [[np.vstack([leg, np.repeat(leg[-1:], width - len(leg), axis=0)]) for leg in frame]
                      for frame in joints]
        return Recording(body_center=np.array(f["centre"]), body_up=np.array(f["up"]),
                         body_forward=np.array(f["forward"]), body_points=np.array(f["body"]),
                         leg_joints=np.array(joints), contact=np.array(f["contact"]),
                         span=self.span, fps=fps, target=None if target is None else np.asarray(target, float))


def read_walk(scene, rig, frames, target=None) -> Recording:
    """The world-space walk of ``rig`` over ``frames`` (iterable of ints), evaluated frame by frame."""
    reader = RigReader(rig)
    for f in frames:
        scene.frame_set(int(f))
        reader.read()
    return reader.recording(scene.render.fps / scene.render.fps_base, target)


def skin_leg_radii(rig, skin, quantile: float = SKIN_RADIUS.enclosed_share) -> np.ndarray:
    """(L, B) the radius of each leg bone's skin in leg spans S (issue #12 measures an adopted rig's leg
    clearance with its own skin, not a generated spider's tubes), in the recording's leg and bone order
    (legs of fewer bones padded with zero-length bones of radius 0).

    Per bone: the rest-pose distance from its centre line (head to tail, world space) of the ``skin``
    vertices it drives most (its vertex group holds their largest weight), the ``quantile`` of them
    (``sim.skin_radii.bone_radii``). A bone that drives no vertex takes the radius of the nearest bone of its
    leg that does, 0 if none does (``sim.skin_radii.chain_radii``).
    """
    reader = RigReader(rig)
    mw_rig = np.array(rig.matrix_world)
    bones = rig.data.bones
    co = np.empty(len(skin.data.vertices) * 3)
    skin.data.vertices.foreach_get("co", co)
    co = np.c_[co.reshape(-1, 3), np.ones(len(skin.data.vertices))] @ np.array(skin.matrix_world).T
    groups = [g.name for g in skin.vertex_groups]
    owner = np.full(len(co), -1)
    best = np.zeros(len(co))
    for v in skin.data.vertices:
        for g in v.groups:
            if g.weight > best[v.index]:
                best[v.index], owner[v.index] = g.weight, g.group
    names = [name for chain in reader.chains for name in chain if name in groups]
    ends = [[(mw_rig @ np.append(np.array(getattr(bones[n], end)), 1.0))[:3] for n in names]
            for end in ("head_local", "tail_local")]
    # The vertices owned by the bones measured, renumbered to those bones (0..M-1; -1 for the rest).
    bone_of_group = np.full(len(groups) + 1, -1)
    bone_of_group[[groups.index(n) for n in names]] = np.arange(len(names))
    found = bone_radii(co[:, :3], bone_of_group[owner], np.array(ends[0]).reshape(-1, 3),
                       np.array(ends[1]).reshape(-1, 3), SkinRadiusSettings(quantile))
    measured = {n: r for n, r in zip(names, found.tolist(), strict=True) if np.isfinite(r)}
    width = max(len(chain) for chain in reader.chains)
    radii = np.zeros((len(reader.chains), width))
    for leg, chain in enumerate(reader.chains):
        radii[leg, :len(chain)] = chain_radii(measured, tuple(chain)) or 0.0
    return radii / reader.span


def adopted_skin(rig):
    """The skin of an adopted ``rig`` (a mesh deformed by it through an Armature modifier), or None for a
    generated spider (its leg tubes are known exactly: ``evaluation.clearance``) or a rig with no skin."""
    if not stored_settings(rig)["adopted"]:
        return None
    for obj in rig.children_recursive:
        if obj.type == "MESH" and any(m.type == "ARMATURE" and m.object == rig for m in obj.modifiers):
            return obj
    return None
