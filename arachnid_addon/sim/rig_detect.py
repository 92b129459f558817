"""Reading a rig someone else made: which bone carries the body, which chains are legs, which side each leg is
on, their order front to back and which way the creature faces, from bone names and, where names say
nothing, from the rest geometry.

Everything is in the armature's own space (the rig object's local space, its units), rest pose. Vectors
are (3,) numpy arrays; the result is plain data (:class:`Adoption`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

MAX_BONES_A_LEG = 6
MAX_PAIRS = 5
ZERO_SHARE = 1e-3
"""A leg bone shorter than this share of its leg counts as having zero length."""


class AdoptError(ValueError):
    """A rig that cannot be adopted, with a message that names the bones involved."""


@dataclass(frozen=True)
class RestBone:
    """One bone of the rig in its rest pose, armature space.

    head, tail : (3,) positions.  z_axis : (3,) the bone's local +Z (its roll).  parent : name or None.
    locked : which of the bone's local rotation axes (X, Y, Z) its pose channels lock.
    """

    name: str
    parent: str | None
    head: np.ndarray
    tail: np.ndarray
    z_axis: np.ndarray
    locked: tuple[bool, bool, bool] = (False, False, False)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.tail - self.head))


@dataclass(frozen=True)
class LegChain:
    """A leg: its name (``L1`` ...) and its bones, hip to foot."""

    name: str
    bones: tuple[str, ...]


@dataclass(frozen=True)
class Adoption:
    """What :func:`detect` found: the body bone, the legs (left front to back, then right front to back),
    the creature's forward and up (unit (3,), armature space; forward snapped to an armature axis, named by
    ``forward_axis``: ``POS_X`` ... ``NEG_Z``), and notes on the guesses made."""

    body_bone: str
    legs: tuple[LegChain, ...]
    forward: np.ndarray
    up: np.ndarray
    forward_axis: str
    notes: tuple[str, ...] = ()


AXES = {"POS_X": (1, 0, 0), "NEG_X": (-1, 0, 0), "POS_Y": (0, 1, 0), "NEG_Y": (0, -1, 0), "POS_Z": (0, 0, 1),
        "NEG_Z": (0, 0, -1)}
"""The forward-axis choices, armature space."""

FRONT_WORDS = ("head", "eye", "jaw", "mandible", "chelicera", "fang", "antenna", "palp", "mouth", "face", "neck",
                "nose", "snout", "claw", "pincer", "front")
BACK_WORDS = ("abdomen", "tail", "gaster", "opisthosoma", "spinneret", "sting", "butt", "rear", "back", "petiole")
_NOT_LEG_WORDS = ("head", "eye", "jaw", "mandible", "chelicera", "fang", "antenna", "palp", "mouth", "neck", "tail",
                  "abdomen", "gaster", "opisthosoma", "spinneret", "sting", "wing", "spine", "ik", "pole", "target",
                  "ctrl", "control", "mch", "helper", "root", "weapon", "prop")


def _words(name: str) -> list[str]:
    """Lower-case words of a bone name: split at separators and at camelCase humps."""
    name = re.sub(r"([a-z])([A-Z])", r"\1 \2", name)
    return [w for w in re.split(r"[^A-Za-z0-9]+|(?<=[A-Za-z])(?=[0-9])|(?<=[0-9])(?=[A-Za-z])", name.lower()) if w]


def name_side(name: str) -> int | None:
    """0 for a left bone, 1 for a right one, from its name (``.L``, ``_r``, ``Left``, ``fl``/``br`` ...);
    None when the name does not say."""
    left = re.search(r"(?:[._\-\s])[Ll]$|^[Ll](?:[._\-\s]|\d)|left", name, re.IGNORECASE)
    if left and not re.search("right", name, re.I):
        return 0
    if re.search(r"(?:[._\-\s])[Rr]$|^[Rr](?:[._\-\s]|\d)|right", name, re.IGNORECASE):
        return 1
    for w in _words(name):
        if len(w) == 2 and w[0] in "fmbh" and w[1] in "lr":  # fl, ml, bl, hl / fr ...
            return "lr".index(w[1])
        if len(w) == 2 and w[1] in "fmbh" and w[0] in "lr":  # lf, rb ...
            return "lr".index(w[0])
    return None


def name_rank(name: str) -> float | None:
    """Front-to-back rank from a leg's name: front/fore 0, middle/mid 1, back/hind/rear 2 (also in ``fl``,
    ``ml``, ``bl``), else the first number in a name that says it is a leg or gives its side (``leg3``,
    ``L2.tibia``; not ``Bone.017``); None when the name does not say."""
    for w in _words(name):
        if w in ("front", "fore", "anterior"):
            return 0.0
        if w in ("middle", "mid"):
            return 1.0
        if w in ("back", "hind", "rear", "posterior"):
            return 2.0
        if len(w) == 2 and set(w) & set("lr") and set(w) & set("fmbh"):  # fl, ml, bl, hl, rf ...
            return {"f": 0.0, "m": 1.0, "b": 2.0, "h": 2.0}[(set(w) & set("fmbh")).pop()]
    numbers = re.findall(r"\d+", name)
    if not numbers or (name_side(name) is None and not has_word(name, ("leg",))):
        return None
    return float(numbers[0])


def has_word(name: str, words) -> bool:
    """Whether a word of ``name`` is one of ``words``, or (for words of five letters or more) starts with one
    (``antennae``, ``mandibles``); short words match whole only (``prop`` is not ``propodus``)."""
    return any(w == t or (len(t) >= 5 and w.startswith(t)) for w in _words(name) for t in words)


def _children(bones: dict[str, RestBone]) -> dict[str | None, list[str]]:
    kids: dict[str | None, list[str]] = {}
    for b in bones.values():
        kids.setdefault(b.parent, []).append(b.name)
    for v in kids.values():
        v.sort()
    return kids


def _chain_from(start: str, kids) -> tuple[str, ...] | None:
    """The bones from ``start`` down while each has exactly one child, ending at a bone without children;
    None when the chain branches."""
    chain = [start]
    while True:
        below = kids.get(chain[-1], [])
        if not below:
            return tuple(chain)
        if len(below) > 1:
            return None
        chain.append(below[0])


def _candidate_chains(body: str, bones, kids) -> list[tuple[str, ...]]:
    """Unbranched chains hanging from ``body`` (directly, or below a bone that branches into several) that
    are not named as a head, tail, antenna ... part."""
    out, todo = [], list(kids.get(body, []))
    while todo:
        start = todo.pop(0)
        chain = _chain_from(start, kids)
        if chain is None:  # a branching bone: a hip plate or a leg group; look below it
            if not has_word(start, _NOT_LEG_WORDS):
                todo.extend(kids.get(start, []))
            continue
        if not any(has_word(n, _NOT_LEG_WORDS) for n in chain):
            out.append(chain)
    return out


def _leg_chains(body: str, bones, kids) -> tuple[list[tuple[str, ...]], list[tuple[str, ...]]]:
    """(legs, one-bone legs) below ``body``: chains of two or more bones, and one-bone chains as long as a
    leg (a leg of one bone cannot bend; short one-bone chains are taken for accessories)."""
    chains = _candidate_chains(body, bones, kids)
    long = [c for c in chains if len(c) >= 2]
    if not long:
        return [], [c for c in chains if len(c) == 1]
    typical = float(np.median([_chain_length(c, bones) for c in long]))
    single = [c for c in chains if len(c) == 1 and _chain_length(c, bones) >= 0.3 * typical]
    return long, single


def _chain_length(chain, bones) -> float:
    return sum(bones[n].length for n in chain)


def _find_body(bones, kids, up: np.ndarray) -> str:
    """The bone with the most leg chains below it that reach the ground (their ends within a tenth of the
    rig's height of the lowest end; an arm or a tail does not); of several (a root above the body), the
    lowest: the bone the legs hang from. ``up`` (3,): world up in armature space."""
    heights = np.array([[b.head @ up, b.tail @ up] for b in bones.values()])
    tall = float(np.ptp(heights)) or 1.0
    ground = float(heights.min())
    def depth(name):
        d = 0
        while bones[name].parent is not None:
            name, d = bones[name].parent, d + 1
        return d

    best, best_score = None, None
    for name in sorted(bones):
        legs, _single = _leg_chains(name, bones, kids)
        if len(legs) < 2:
            continue
        standing = sum(float(bones[c[-1]].tail @ up) - ground < 0.1 * tall for c in legs)
        score = (standing, len(legs), depth(name))
        if best_score is None or score > best_score:
            best, best_score = name, score
    if best is None:
        raise AdoptError("found no bone with two or more leg chains below it (a leg is a chain of at least two "
                         "bones from the body to a free end); set the Body Bone in the sidebar")
    return best


def _plane_normal(points: np.ndarray) -> np.ndarray | None:
    """Unit normal (3,) of the best-fit plane through ``points`` (N, 3), or None when they lie on a line."""
    centred = points - points.mean(axis=0)
    _u, s, vt = np.linalg.svd(centred)
    if len(s) < 2 or s[1] < 1e-6 * max(s[0], 1e-30):
        return None
    return vt[-1] / np.linalg.norm(vt[-1])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def detect(bones_list: list[RestBone], up_hint: np.ndarray, body_bone: str = "",
           forward_axis: str = "") -> Adoption:
    """Find the body bone, the legs, their sides and order, and the forward direction of a rig.

    Parameters
    ----------
    bones_list : every bone of the armature (rest pose, armature space).
    up_hint : (3,) world up in armature space: which side of the feet the body is on when the rest pose
        does not tell (legs spread flat).
    body_bone : the user's choice of body bone ('' to detect it).
    forward_axis : the user's choice of forward axis (a key of :data:`AXES`; '' to detect it).

    Raises AdoptError (naming the bones involved) when the rig has no body with legs, fewer than two leg
    pairs, a leg without a partner, a one-bone leg, a bone of zero length, a leg of more than six bones, or
    a body bone inside a leg chain.
    """
    bones = {b.name: b for b in bones_list}
    kids = _children(bones)
    if body_bone and body_bone not in bones:
        raise AdoptError(f"there is no bone '{body_bone}' in the armature (Body Bone)")
    auto_body = ""
    try:
        auto_body = _find_body(bones, kids, _unit(np.asarray(up_hint, float)))
    except AdoptError:
        if not body_bone:
            raise
    body = body_bone or auto_body
    if auto_body and body != auto_body:
        for chain in _leg_chains(auto_body, bones, kids)[0]:
            if body in chain:
                raise AdoptError(f"the body bone '{body}' is inside the leg chain {' > '.join(chain)}; "
                                 f"choose the bone the legs hang from ('{auto_body}')")
    chains, single = _leg_chains(body, bones, kids)
    if single:
        raise AdoptError(f"the leg{'s' * (len(single) > 1)} {', '.join(c[0] for c in single)} "
                         f"{'are' if len(single) > 1 else 'is'} a single bone; a leg needs at least two bones "
                         "(a knee) to step")
    if not chains:
        raise AdoptError(f"the body bone '{body}' has no leg chains below it")
    # Blender keeps a bone whose head met its tail a few micrometres long: a thousandth of its leg is none.
    zero = [n for c in chains for n in c if bones[n].length <= ZERO_SHARE * max(_chain_length(c, bones), 1e-30)]
    if zero:
        raise AdoptError(f"the bone{'s' * (len(zero) > 1)} {', '.join(zero)} {'have' if len(zero) > 1 else 'has'} "
                         "zero length; give every leg bone a length")
    long = [c for c in chains if len(c) > MAX_BONES_A_LEG]
    if long:
        raise AdoptError(f"the leg {' > '.join(long[0])} has {len(long[0])} bones; Arachnid walks legs of 2 to "
                         f"{MAX_BONES_A_LEG} bones (merge some, or choose its first and last bone in the sidebar)")
    return _arrange(body, chains, bones, up_hint, forward_axis)


def _arrange(body: str, chains, bones, up_hint, forward_axis: str) -> Adoption:
    """Sides, order and direction of the legs ``chains`` of body bone ``body`` (see :func:`detect`)."""
    notes: list[str] = []
    hips = np.array([bones[c[0]].head for c in chains])
    tips = np.array([bones[c[-1]].tail for c in chains])
    centre = hips.mean(axis=0)
    up, note = _up(hips, tips, up_hint)
    notes += [note] if note else []
    sides = [_chain_side(c) for c in chains]
    if forward_axis:
        forward = np.array(AXES[forward_axis], float)
        if abs(float(np.dot(forward, up))) > 0.7:
            raise AdoptError(f"the forward axis {forward_axis} points along the creature's up; choose a "
                             "horizontal one")
        right = _unit(np.cross(forward - np.dot(forward, up) * up, up))
        lat = (hips - centre) @ right
        sides = [int(x > 0) for x in lat]
    elif all(s is not None for s in sides) and 0 in sides and 1 in sides:
        left = hips[[s == 0 for s in sides]].mean(axis=0)
        rightward = hips[[s == 1 for s in sides]].mean(axis=0) - left
        rightward -= np.dot(rightward, up) * up
        if np.linalg.norm(rightward) < 1e-9:
            raise AdoptError("the legs named left and right stand in the same place; check the .L/.R names of "
                             + ", ".join(c[0] for c in chains))
        forward = np.cross(up, _unit(rightward))
    else:
        forward, note = _forward_from_geometry(body, chains, bones, hips, tips, up)
        notes.append(note)
        right = np.cross(forward, up)
        sides = [int(x > 0) for x in (hips - centre) @ right]
    forward, forward_axis, off = _snap(forward, up)
    if off > SNAP_NOTE_DEG:
        notes.append(f"the creature faces {off:.0f} degrees off the armature's {forward_axis}; it walks along that "
                     "axis (rotate its bones in Edit Mode to face an axis for a straight walk)")
    up = _unit(up - np.dot(up, forward) * forward)
    right = np.cross(forward, up)
    # Names that disagree with the geometry (a .L leg on the right) are the geometry's call.
    legs = _pair(chains, sides, hips, tips, forward, right, centre)
    return Adoption(body, legs, forward, up, forward_axis, tuple(notes))


def _up(hips: np.ndarray, tips: np.ndarray, up_hint) -> tuple[np.ndarray, str]:
    """The creature's up (unit (3,)): the normal of the plane of its feet ``tips`` (N, 3), on the side of its
    hips (N, 3); ``up_hint`` (world up) when the feet do not span a plane facing roughly up. And a note
    when the hint was used."""
    up = _plane_normal(tips)
    hint = _unit(np.asarray(up_hint, float))
    if up is None or abs(float(np.dot(up, hint))) < 0.5:
        return hint, "up taken from the world (the feet do not span a plane facing up)"
    lift = float(np.dot(hips.mean(axis=0) - tips.mean(axis=0), up))
    if abs(lift) < 1e-3 * np.ptp(tips, axis=0).max():
        lift = float(np.dot(up, hint))
    return (up if lift > 0 else -up), ""


def mapped(body_bone: str, legs: list[LegChain], bones_list: list[RestBone], up_hint: np.ndarray,
           forward_axis: str) -> Adoption:
    """The adoption the user set up (body bone, legs in order, forward axis), checked: the same refusals as
    :func:`detect` for the chains given, and every leg hanging from the body bone."""
    bones = {b.name: b for b in bones_list}
    if body_bone not in bones:
        raise AdoptError(f"the body bone '{body_bone}' is not in the armature; set the Body Bone")
    for leg in legs:
        if len(leg.bones) < 2:
            raise AdoptError(f"leg {leg.name} ({leg.bones[0]}) is a single bone; a leg needs at least two bones")
        if len(leg.bones) > MAX_BONES_A_LEG:
            raise AdoptError(f"leg {leg.name} ({leg.bones[0]} to {leg.bones[-1]}) has {len(leg.bones)} bones; "
                             f"Arachnid walks legs of 2 to {MAX_BONES_A_LEG} bones")
        if body_bone in leg.bones:
            raise AdoptError(f"the body bone '{body_bone}' is inside the chain of leg {leg.name} "
                             f"({' > '.join(leg.bones)})")
        zero = [n for n in leg.bones if bones[n].length <= ZERO_SHARE * max(_chain_length(leg.bones, bones), 1e-30)]
        if zero:
            raise AdoptError(f"the bone{'s' * (len(zero) > 1)} {', '.join(zero)} of leg {leg.name} "
                             f"{'have' if len(zero) > 1 else 'has'} zero length")
        above = bones[leg.bones[0]].parent
        while above is not None and above != body_bone:
            above = bones[above].parent
        if above is None:
            raise AdoptError(f"leg {leg.name} ({leg.bones[0]}) does not hang from the body bone '{body_bone}'")
    if len(legs) % 2 or not 2 <= len(legs) // 2 <= MAX_PAIRS:
        raise AdoptError(f"{len(legs)} legs listed; Arachnid walks 2 to {MAX_PAIRS} pairs (left legs front to "
                         "back, then right legs front to back)")
    seen: dict[str, str] = {}
    for leg in legs:
        for name in leg.bones:
            if name in seen:
                raise AdoptError(f"the bone '{name}' is in leg {seen[name]} and in leg {leg.name}; give each leg its "
                                 "own bones")
            seen[name] = leg.name
    hips = np.array([bones[leg.bones[0]].head for leg in legs])
    tips = np.array([bones[leg.bones[-1]].tail for leg in legs])
    up, note = _up(hips, tips, up_hint)
    forward = np.array(AXES[forward_axis], float)
    if abs(float(np.dot(forward, up))) > 0.7:
        raise AdoptError(f"the forward axis {forward_axis} points along the creature's up; choose a horizontal one")
    forward = _unit(forward - np.dot(forward, up) * up)
    up = _unit(up - np.dot(up, forward) * forward)
    lateral = (hips - hips.mean(axis=0)) @ np.cross(forward, up)  # > 0: on the creature's right
    wrong = [leg.name for leg, x in zip(legs, lateral, strict=True) if (x > 0) != leg.name.startswith("R")]
    if wrong:
        raise AdoptError(f"facing {forward_axis}, the legs {', '.join(wrong)} stand on the other side than their "
                         "names say (L legs are the left ones); press Detect to name the legs for this forward axis")
    return Adoption(body_bone, tuple(legs), forward, up, forward_axis, (note,) if note else ())


def _chain_side(chain) -> int | None:
    """The side a leg's bone names agree on, or None."""
    votes = {name_side(n) for n in chain} - {None}
    return votes.pop() if len(votes) == 1 else None


SNAP_NOTE_DEG = 5.0
"""A creature found facing further than this off its nearest armature axis is told so (it walks along the axis)."""


def _snap(forward: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, str, float]:
    """``forward`` projected off ``up``, snapped to the nearest horizontal armature axis (the Forward setting
    is an axis): the axis, its name, and how far off it the creature faces, degrees."""
    f = _unit(forward - np.dot(forward, up) * up)
    key = max((k for k in AXES if abs(np.dot(AXES[k], up)) < 0.7), key=lambda k: float(np.dot(AXES[k], f)))
    axis = np.array(AXES[key], float)
    return axis, key, float(np.degrees(np.arccos(np.clip(np.dot(axis, f), -1.0, 1.0))))


def _forward_from_geometry(body, chains, bones, hips, tips, up) -> tuple[np.ndarray, str]:
    """The forward direction when leg names give no sides: the creature's mirror plane through the feet,
    and its front from named head/tail bones, leg numbers, or the body bone's direction."""
    centre = hips.mean(axis=0)
    e1 = _unit(np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0]))
    e2 = np.cross(up, e1)
    best, best_err = None, None
    points = np.vstack([hips, tips]) - centre
    n = len(chains)
    size = float(np.linalg.norm(points, axis=1).max())
    along = bones[body].tail - bones[body].head
    along = along - np.dot(along, up) * up
    along = along / np.linalg.norm(along) if np.linalg.norm(along) > 1e-9 * size else np.zeros(3)
    for deg in np.arange(0.0, 180.0, 1.0):
        a = np.cos(np.radians(deg)) * e1 + np.sin(np.radians(deg)) * e2  # candidate left-right axis
        lat = np.abs((hips - centre) @ a)
        # Each half gets n/2 legs, none of them near the plane (a leg on the midline is on neither side).
        if n % 2 or ((hips - centre) @ a > 0).sum() != n // 2 or lat.min() < 0.25 * np.median(lat):
            continue
        mirrored = points - 2.0 * np.outer(points @ a, a)
        err = np.linalg.norm(mirrored[:, None] - points[None], axis=-1).min(axis=1).sum()
        err += 0.5 * size * abs(float(np.dot(a, along)))  # bodies are long front to back
        if best_err is None or err < best_err - 1e-9:
            best, best_err = a, err
    if best is None:
        raise AdoptError(f"cannot split the {n} legs ({', '.join(c[0] for c in chains)}) into left and right "
                         "halves; name them .L/.R or set the forward axis in the sidebar")
    forward = np.cross(best, up)  # one of the two directions along the mirror plane
    cue = _front_cue(body, chains, bones, centre, forward)
    if cue is None:
        axis = bones[body].tail - bones[body].head
        along = float(np.dot(axis, forward))
        if abs(along) > 0.3 * np.linalg.norm(axis):
            return (forward if along > 0 else -forward), "forward guessed from the body bone's direction"
        return forward, "forward guessed (nothing tells front from back): check the forward axis"
    return (forward if cue > 0 else -forward), "forward found from the bones named as head, tail or leg order"


