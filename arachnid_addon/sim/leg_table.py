"""The spiders' unchanging per-leg numbers, stacked over spiders, for the array-wide tests of the legs
phase, the leg IK and the body's strain (cached for the last list of spiders stepped together)."""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import gait as gait_mod
from .body_clearance import ShellTable
from .skeleton import LegLayout

if TYPE_CHECKING:
    from .model import Spider


@dataclass
class LegTable:
    """The spiders' unchanging per-leg numbers, stacked: hips and neutral feet (N, L, 3) body frame, metres;
    reach (N, L) metres; and the tuning thresholds (N, 1) in metres, for array-wide tests. All the spiders
    of one table have the same leg layout (``legs``; L = ``n_legs``)."""

    spiders: list
    legs: LegLayout
    hips: np.ndarray
    neutral: np.ndarray
    reach: np.ndarray
    reach_clamp: np.ndarray  # (N, 1) share of each leg's straight length a foot target is held within
    reflex_reach: np.ndarray
    miss_reflex: np.ndarray
    miss_urgent: np.ndarray
    drift_still: np.ndarray
    strain_start: np.ndarray
    strain_span: np.ndarray
    miss_strain: np.ndarray
    edge_check_dot: np.ndarray
    edge_miss: np.ndarray
    gait: gait_mod.GaitTable
    span: np.ndarray  # (N,) S, metres
    cruise: np.ndarray  # (N,) cruising speed, m/s
    turn_lever: np.ndarray  # (N,) turn_rate_foot_share * S, metres
    drift_stride: np.ndarray  # (N,) and the other drift allowances (see SpiderTuning), metres
    drift_min: np.ndarray
    drift_slack: np.ndarray
    abdomen_gain: np.ndarray  # (N,) the abdomen bend's settings (see abdomen.AbdomenSettings), stacked
    abdomen_dorsal_max: np.ndarray
    abdomen_ventral_max: np.ndarray
    urgent_wait: np.ndarray  # (N,) seconds: a missed foot waits for a neighbour landing this soon (SpiderTuning)
    knee_fix_slack: np.ndarray  # (N,) metres: a knee lifted out of an edge, the most its foot may leave its target
    knee_fix_depth: np.ndarray  # (N,) metres: and the deepest under its face it may go
    knee_fix_wait: np.ndarray  # (N,) metres: a leg so lifted waits as a reflex if its foot left it by at most this
    tube_radii: np.ndarray  # (N, L, B) each leg bone's radius, metres (Spider.leg_radii: tubes or skin)
    spacing_pairs: np.ndarray  # (P, 2) int, the pairs of legs kept apart: every two legs (a < b)
    shells: ShellTable  # the body's shells the legs are kept out of (body_clearance)
    bone_pairs: BonePairs  # the bones of the spacing pairs, every one against every one, over all spiders
    abdomen_shells: ShellTable | None  # the abdomen's shells alone, which its sway turns (ShellTable.abdomen)


@dataclass(frozen=True)
class BonePairs:
    """Every bone of one leg of a spacing pair against every bone of the other, over all spiders, flattened
    to E = N * P * M * M entries ordered (spider, pair, bone of the first leg, bone of the second), M = B: every
    bone counts, but a coxa against its neighbour's coxa has radii -inf, so it is never close (a spider's coxae
    meet inside the carapace; a coxa against a femur counts).

    ends : (4, E) int, the chain points the entry's bones start and end at
    (first bone's start, its end, second bone's start, its end), as rows of the N * L * (B + 1) chain points.
    bone_radii : (M, N * L) metres, each counted bone's tube radius (bone-major, as the boxes are built).
    radii : (E,) metres, the entry's two tube radii summed.  spider : (E,) int, the entry's spider.
    every : (E,) int, 0 .. E - 1.
    legs : (2, N * P) int, the two legs of each spider's pairs (spider-major), as rows of the N * L legs: the
    entries of leg pair q are q * M * M .. (q + 1) * M * M - 1.
    """

    ends: np.ndarray
    bone_radii: np.ndarray
    radii: np.ndarray
    spider: np.ndarray
    every: np.ndarray
    legs: np.ndarray

    @classmethod
    def of(cls, pairs: np.ndarray, tube_radii: np.ndarray) -> BonePairs:
        """The bone pairs of the ``pairs`` (P, 2) of legs with ``tube_radii`` (N, L, B) metres."""
        n_spiders, n_legs, n_bones = tube_radii.shape
        m = n_bones
        spider, pair, i, j = (g.ravel() for g in np.meshgrid(np.arange(n_spiders), np.arange(len(pairs)),
                                                              np.arange(m), np.arange(m), indexing="ij"))
        rows = spider[:, None] * n_legs + pairs[pair]  # (E, 2) the two legs, as rows of the N * L legs
        bone = np.stack([i, j], axis=1)
        radii = tube_radii
        starts = rows * (n_bones + 1) + bone  # (E, 2)
        ends = np.stack([starts[:, 0], starts[:, 0] + 1, starts[:, 1], starts[:, 1] + 1])
        summed = radii[spider, pairs[pair, 0], i] + radii[spider, pairs[pair, 1], j]
        if n_bones > 2:  # a spider's coxae meet inside the carapace: coxa against coxa is never close
            summed = np.where((i == 0) & (j == 0), -np.inf, summed)
        return cls(ends, radii.reshape(n_spiders * n_legs, m).T.copy(), summed, spider, np.arange(len(spider)),
                   rows[::m * m].T.copy())


