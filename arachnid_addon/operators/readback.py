"""Reading a spider's animation back from the rig, whatever poses it (a bake, the preview, or keys alone).

Used to measure baked walks exactly as they play, with the add-on disabled or absent: it needs only the
rig's bones and the settings stored on it (which survive as plain ID properties without the add-on).
"""

from __future__ import annotations

import numpy as np

from ..sim.metrics import Recording
from ..sim.skeleton import LEG_NAMES, SEGMENT_NAMES, build_skeleton


def _stored_settings(rig) -> tuple[float, str]:
    """(span, species) from ``rig.arachnid``, or its raw ID properties when the add-on is not loaded."""
    settings = getattr(rig, "arachnid", None)
    if settings is not None:
        return float(settings.span), str(settings.species)
    raw = rig.get("arachnid", {})
    species_items = ("huntsman", "wolf")
    species = raw.get("species", 0)
    species = species_items[species] if isinstance(species, int) and species < len(species_items) else "huntsman"
    return float(raw.get("span", 0.25)), species


def read_walk(scene, rig, frames, target=None) -> Recording:
    """The world-space walk of ``rig`` over ``frames`` (iterable of ints), evaluated frame by frame."""
    span, species = _stored_settings(rig)
    skel = build_skeleton(span, species)
    pts = skel.body_points()
    on_abdomen = pts[:, 1] < skel.pedicel_y
    rest = {b.name: b for b in rig.data.bones}
    rest_inv = {name: np.linalg.inv(np.array(rest[name].matrix_local)) for name in ("thorax", "abdomen")}
    scale = float(np.cbrt(abs(np.linalg.det(np.array(rig.matrix_world)[:3, :3]))))
    centers, ups, fwds, bodies, joints, contact = [], [], [], [], [], []
    for f in frames:
        scene.frame_set(int(f))
        mw = np.array(rig.matrix_world)
        pose = rig.pose.bones
        thorax = mw @ np.array(pose["thorax"].matrix)
        abdomen = mw @ np.array(pose["abdomen"].matrix)
        head, tail = np.array(pose["thorax"].head), np.array(pose["thorax"].tail)
        centers.append((mw @ np.append(0.5 * (head + tail), 1.0))[:3])
        ups.append(thorax[:3, 2] / np.linalg.norm(thorax[:3, 2]))
        fwds.append(thorax[:3, 1] / np.linalg.norm(thorax[:3, 1]))
        homog = np.c_[pts, np.ones(len(pts))]
        world = np.where(on_abdomen[:, None], (homog @ (abdomen @ rest_inv["abdomen"]).T)[:, :3],
                         (homog @ (thorax @ rest_inv["thorax"]).T)[:, :3])
        bodies.append(world)
        leg = []
        for name in LEG_NAMES:
            chain = [np.array(pose[f"{name}.{seg}"].head) for seg in SEGMENT_NAMES]
            chain.append(np.array(pose[f"{name}.tarsus"].tail))
            leg.append((np.c_[np.array(chain), np.ones(6)] @ mw.T)[:, :3])
        joints.append(leg)
        contact.append([float(rig.get(f"contact_{name}", 1.0)) > 0.5 for name in LEG_NAMES])
    return Recording(body_center=np.array(centers), body_up=np.array(ups), body_forward=np.array(fwds),
                     body_points=np.array(bodies), leg_joints=np.array(joints), contact=np.array(contact),
                     span=span * scale, fps=scene.render.fps / scene.render.fps_base,
                     target=None if target is None else np.asarray(target, float))
