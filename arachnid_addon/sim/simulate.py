"""The one frame driver: spiders on one world, advanced a step at a time through the phases of the walk.

A step reads top to bottom: separation (spiders keep their distance) -> bodies (behaviour, steering,
travel over the surface, sensing, orientation) -> legs (gait timing, swings, reflexes, new footholds) ->
leg IK (all legs of all spiders in one batch) -> abdomen -> record. The bake, the live preview, the tests
and the benchmark all drive this, so all see the same walk.
"""

from __future__ import annotations

from .abdomen import bend_abdomens
from .body import advance_bodies
from .ik import IKSolver
from .leg_ik import solve_legs
from .model import Spider, SpiderState, start_state
from .record import FrameRecord, record
from .steering import crowd_push
from .stepping import advance_legs
from .world import World

IK_ITERATIONS = 8
"""Damped-least-squares iterations of the main leg solve per step."""


class Simulation:
    """Spiders on one world, advanced a frame at a time.

    ``starts`` are start states (copied) or (3,) drop points. With ``keep`` (the bake, the tests) every
    frame's records are kept in ``records[k]`` for spider k (frame 0 is the start pose); without it (the
    preview) only the latest ones are, and :meth:`restore` continues from other states (a checkpoint).
    """

    def __init__(self, world: World, spiders: list[Spider], starts, fps: float, keep: bool = True):
        self.world = world
        self.spiders = spiders
        self.states = [s.copy() if isinstance(s, SpiderState) else start_state(world, sp, s)
                       for sp, s in zip(spiders, starts, strict=True)]
        self.dt = 1.0 / fps
        self.solver = spiders[0].solver if len(spiders) == 1 else IKSolver.concat([s.solver for s in spiders])
        self.keep = keep
        self.latest = [record(sp, st) for sp, st in zip(spiders, self.states, strict=True)]
        self.records = [[rec] for rec in self.latest] if keep else []

    def restore(self, states: list[SpiderState]) -> None:
        """Continue from ``states`` (copied; one per spider), as if the simulation had reached them."""
        self.states = [st.copy() for st in states]
        self.latest = [record(sp, st) for sp, st in zip(self.spiders, self.states, strict=True)]

    def step(self) -> None:
        """Advance every spider by one frame, in place."""
        world, spiders, states, dt = self.world, self.spiders, self.states, self.dt
        if len(spiders) > 1:
            crowd_push(spiders, states)
        advance_bodies(world, spiders, states, dt)
        feet, origins, frames = advance_legs(world, spiders, states, dt)
        joints, pressed = solve_legs(world, spiders, states, self.solver, feet, origins, frames, IK_ITERATIONS)
        bend_abdomens(world, spiders, states, feet, frames, joints, pressed)

    def advance(self) -> list[FrameRecord]:
        """Simulate one more frame for every spider; returns their records of it."""
        self.step()
        self.latest = [record(sp, st) for sp, st in zip(self.spiders, self.states, strict=True)]
        if self.keep:
            for k, rec in enumerate(self.latest):
                self.records[k].append(rec)
        return self.latest


def simulate(world: World, spiders: list[Spider], starts, frames: int, fps: float) -> list[list[FrameRecord]]:
    """Simulate ``frames`` frames (including the start frame) at ``fps``; per spider, the records of each frame."""
    sim = Simulation(world, spiders, starts, fps)
    for _ in range(1, frames):
        sim.advance()
    return sim.records
