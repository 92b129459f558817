"""Run whole simulations without Blender: the frames of one or several spiders on a surface.

Used by the Blender shell's bake and preview, by the tests and by the benchmark, so all see the same walk.
"""

from __future__ import annotations

from .ik import IKSolver
from .spider import FrameRecord, Spider, SpiderState, World, record, start_state, step_spiders


class Simulation:
    """Spiders on one world, advanced a frame at a time; ``records[k]`` holds spider k's frames so far.

    Frame 0 is the start pose. ``starts`` are start states (copied) or (3,) drop points.
    """

    def __init__(self, world: World, spiders: list[Spider], starts, fps: float):
        self.world = world
        self.spiders = spiders
        self.states = [s.copy() if isinstance(s, SpiderState) else start_state(world, sp, s)
                       for sp, s in zip(spiders, starts, strict=True)]
        self.dt = 1.0 / fps
        self.solver = spiders[0].solver if len(spiders) == 1 else IKSolver.concat([s.solver for s in spiders])
        self.records = [[record(sp, st)] for sp, st in zip(spiders, self.states, strict=True)]

    def advance(self) -> None:
        """Simulate one more frame for every spider."""
        step_spiders(self.world, self.spiders, self.states, self.dt, solver=self.solver)
        for k, (sp, st) in enumerate(zip(self.spiders, self.states, strict=True)):
            self.records[k].append(record(sp, st))


def simulate(world: World, spiders: list[Spider], starts, frames: int, fps: float) -> list[list[FrameRecord]]:
    """Simulate ``frames`` frames (including the start frame) at ``fps``; per spider, the records of each frame."""
    sim = Simulation(world, spiders, starts, fps)
    for _ in range(1, frames):
        sim.advance()
    return sim.records