_cache: list[LegTable] = []


def leg_table(spiders: list[Spider]) -> LegTable:
    """The table of ``spiders`` (the cached one when they are the same spiders as last time).

    Raises ValueError when their leg layouts differ (such spiders are stepped in separate simulations).
    """
    cached = _cache[0] if _cache else None
    if cached is not None and len(cached.spiders) == len(spiders) and all(map(operator.is_, cached.spiders, spiders)):
        return cached

    def col(f):
        return np.array([[f(sp)] for sp in spiders])

    legs = spiders[0].skeleton.legs
    if any(sp.skeleton.legs.names != legs.names for sp in spiders):
        raise ValueError("spiders stepped together must have the same legs; got "
                         + ", ".join(sorted({"/".join(sp.skeleton.legs.names) for sp in spiders})))
    radii = np.array([sp.leg_radii for sp in spiders])
    shells = ShellTable.of([sp.skeleton for sp in spiders])
    # Every two legs are kept apart: over an edge or in a corner opposite legs fold toward each other too.
    pairs = np.array([(a, b) for a in range(legs.n_legs) for b in range(a + 1, legs.n_legs)],
                     dtype=np.int64).reshape(-1, 2)
    consts = LegTable(
        list(spiders), legs, np.array([sp.skeleton.hips for sp in spiders]),
        np.array([sp.skeleton.neutral_feet for sp in spiders]), np.array([sp.reach for sp in spiders]),
        col(lambda sp: sp.tuning.reach_clamp),
        np.array([sp.tuning.reach_reflex * sp.reach for sp in spiders]),
        col(lambda sp: sp.tuning.miss_reflex_share * sp.S), col(lambda sp: sp.tuning.miss_urgent_share * sp.S),
        col(lambda sp: sp.tuning.drift_still_share * sp.S), col(lambda sp: sp.tuning.strain_start),
        col(lambda sp: sp.tuning.strain_span), col(lambda sp: sp.tuning.miss_strain_share * sp.S),
        col(lambda sp: sp.tuning.edge_check_dot), col(lambda sp: sp.tuning.edge_miss_share * sp.S),
        gait_mod.GaitTable.of([sp.gait_settings for sp in spiders], [sp.params.stride for sp in spiders], legs),
        *(np.array([f(sp) for sp in spiders], dtype=float) for f in (
            lambda sp: sp.S, lambda sp: max(sp.params.speed, 1e-6), lambda sp: sp.tuning.turn_rate_foot_share * sp.S,
            lambda sp: sp.tuning.drift_stride, lambda sp: sp.tuning.drift_min_share * sp.S,
            lambda sp: sp.tuning.drift_slack_share * sp.S, lambda sp: sp.params.abdomen.elevation_gain,
            lambda sp: sp.params.abdomen.dorsal_max_rad, lambda sp: sp.params.abdomen.ventral_max_rad,
            lambda sp: sp.tuning.urgent_wait_s, lambda sp: sp.tuning.knee_fix_slack_share * sp.S,
            lambda sp: sp.tuning.knee_fix_depth_share * sp.S, lambda sp: sp.tuning.knee_fix_wait_share * sp.S)),
        radii, pairs, shells, BonePairs.of(pairs, radii), shells.abdomen())
    _cache[:] = [consts]
    return consts
