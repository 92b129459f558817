"""Gait realism from a walk's per-frame foot contacts, compared with walking spiders.

Input everywhere is ``contact``: an (F, 8) bool array (True while a foot is planted), legs ordered
``L1..L4, R1..R4`` (1 = front), frames at ``fps``. Spider biology used for comparison:

* Duty factor (share of a stride a foot is planted) about 0.68 at a walk, falling toward 0.5 when running.
* Barth's alternating tetrapod: set A = L1 R2 L3 R4 and set B = R1 L2 R3 L4 step half a cycle apart, so
  neighbouring legs never swing together and at most four legs are in the air.
* Metachronal, back-to-front waves along each side: of two legs of the same set on one side, the hind one
  (L3 before L1, L4 before L2) lifts first.
"""

from __future__ import annotations

from typing import Any

import numpy as np

LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
SIDES = ((0, 1, 2, 3), (4, 5, 6, 7))
#: Barth's tetrapod set of each leg: 0 for L1 R2 L3 R4, 1 for R1 L2 R3 L4.
TETRAPOD_SET = np.array([0, 1, 0, 1, 1, 0, 1, 0])
#: Same-side pairs within a set, (hind, fore).
SET_PAIRS = ((2, 0), (3, 1), (6, 4), (7, 5))
BIOLOGY = {"duty": 0.68, "max_swinging": 4, "mean_swinging": 8 * (1 - 0.68), "neighbour_swing_frames": 0,
           "tetrapod_phase_error": 0.0, "set_purity": 1.0, "set_hind_first": 1.0}


def lift_offs(contact: np.ndarray) -> list[np.ndarray]:
    """Per leg, the frames at which the foot leaves the surface (planted the frame before)."""
    c = np.asarray(contact, bool)
    return [np.flatnonzero(c[:-1, k] & ~c[1:, k]) + 1 for k in range(c.shape[1])]


def _cycles(lifts: list[np.ndarray]) -> tuple[list[np.ndarray], float | None]:
    """Per leg, the (start, end) frames of its strides (lift-off to lift-off) that are not pauses."""
    periods = np.concatenate([np.diff(t) for t in lifts]) if lifts else np.zeros(0)
    if periods.size == 0:
        return [np.zeros((0, 2), int) for _ in lifts], None
    typical = float(np.median(periods))
    out = []
    for t in lifts:
        pairs = np.stack([t[:-1], t[1:]], axis=1) if len(t) > 1 else np.zeros((0, 2), int)
        length = pairs[:, 1] - pairs[:, 0]
        out.append(pairs[(length >= 0.5 * typical) & (length <= 2.0 * typical)])
    return out, typical


def stride_duty(contact: np.ndarray) -> tuple[np.ndarray, float | None]:
    """(8,) mean duty factor per leg over its strides (pauses and standing left out), and the stride period in
    frames; NaN for a leg without a complete stride."""
    c = np.asarray(contact, bool)
    cycles, typical = _cycles(lift_offs(c))
    duty = np.full(c.shape[1], np.nan)
    for k, pairs in enumerate(cycles):
        if len(pairs):
            duty[k] = float(np.mean([c[a:b, k].mean() for a, b in pairs]))
    return duty, typical


