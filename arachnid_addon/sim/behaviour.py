"""The pause-and-twitch behaviour: the spider stops at random, twitches its palps, then goes on.

The paper's test audience (arachnophobes among them) found this unpredictability the most convincing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PauseSettings:
    """enabled; rate_hz: pauses per second of walking; min_s / max_s: pause length, seconds;
    twitch_rad: size of a palp twitch, radians; twitch_hz: twitches per second while paused;
    idle_rate_hz: pauses (bouts of twitching) per second while standing on a keyed stop (Speed 0) or waiting
    at a waypoint."""

    enabled: bool = True
    rate_hz: float = 0.08
    min_s: float = 0.6
    max_s: float = 2.0
    twitch_rad: float = 0.35
    twitch_hz: float = 5.0
    idle_rate_hz: float = 0.5


@dataclass
class PauseState:
    """remaining_s: time left in the current pause (0: walking).
    palps: (2, 2) current [pitch, yaw] of the left and right palp, radians; palp_goal: where they head."""

    remaining_s: float = 0.0
    palps: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    palp_goal: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))


def pause_step(state: PauseState, settings: PauseSettings, rng: np.random.Generator, dt: float,
               walking: bool, idle: bool = False, idle_left_s: float = math.inf) -> bool:
    """Advance the behaviour by ``dt`` seconds; returns True while the spider is paused.

    A pause starts at random (Poisson, ``rate_hz``) only while walking, or (``idle_rate_hz``) while the
    spider stands on a keyed stop or waits at a waypoint (``idle``); during it the palps jerk between random
    poses; after it, they settle back. ``idle_left_s``: how long the standing lasts after this step (the wait
    left at a waypoint; inf on a keyed stop): a bout started while idle ends by then, so it never holds the
    spider past its wait.
    """
    rate = settings.idle_rate_hz if idle else settings.rate_hz
    if state.remaining_s > 0.0:
        state.remaining_s = max(0.0, state.remaining_s - dt)
    elif settings.enabled and (walking or idle) and rate > 0 and rng.random() < rate * dt:
        state.remaining_s = float(rng.uniform(settings.min_s, max(settings.min_s, settings.max_s)))
        if idle:
            state.remaining_s = max(0.0, min(state.remaining_s, idle_left_s))
    paused = state.remaining_s > 0.0
    if not paused:
        if not state.palps.any():
            return False  # walking with the palps at rest: nothing to settle
        state.palp_goal = np.zeros((2, 2))
    elif rng.random() < settings.twitch_hz * dt:
        state.palp_goal = rng.uniform(-1.0, 1.0, (2, 2)) * settings.twitch_rad
    # Twitches are fast: close most of the gap in a couple of frames.
    follow = 1.0 - math.exp(-dt / 0.04)
    state.palps = state.palps + (state.palp_goal - state.palps) * follow
    if not paused and np.abs(state.palps).max() < 1e-6:
        state.palps = np.zeros((2, 2))  # settled
    return paused