def _front_cue(body, chains, bones, centre, forward) -> float | None:
    """Positive when the named head parts and the first-numbered legs lie along ``forward``, negative when
    against it, None when no name says."""
    votes = 0.0
    for b in bones.values():
        if b.name == body:
            continue
        mid = 0.5 * (b.head + b.tail) - centre
        if has_word(b.name, FRONT_WORDS):
            votes += np.sign(np.dot(mid, forward))
        elif has_word(b.name, BACK_WORDS):
            votes -= np.sign(np.dot(mid, forward))
    ranks = [name_rank(c[0]) for c in chains]
    if all(r is not None for r in ranks) and len(set(ranks)) > 1:
        along = np.array([bones[c[0]].head @ forward for c in chains])
        votes -= 2.0 * float(np.sign(np.corrcoef(ranks, along)[0, 1]))
    return None if votes == 0 else votes


def _pair(chains, sides, hips, tips, forward, right, centre) -> tuple[LegChain, ...]:
    """Legs named L1..Ln (left, front to back) and R1..Rn, each left leg paired with the right one at the
    same place front to back. Raises AdoptError for a leg without a partner or too few pairs."""
    order = {0: [], 1: []}
    for i, s in enumerate(sides):
        order[s].append(i)
    for s in (0, 1):
        order[s].sort(key=lambda i: (-float((hips[i] - centre) @ forward), -float((tips[i] - centre) @ forward)))
    left, right_legs = order[0], order[1]
    if len(left) != len(right_legs):
        more, fewer = (left, right_legs) if len(left) > len(right_legs) else (right_legs, left)
        # The legs of the longer side with no mirror image among the other side's legs.
        mirror = hips - 2.0 * np.outer((hips - centre) @ right, right)
        unmatched = list(more)
        for j in fewer:
            k = min(unmatched, key=lambda i: float(np.linalg.norm(mirror[i] - hips[j])))
            unmatched.remove(k)
        names = ", ".join(chains[i][0] for i in unmatched)
        side = "left" if more is left else "right"
        verb = "have" if len(unmatched) > 1 else "has"
        raise AdoptError(f"the {side} leg{'s' * (len(unmatched) > 1)} {names} {verb} "
                         f"no partner on the other side ({len(left)} left legs, {len(right_legs)} right)")
    n = len(left)
    if n < 2:
        found = ", ".join(chains[i][0] for i in left + right_legs) or "none"
        raise AdoptError(f"found {n} leg pair{'s' * (n != 1)} (legs starting at {found}); a walker needs at "
                         "least two pairs")
    if n > MAX_PAIRS:
        raise AdoptError(f"found {n} leg pairs; Arachnid walks creatures of 2 to {MAX_PAIRS} pairs")
    legs = [LegChain(f"L{k + 1}", tuple(chains[i])) for k, i in enumerate(left)]
    legs += [LegChain(f"R{k + 1}", tuple(chains[i])) for k, i in enumerate(right_legs)]
    return tuple(legs)
