"""Run whole simulations without Blender: the frames of one or several spiders on a surface.

Used by the Blender shell's bake, by the tests and by the benchmark, so all three see the same walk.
"""

from __future__ import annotations

import numpy as np

from .ik import IKSolver
from .metrics import Recording
from .spider import FrameRecord, Spider, SpiderState, World, record, start_state, step_spiders


def simulate(world: World, spiders: list[Spider], starts: list[SpiderState] | list[np.ndarray], frames: int,
             fps: float, progress=None) -> list[list[FrameRecord]]:
    """Simulate ``frames`` frames at ``fps`` for every spider; returns per spider the records of each frame.

    ``starts`` are start states, or (3,) drop points (each spider then stands on the surface point nearest).
    Frame 0 is the start pose. ``progress(done, total)`` may return True to stop early (the records so
    far are returned).
    """
    states = [s if isinstance(s, SpiderState) else start_state(world, sp, s) for sp, s in zip(spiders, starts,
                                                                                               strict=True)]
    solver = spiders[0].solver if len(spiders) == 1 else IKSolver.concat([s.solver for s in spiders])
    out = [[record(sp, st)] for sp, st in zip(spiders, states, strict=True)]
    dt = 1.0 / fps
    for f in range(1, frames):
        step_spiders(world, spiders, states, dt, solver=solver)
        for k, (sp, st) in enumerate(zip(spiders, states, strict=True)):
            out[k].append(record(sp, st))
        if progress is not None and progress(f, frames):
            break
    return out


def to_recording(records: list[FrameRecord], span: float, fps: float, target=None) -> Recording:
    """Stack one spider's frame records into a :class:`metrics.Recording`."""
    return Recording(
        body_center=np.array([r.body_center for r in records]),
        body_up=np.array([r.frame[:, 2] for r in records]),
        body_forward=np.array([r.frame[:, 1] for r in records]),
        body_points=np.array([r.body_points for r in records]),
        leg_joints=np.array([r.leg_joints for r in records]),
        contact=np.array([r.contact for r in records]),
        span=span, fps=fps, target=None if target is None else np.asarray(target, float),
    )