def relative_phases(contact: np.ndarray, ref: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Circular mean phase (cycles, in [0, 1)) of each leg's lift-offs within the strides of leg ``ref``, and
    its concentration R in [0, 1] (1: always the same phase). NaN where there is no data."""
    lifts = lift_offs(contact)
    cycles, _ = _cycles(lifts)
    phase = np.full(len(lifts), np.nan)
    strength = np.full(len(lifts), np.nan)
    for k, t in enumerate(lifts):
        samples = []
        for a, b in cycles[ref]:
            inside = t[(t >= a) & (t < b)]
            samples += list((inside - a) / (b - a))
        if samples:
            z = np.exp(2j * np.pi * np.asarray(samples)).mean()
            phase[k] = (np.angle(z) / (2 * np.pi)) % 1.0
            strength[k] = abs(z)
    return phase, strength


def _circular_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.abs(a - b) % 1.0
    return np.minimum(d, 1.0 - d)


def wave_order_share(contact: np.ndarray) -> float | None:
    """Share of consecutive lift-offs on one side that follow the back-to-front order L4 -> L3 -> L2 -> L1
    (R4 -> ... -> R1), where the front leg is followed by the hind one again (a new wave).

    Lift-offs in the same frame are taken hind leg first; gaps longer than two strides (pauses) are skipped.
    A wave gait scores 1; the alternating tetrapod with hind-first sets (L3 L1, then L4 L2) scores 0.25.
    """
    lifts = lift_offs(contact)
    _, typical = _cycles(lifts)
    if typical is None:
        return None
    follows = total = 0
    for side in SIDES:
        events = sorted((int(f), -pos) for pos, leg in enumerate(side) for f in lifts[leg])
        for (fa, pa), (fb, pb) in zip(events[:-1], events[1:], strict=True):
            if fb - fa > 2 * typical:
                continue
            a, b = -pa, -pb  # position on the side: 0 = front ... 3 = hind
            total += 1
            follows += (b == a - 1) or (a == 0 and b == 3)
    return follows / total if total else None


def set_order(contact: np.ndarray) -> dict[str, float] | None:
    """How the two legs of a tetrapod set on one side (L3 and L1, L4 and L2, ...) share their step.

    For each lift-off of the fore leg, the hind leg's nearest lift-off within a quarter stride: before it
    (hind first, the biological back-to-front wave), in the same frame (together), or after it (fore first).
    Returns the shares of the three, or None without strides.
    """
    lifts = lift_offs(contact)
    _, typical = _cycles(lifts)
    if typical is None:
        return None
    counts = {"hind_first": 0, "together": 0, "fore_first": 0}
    window = 0.25 * typical
    for hind, fore in SET_PAIRS:
        th = lifts[hind]
        if not len(th):
            continue
        for t in lifts[fore]:
            dt = th - t
            near = dt[np.abs(dt) <= window]
            if not near.size:
                continue
            d = near[np.argmin(np.abs(near))]
            counts["hind_first" if d < 0 else "together" if d == 0 else "fore_first"] += 1
    total = sum(counts.values())
    return {k: v / total for k, v in counts.items()} if total else None


def set_purity(contact: np.ndarray) -> float | None:
    """Share of frames with a leg in the air in which every swinging leg belongs to the same tetrapod set."""
    swinging = ~np.asarray(contact, bool)
    busy = swinging.any(axis=1)
    if not busy.any():
        return None
    in_a = (swinging & (TETRAPOD_SET == 0)).any(axis=1)
    in_b = (swinging & (TETRAPOD_SET == 1)).any(axis=1)
    return float(np.mean(~(in_a & in_b)[busy]))


def gait_figures(contact: np.ndarray, fps: float) -> dict[str, Any]:
    """Everything above for one walk (JSON-friendly: floats, None where there are no strides)."""
    contact = np.asarray(contact, bool)
    duty, period = stride_duty(contact)
    phase, strength = relative_phases(contact)
    ideal = 0.5 * TETRAPOD_SET
    err = _circular_distance(phase, ideal)[1:]
    ok = np.isfinite(err)
    steps = sum(len(t) for t in lift_offs(contact))

    def num(v):
        return None if v is None or not np.isfinite(v) else float(v)

    return {
        "steps": int(steps),
        "stride_period_s": None if period is None else period / fps,
        "duty_stride": [num(d) for d in duty],
        "duty_mean": num(np.nanmean(duty)) if np.isfinite(duty).any() else None,
        "duty_min": num(np.nanmin(duty)) if np.isfinite(duty).any() else None,
        "duty_max": num(np.nanmax(duty)) if np.isfinite(duty).any() else None,
        "duty_overall": [float(d) for d in contact.mean(axis=0)],
        "phase_re_L1": [num(p) for p in phase],
        "phase_strength": [num(s) for s in strength],
        "tetrapod_phase_error": float(err[ok].mean()) if ok.any() else None,
        "set_purity": set_purity(contact),
        "wave_order_share": wave_order_share(contact),
        "set_order": set_order(contact),
    }
