"""When each leg steps: gait patterns as phase offsets, and the per-leg swing/stance state machine.

Each leg follows a shared cycle phase (0..1) shifted by its pattern offset; its swing window is the first
``1 - duty`` of its own cycle. A leg lifts only while no neighbouring leg is in the air, and a reflex lifts
it early when its foot is about to leave its reach. The patterns come from the leg layout (see
``skeleton.LegLayout``): alternating sets (the tetrapod of eight legs, the tripod of six: legs of one set are
every other pair, alternating sides) and a metachronal wave, back to front on each side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .skeleton import LegLayout


@dataclass(frozen=True)
class GaitSettings:
    """Timing of the walk.

    stride_share : natural stride length (foot travel per cycle) at a walk, in leg spans S.
    walk_speed_share : the walking speed, in S per second, up to which the duty factor is ``duty_walk``.
    duty_walk, duty_run : duty factor at a walk and at ``run_speed_share`` (S/s) and above (TETRAPOD).
    min_frequency_hz, max_frequency_hz : stride frequency bounds.
    min_swing_s, max_swing_s : shortest and longest swing, seconds (a slow walk lengthens the stance,
        not the swing).
    duty_wave_walk, duty_wave_run : the WAVE pattern's duty factors at a walk and a run.
    moving_share : feet slower than this share of the cruising speed do not run the cycle.
    window_extra, window_max : a leg may lift up to this share of a cycle after its swing window opens,
        and never later than this share into its cycle.
    set_gap : share of a cycle kept free between the two alternating sets' swings.
    lag_max : the largest lag between neighbouring legs' swings in a set's wave, cycles.
    reflex_need_cap : reflex legs lift before routine ones (urgent ones first of all), ranked by their need
        (how far past its reflex thresholds a leg is, 1 at them: see :func:`legs_to_lift_many`) up to this cap,
        plus their place in their swing window (0..1): the need decides between two legs unless their needs
        are closer than their window places are apart.
    """

    pattern: str = "TETRAPOD"
    stride_share: float = 0.34
    walk_speed_share: float = 1.0
    run_speed_share: float = 4.0
    duty_walk: float = 0.68
    duty_run: float = 0.52
    min_frequency_hz: float = 0.6
    max_frequency_hz: float = 8.0
    min_swing_s: float = 0.09
    max_swing_s: float = 0.16
    duty_wave_walk: float = 0.86
    duty_wave_run: float = 0.80
    moving_share: float = 0.05
    window_extra: float = 0.15
    window_max: float = 0.6
    set_gap: float = 0.02
    lag_max: float = 0.05
    reflex_need_cap: float = 2.0


@dataclass(frozen=True)
class GaitTable:
    """The gait settings of N spiders stacked, for timing them all at once: each field is (N,), named
    and in the units of :class:`GaitSettings` (``wave``: the WAVE pattern; ``stride_share`` already
    scaled by each spider's stride multiplier)."""

    wave: np.ndarray
    stride_share: np.ndarray
    walk_speed_share: np.ndarray
    run_speed_share: np.ndarray
    duty_walk: np.ndarray
    duty_run: np.ndarray
    min_frequency_hz: np.ndarray
    max_frequency_hz: np.ndarray
    min_swing_s: np.ndarray
    max_swing_s: np.ndarray
    duty_wave_walk: np.ndarray
    duty_wave_run: np.ndarray
    moving_share: np.ndarray
    window_extra: np.ndarray
    window_max: np.ndarray
    set_gap: np.ndarray
    lag_max: np.ndarray
    reflex_need_cap: np.ndarray
    set_b: np.ndarray  # (L,) 1 for the legs of the second alternating set (R1 L2 R3 L4 for a spider)
    wave_rank: np.ndarray  # (L,) place of each leg in its side's back-to-front wave (the back pair is 0)
    wave_offsets: np.ndarray  # (L,) offsets of the WAVE pattern, cycles
    neighbours: np.ndarray  # (L, L) bool, legs that should not swing together
    # Derived, for Python loops over few spiders: (L,) tuples of each leg's neighbours, and (N,) each
    # spider's fields above as Python numbers (a dict by field name).
    neighbour_lists: tuple = field(init=False, repr=False, compare=False)
    rows: tuple = field(init=False, repr=False, compare=False)

    @classmethod
    def of(cls, settings: list[GaitSettings], stride_scales, legs: LegLayout) -> GaitTable:
        for g in settings:
            if g.pattern not in PATTERNS:
                raise ValueError(f"unknown gait pattern {g.pattern!r}; known: {', '.join(PATTERNS)}")

        def col(name):
            return np.array([getattr(g, name) for g in settings], dtype=float)

        n = legs.n_pairs
        rank = (n - 1 - legs.pair).astype(float)
        neighbours = np.zeros((legs.n_legs, legs.n_legs), dtype=bool)
        for a, b in legs.neighbour_pairs:
            neighbours[a, b] = neighbours[b, a] = True
        # The wave: on each side the back leg first, the legs 1/n of a cycle apart, the right side half a
        # cycle after the left.
        wave_offsets = ((1.0 / n) * rank + 0.5 * legs.side.astype(float)) % 1.0
        return cls(np.array([g.pattern == "WAVE" for g in settings]), col("stride_share") * np.asarray(stride_scales),
                   col("walk_speed_share"), col("run_speed_share"), col("duty_walk"), col("duty_run"),
                   col("min_frequency_hz"), col("max_frequency_hz"), col("min_swing_s"), col("max_swing_s"),
                   col("duty_wave_walk"), col("duty_wave_run"), col("moving_share"), col("window_extra"),
                   col("window_max"), col("set_gap"), col("lag_max"), col("reflex_need_cap"),
                   ((legs.pair + legs.side) % 2).astype(float), rank, wave_offsets, neighbours)

    def __post_init__(self):
        object.__setattr__(self, "neighbour_lists",
                           tuple(tuple(np.flatnonzero(row).tolist()) for row in self.neighbours))
        per_spider = [f for f in _PER_SPIDER if f != "wave"]
        columns = [getattr(self, f).tolist() for f in per_spider]
        rows = tuple({"wave": bool(w), **dict(zip(per_spider, values, strict=True))}
                     for w, *values in zip(self.wave.tolist(), *columns, strict=True))
        object.__setattr__(self, "rows", rows)


PATTERNS = ("TETRAPOD", "WAVE")
_PER_SPIDER = ("wave", "stride_share", "walk_speed_share", "run_speed_share", "duty_walk", "duty_run",
               "min_frequency_hz", "max_frequency_hz", "min_swing_s", "max_swing_s", "duty_wave_walk",
               "duty_wave_run", "moving_share", "window_extra", "window_max", "set_gap", "lag_max", "reflex_need_cap")
_ONE_BY_ONE = 8
"""Up to this many spiders are timed, and choose the legs that lift, one by one in Python numbers (on so few,
cheaper than numpy's per-call cost; the same numbers: the same IEEE operations in the same order)."""


def duty_factor(settings: GaitSettings | GaitTable, speed_share):
    """Duty factor (share of the cycle a foot is planted) at ``speed_share`` S/s: 0.68 at a walk, falling.

    For a :class:`GaitTable`, ``speed_share`` and the result are (N,).
    """
    if isinstance(settings, GaitSettings):
        wave = settings.pattern == "WAVE"
        lo = settings.duty_wave_run if wave else settings.duty_run
        hi = settings.duty_wave_walk if wave else settings.duty_walk
    else:
        lo = np.where(settings.wave, settings.duty_wave_run, settings.duty_run)
        hi = np.where(settings.wave, settings.duty_wave_walk, settings.duty_walk)
    span = np.maximum(settings.run_speed_share - settings.walk_speed_share, 1e-6)
    # (np.minimum(np.maximum()) is np.clip's arithmetic without its Python wrappers: these run every step
    # on arrays of one value a spider, where numpy's per-call cost is all of the time.)
    t = np.minimum(np.maximum((speed_share - settings.walk_speed_share) / span, 0.0), 1.0)
    return hi + (lo - hi) * t


def stride_frequency(settings: GaitSettings | GaitTable, speed_share, stride_scale: float = 1.0):
    """Cycles per second at ``speed_share`` S/s: speed over stride length, within bounds (arrays: (N,))."""
    walk = settings.walk_speed_share
    # running spiders lengthen their stride too
    longer = 1.0 + 0.25 * np.minimum(np.maximum((speed_share - walk) / walk, 0.0), 2.0)
    stride = settings.stride_share * stride_scale * longer
    return np.minimum(np.maximum(speed_share / stride, settings.min_frequency_hz), settings.max_frequency_hz)


def time_step(table: GaitTable, foot_speed: np.ndarray, span: np.ndarray, cruise: np.ndarray, phase: np.ndarray,
              dt: float):
    """One step of N spiders' gait timing.

    foot_speed : (N,) how fast the feet must move (travel plus turning), m/s.  span, cruise : (N,) leg span
    (m) and cruising speed (m/s).  phase : (N,) the cycle phases, cycles.  dt : seconds.

    Returns ``(moving, duty, freq, swing_steps, phase, offsets)``: (N,) bool whether the cycle runs, (N,)
    duty factors, (N,) stride frequencies (Hz), (N,) int steps a swing lasts, (N,) the phases after the
    step, and (N, L) the legs' phase offsets.
    """
    if len(foot_speed) <= _ONE_BY_ONE:
        return _time_step_each(table, foot_speed, span, cruise, phase, dt)
    speed_share = foot_speed / span
    moving = (foot_speed > table.moving_share * cruise) & (foot_speed > 1e-6)
    duty = duty_factor(table, speed_share)
    freq = stride_frequency(table, np.maximum(speed_share, 1e-3))
    freq = np.minimum(freq, (1.0 - duty) / table.min_swing_s)  # a swing must fit in its window of the cycle
    # Feet land on frames: a swing lasts a whole number of steps, and the cycle is fitted to it so the
    # duty factor stays what the gait asks for.
    swing_s = np.minimum(np.maximum((1.0 - duty) / freq, table.min_swing_s), table.max_swing_s)
    swing_steps = np.maximum(2, np.rint(swing_s / dt)).astype(np.int64)  # (rint: np.round's own rounding)
    freq = np.where(moving, (1.0 - duty) / (swing_steps * dt), freq)
    phase = phase + np.where(moving, freq * dt, 0.0)
    return moving, duty, freq, swing_steps, phase, phase_offsets_many(table, duty)


def _time_step_each(table: GaitTable, foot_speed: np.ndarray, span: np.ndarray, cruise: np.ndarray,
                    phase: np.ndarray, dt: float):
    """:func:`time_step` (the same arguments and results) one spider at a time in Python floats: the same
    operations as :func:`duty_factor`, :func:`stride_frequency`, :func:`time_step` and
    :func:`phase_offsets_many` on arrays, in the same order (min(max()) for a clip, round() for np.rint:
    both round half to even)."""
    steps = float(max(int(table.wave_rank.max()), 1))
    set_b, wave_rank, wave_offsets = table.set_b.tolist(), table.wave_rank.tolist(), table.wave_offsets.tolist()
    out = []
    for g, fs, sp, cr, ph in zip(table.rows, foot_speed.tolist(), span.tolist(), cruise.tolist(), phase.tolist(),
                                 strict=True):
        speed_share = fs / sp
        moving = fs > g["moving_share"] * cr and fs > 1e-6
        lo = g["duty_wave_run"] if g["wave"] else g["duty_run"]
        hi = g["duty_wave_walk"] if g["wave"] else g["duty_walk"]
        walk = g["walk_speed_share"]
        t = min(max((speed_share - walk) / max(g["run_speed_share"] - walk, 1e-6), 0.0), 1.0)
        duty = hi + (lo - hi) * t
        share = max(speed_share, 1e-3)
        longer = 1.0 + 0.25 * min(max((share - walk) / walk, 0.0), 2.0)
        stride = g["stride_share"] * 1.0 * longer
        freq = min(max(share / stride, g["min_frequency_hz"]), g["max_frequency_hz"])
        freq = min(freq, (1.0 - duty) / g["min_swing_s"])
        swing_s = min(max((1.0 - duty) / freq, g["min_swing_s"]), g["max_swing_s"])
        swing_steps = max(2, round(swing_s / dt))
        if moving:
            freq = (1.0 - duty) / (swing_steps * dt)
        ph = ph + (freq * dt if moving else 0.0)
        if g["wave"]:
            offsets = wave_offsets
        else:
            lag = min(max((0.5 - (1.0 - duty) - g["set_gap"]) / steps, 0.0), g["lag_max"])
            offsets = [(0.5 * b + lag * r) % 1.0 for b, r in zip(set_b, wave_rank, strict=True)]
        out.append((moving, duty, freq, swing_steps, ph, offsets))
    moving, duty, freq, swing_steps, phase, offsets = zip(*out, strict=True)
    return (np.array(moving, dtype=bool), np.array(duty), np.array(freq), np.array(swing_steps, dtype=np.int64),
            np.array(phase), np.array(offsets))


def phase_offsets_many(table: GaitTable, duty: np.ndarray) -> np.ndarray:
    """(N, L) phase offsets of the legs' swing windows, in cycles, for N spiders' patterns and duty factors.

    Alternating sets (TETRAPOD): the two sets half a cycle apart, each a back-to-front wave with a lag that
    keeps neighbouring legs' swings apart. WAVE (``table.wave`` True): a metachronal wave, back to front a
    1/n cycle apart on each side (L4 to L1 a quarter cycle apart for a spider), the right side half a cycle
    after the left.
    """
    # Small enough that a set's swings fit in its half cycle: the two sets do not overlap.
    steps = max(int(table.wave_rank.max()), 1)
    lag = np.minimum(np.maximum((0.5 - (1.0 - duty) - table.set_gap) / float(steps), 0.0), table.lag_max)
    alternating = (0.5 * table.set_b + lag[:, None] * table.wave_rank) % 1.0
    return np.where(table.wave[:, None], table.wave_offsets, alternating)


_ROWS_ONE_BY_ONE = 24
"""Up to this many spiders choose their legs one by one in Python (on so few, cheaper than numpy's
per-call cost of the rank-by-rank pass over all of them; the same choices)."""


def _pick_many(neighbours: np.ndarray, want: np.ndarray, urgency: np.ndarray, airborne: np.ndarray,
               waiting: np.ndarray, reflex: np.ndarray, urgent: np.ndarray) -> np.ndarray:
    """(M, L) bool, the legs of M spiders that start a swing (see :func:`legs_to_lift_many`): the wanted
    legs (``want`` (M, L) bool) are visited by falling ``urgency`` (M, L), one rank at a time for all
    spiders; one goes unless a neighbour (``neighbours`` (L, L) bool) is ``airborne`` (M, L, updated in
    place), or, for a routine swing, a neighbour is ``waiting`` for a reflex step; ``urgent`` legs go anyway."""
    # Legs that do not want to lift change nothing: only the wanted ones are visited (sorted last here).
    order = np.argsort(np.where(want, -urgency, np.inf), axis=1)
    picked = np.zeros_like(want)
    at = np.arange(len(want))
    for rank in range(int(want.sum(axis=1).max())):
        leg = order[:, rank]
        near = neighbours[leg]  # (M, L)
        # A leg that must step soon has priority: its neighbours do not start a routine swing meanwhile.
        held = (airborne & near).any(axis=1) | (~reflex[at, leg] & (waiting & near).any(axis=1))
        go = want[at, leg] & (~held | urgent[at, leg])
        picked[at[go], leg[go]] = True
        airborne[at[go], leg[go]] = True
    return picked


def _pick(neighbour_lists: tuple, want: list, urgency: list, airborne: list, waiting: list, reflex: list,
          urgent: list) -> list:
    """One spider's row of :func:`_pick_many`, in Python lists (L,) (``airborne`` updated in place): the
    same rules, the legs in the same order (the same keys sorted; no two legs of a spider share one, their
    phase offsets differ)."""
    picked = [False] * len(want)
    for leg in sorted((k for k, w in enumerate(want) if w), key=lambda k: -urgency[k]):
        near = neighbour_lists[leg]
        held = any(airborne[j] for j in near) or (not reflex[leg] and any(waiting[j] for j in near))
        if not held or urgent[leg]:
            picked[leg] = airborne[leg] = True
    return picked


@dataclass
class GaitState:
    """Per-leg stepping state.

    phase : shared cycle phase, cycles (grows without bound).
    swinging : (L,) bool.  swing_t : (L,) swing progress 0..1.  swing_time : (L,) seconds of the swing.
    done_cycle : (L,) int, the last cycle in which each leg has stepped (or skipped).
    waited : (L,) seconds a missed foot has waited so far for a neighbour about to land (stepping).
    """

    phase: float
    swinging: np.ndarray
    swing_t: np.ndarray
    swing_time: np.ndarray
    done_cycle: np.ndarray
    waited: np.ndarray

    @classmethod
    def for_legs(cls, n_legs: int) -> GaitState:
        """All ``n_legs`` feet planted, at the start of the cycle."""
        return cls(0.0, np.zeros(n_legs, dtype=bool), np.zeros(n_legs), np.full(n_legs, 0.2),
                   np.full(n_legs, -1, dtype=np.int64), np.zeros(n_legs))


def legs_to_lift_many(table: GaitTable, phase: np.ndarray, done_cycle: np.ndarray, swinging: np.ndarray,
                      offsets: np.ndarray, duty: np.ndarray, moving: np.ndarray, reflex: np.ndarray,
                      urgent: np.ndarray, need: np.ndarray) -> np.ndarray:
    """Which planted legs of N spiders start a swing now.

    Parameters
    ----------
    table : the spiders' gait table (its leg neighbours and wave ranks).
    phase, duty : (N,) shared cycle phases (cycles) and duty factors.  moving : (N,) bool, the body
        travels (the cycle runs).  offsets : (N, L) phase offsets, cycles.
    done_cycle : (N, L) int, the last cycle each leg has stepped (or skipped) in; updated in place.
    swinging : (N, L) bool.  reflex : (N, L) bool, legs whose foot must be moved now (about to leave
        reach), even off-cycle.  urgent : (N, L) bool, reflex legs that lift even while a neighbour is in
        the air (a leg whose bones pass through the surface: a visible fault worse than two neighbours
        swinging together). (N, L) bool.  need : (N, L) >= 0, how badly each leg must step: its largest
        ratio to a reflex threshold (1 at it). Urgent legs are visited first, then the other reflex legs by
        need (up to ``reflex_need_cap``) plus window place, then routine legs by window place: of two reflex
        legs that are neighbours the needier mostly goes first (otherwise a leg that lands and lifts again at
        once can hold its neighbour until the IK misses it, and it must step beside it).

    Returns
    -------
    (N, L) bool. At most one of any neighbouring pair is in the air afterwards; back legs go first.
    """
    if len(phase) <= _ONE_BY_ONE:
        return _legs_to_lift_each(table, phase, done_cycle, swinging, offsets, duty, moving, reflex, urgent, need)
    leg_phase = phase[:, None] - offsets
    floor = np.floor(leg_phase)
    cycle = floor.astype(np.int64)
    frac = leg_phase - floor  # (the same numbers as subtracting the int cycle: it converts back exactly)
    window = frac < np.minimum(1.0 - duty + table.window_extra, table.window_max)[:, None]
    fresh = cycle > done_cycle
    due = moving[:, None] & window & fresh
    want = (due | reflex) & ~swinging
    missed = moving[:, None] & ~window & fresh & ~swinging
    done_cycle[missed] = cycle[missed]
    lift = np.zeros(swinging.shape, dtype=bool)
    if not np.count_nonzero(want):
        return lift
    rows = np.flatnonzero(want.any(axis=1))
    want, reflex_r, urgent_r = want[rows], reflex[rows], urgent[rows]
    airborne = swinging[rows].copy()
    waiting = reflex_r & ~swinging[rows]
    # Urgent first (a needier neighbour visited before would lift beside it), then reflex by need plus window
    # place, then routine by window place; ties: back legs first. The legs are visited in that order.
    boost = 10.0 + np.minimum(need[rows], table.reflex_need_cap[rows][:, None]) + np.where(urgent_r, 10.0, 0.0)
    urgency = np.where(reflex_r, boost, 0.0) + frac[rows] + 0.001 * (table.wave_rank.max() - table.wave_rank)
    if len(rows) <= _ROWS_ONE_BY_ONE:
        lift[rows] = [_pick(table.neighbour_lists, *lists) for lists in zip(
            want.tolist(), urgency.tolist(), airborne.tolist(), waiting.tolist(), reflex_r.tolist(),
            urgent_r.tolist(), strict=True)]
    else:
        lift[rows] = _pick_many(table.neighbours, want, urgency, airborne, waiting, reflex_r, urgent_r)
    done = lift & due
    done_cycle[done] = cycle[done]
    return lift


def _legs_to_lift_each(table: GaitTable, phase: np.ndarray, done_cycle: np.ndarray, swinging: np.ndarray,
                       offsets: np.ndarray, duty: np.ndarray, moving: np.ndarray, reflex: np.ndarray,
                       urgent: np.ndarray, need: np.ndarray) -> np.ndarray:
    """:func:`legs_to_lift_many` (the same arguments and results, ``done_cycle`` updated in place) one
    spider at a time in Python numbers: the same operations in the same order."""
    rank_bias = (0.001 * (table.wave_rank.max() - table.wave_rank)).tolist()
    lift = np.zeros(swinging.shape, dtype=bool)
    for k, (g, ph, offs, done, air, wants_reflex, is_urgent, d, runs, needs) in enumerate(zip(
            table.rows, phase.tolist(), offsets.tolist(), done_cycle.tolist(), swinging.tolist(), reflex.tolist(),
            urgent.tolist(), duty.tolist(), moving.tolist(), need.tolist(), strict=True)):
        limit = min(1.0 - d + g["window_extra"], g["window_max"])
        want, urgency, due, cycles = [], [], [], []
        for leg, offset in enumerate(offs):
            leg_phase = ph - offset
            floor = math.floor(leg_phase)
            frac = leg_phase - floor
            window = frac < limit
            fresh = floor > done[leg]
            due.append(runs and window and fresh)
            want.append((due[-1] or wants_reflex[leg]) and not air[leg])
            if runs and not window and fresh and not air[leg]:
                done[leg] = floor  # missed this cycle's window
            boost = 10.0 + min(needs[leg], g["reflex_need_cap"]) + (10.0 if is_urgent[leg] else 0.0)
            urgency.append((boost if wants_reflex[leg] else 0.0) + frac + rank_bias[leg])
            cycles.append(floor)
        if any(want):
            waiting = [r and not a for r, a in zip(wants_reflex, air, strict=True)]
            picked = _pick(table.neighbour_lists, want, urgency, list(air), waiting, wants_reflex, is_urgent)
            lift[k] = picked
            for leg, go in enumerate(picked):
                if go and due[leg]:
                    done[leg] = cycles[leg]
        done_cycle[k] = done
    return lift
