"""Keyframed settings: a Speed curve stops the spider (feet planted, palps idling) and sets it off again; a
Wander Bias curve steers a wandering spider by hand."""

import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np
import pytest

from arachnid_addon.sim.behaviour import PauseSettings
from arachnid_addon.sim.model import Spider, SpiderParams
from arachnid_addon.sim.simulate import simulate
from arachnid_addon.sim.world import World
from evaluation.metrics import check_issue_targets, to_recording, walk_figures
from tests import scenes

FPS = 24.0


def _walk(scene, span, frames, **params):
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=span, **params))
    records = simulate(world, [spider], [scene.start], frames, FPS)[0]
    return world, records


@pytest.mark.parametrize(("span", "seed", "target"), [(1.0, 3, False), (0.25, 5, True), (0.01, 7, False)])
def test_a_speed_curve_one_zero_one_stops_with_every_foot_planted_and_sets_off_again(span, seed, target):
    """Speed keyed 1 -> 0 -> 1 S/s: within a second of the stop the body stands still with every foot
    planted (the palps twitch now and then: the pause-and-twitch idles), and after the restart it walks at
    the cruising speed again; every walk figure holds."""
    scene = scenes.plane(span)
    keys = tuple(np.r_[np.full(72, span), np.zeros(96), np.full(96, span)])
    world, records = _walk(scene, span, 263, speed=span, seed=seed, speed_keys=keys,
                           target=tuple(scene.target) if target else None)
    centre = np.array([r.origin for r in records])
    speed = np.linalg.norm(np.diff(centre, axis=0), axis=1) * FPS / span  # S/s, step f -> f + 1
    contact = np.array([r.contact for r in records])
    stopped = slice(72 + 24, 167)  # a second to brake and put the feet down; frame 168 sets off
    assert speed[stopped].max() < 1e-6, f"still moving at {speed[stopped].max():.3f} S/s"
    assert contact[stopped].all(), "a foot is in the air while stopped"
    palps = np.abs(np.array([r.palps for r in records[72:168]])).max()
    assert palps > 0.05, "no twitch while standing"
    assert speed[168 + 24:].max() > 0.9, f"did not set off again: {speed[168 + 24:].max():.2f} S/s"
    fig = walk_figures(to_recording(records, span, FPS), world.surface.bvh)
    assert not check_issue_targets(fig), check_issue_targets(fig)


def _yaw_rate(records) -> np.ndarray:
    """Signed turn of the heading per step about the up axis (radians), counter-clockwise positive."""
    fwd = np.array([r.frame[:, 1] for r in records])
    up = np.array([r.frame[:, 2] for r in records])
    cross = np.einsum("fi,fi->f", np.cross(fwd[:-1], fwd[1:]), up[1:])
    return np.arctan2(cross, np.einsum("fi,fi->f", fwd[:-1], fwd[1:]))


def test_a_wander_bias_curve_steers_left_then_right():
    """Wander Bias keyed +1 rad/s then -1 rad/s (with no random wander): the spider circles
    counter-clockwise, then clockwise."""
    scene = scenes.plane(1.0)
    keys = tuple(np.r_[np.full(120, 1.0), np.full(120, -1.0)])
    _world, records = _walk(scene, 1.0, 239, speed=0.5, seed=1, wander_size=0.0, bias_keys=keys,
                            pause=PauseSettings(enabled=False))
    turn = _yaw_rate(records) * FPS
    assert turn[30:115].mean() > 0.5 and turn[150:235].mean() < -0.5, (turn[30:115].mean(), turn[150:235].mean())
