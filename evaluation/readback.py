"""A spider's walk read back from its rig, frame by frame, from the evaluated bones (a bake, the preview, or
keys alone), with the add-on enabled, disabled or absent: it needs only the rig's bones (named as in the
INTERFACE) and the settings stored on it, which survive as plain ID properties without the add-on."""

from __future__ import annotations

import numpy as np

from arachnid_addon.sim.skeleton import SPECIES, build_skeleton
from evaluation.metrics import Recording


def stored_settings(rig) -> tuple[float, str]:
    """(span at object scale 1, species) from ``rig.arachnid``, or its raw ID properties without the add-on."""
    settings = getattr(rig, "arachnid", None)
    if settings is not None:
        return float(settings.span), str(settings.species)
    raw = rig.get("arachnid", {})
    names = list(SPECIES)
    species = raw.get("species", 0)
    species = names[species] if isinstance(species, int) and 0 <= species < len(names) else "huntsman"
    return float(raw.get("span", 0.25)), species


class RigReader:
    """Reads one rig's walk frame by frame: call :meth:`read` once per frame (after ``scene.frame_set``),
    then :meth:`recording`."""

    def __init__(self, rig):
        self.rig = rig
        span, species = stored_settings(rig)
        skel = build_skeleton(span, species)
        pts = skel.body_points()
        self.points = np.c_[pts, np.ones(len(pts))]  # (P, 4) homogeneous, armature space
        self.on_abdomen = pts[:, 1] < skel.pedicel_y
        bones = rig.data.bones
        self.rest_inv = {n: np.linalg.inv(np.array(bones[n].matrix_local)) for n in ("thorax", "abdomen")}
        self.legs, self.segments = skel.legs.names, skel.segment_names
        self.span = span * float(np.cbrt(abs(np.linalg.det(np.array(rig.matrix_world)[:3, :3]))))
        self.frames: dict[str, list] = {k: [] for k in ("centre", "up", "forward", "body", "joints", "contact")}

    def read(self) -> None:
        """Append the rig's pose at the scene's current frame (world space, metres)."""
        rig, out = self.rig, self.frames
        mw = np.array(rig.matrix_world)
        pose = rig.pose.bones
        thorax = mw @ np.array(pose["thorax"].matrix)
        abdomen = mw @ np.array(pose["abdomen"].matrix)
        head, tail = np.array(pose["thorax"].head), np.array(pose["thorax"].tail)
        out["centre"].append((mw @ np.append(0.5 * (head + tail), 1.0))[:3])
        out["up"].append(thorax[:3, 2] / np.linalg.norm(thorax[:3, 2]))
        out["forward"].append(thorax[:3, 1] / np.linalg.norm(thorax[:3, 1]))
        body_t = (self.points @ (thorax @ self.rest_inv["thorax"]).T)[:, :3]
        body_a = (self.points @ (abdomen @ self.rest_inv["abdomen"]).T)[:, :3]
        out["body"].append(np.where(self.on_abdomen[:, None], body_a, body_t))
        legs = []
        for name in self.legs:
            chain = [np.array(pose[f"{name}.{seg}"].head) for seg in self.segments]
            chain.append(np.array(pose[f"{name}.{self.segments[-1]}"].tail))
            legs.append((np.c_[np.array(chain), np.ones(len(chain))] @ mw.T)[:, :3])
        out["joints"].append(legs)
        out["contact"].append([float(rig.get(f"contact_{name}", 1.0)) > 0.5 for name in self.legs])

    def recording(self, fps: float, target=None) -> Recording:
        f = self.frames
        return Recording(body_center=np.array(f["centre"]), body_up=np.array(f["up"]),
                         body_forward=np.array(f["forward"]), body_points=np.array(f["body"]),
                         leg_joints=np.array(f["joints"]), contact=np.array(f["contact"]),
                         span=self.span, fps=fps, target=None if target is None else np.asarray(target, float))


def read_walk(scene, rig, frames, target=None) -> Recording:
    """The world-space walk of ``rig`` over ``frames`` (iterable of ints), evaluated frame by frame."""
    reader = RigReader(rig)
    for f in frames:
        scene.frame_set(int(f))
        reader.read()
    return reader.recording(scene.render.fps / scene.render.fps_base, target)
