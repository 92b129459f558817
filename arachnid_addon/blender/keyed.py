"""Settings the user keyframed on a rig (Speed, Wander Bias): sampled frame by frame for the walk.

Their keys live in the rig's own action (on Blender 4.4+ in its slot): the action the user made by keying
``rig.arachnid.speed``, or the bake's action once a bake has taken it over (see ``keys.settings_only``).
Reads only.
"""

from __future__ import annotations

from . import keys

KEYABLE = ("speed", "wander_bias")
"""The ``rig.arachnid`` settings a walk reads frame by frame when they are keyed."""

_cache: dict[tuple, tuple[float, ...]] = {}


def setting_fcurve(rig, name: str):
    """The (unmuted) fcurve that keys ``rig.arachnid.<name>``, or None."""
    anim = rig.animation_data
    action = anim.action if anim is not None else None
    fcurves = keys.fcurves_of(rig, action) if action is not None else None
    path = f"arachnid.{name}"
    return next((fc for fc in fcurves or () if fc.data_path == path and not fc.mute), None)


def sampled(rig, name: str, first: int, last: int) -> tuple[float, ...] | None:
    """``rig.arachnid.<name>`` on each frame ``first``..``last`` as its keys give it, or None when it is not
    keyed (the walk then uses the setting's value)."""
    fc = setting_fcurve(rig, name)
    if fc is None or len(fc.keyframe_points) == 0:
        return None
    if len(fc.modifiers):  # a Noise or a Cycles modifier: its settings are not in the signature
        return tuple(float(fc.evaluate(f)) for f in range(first, last + 1))
    key = (rig.session_uid, first, last, keys.fcurve_signature(fc))
    found = _cache.get(key)
    if found is None:
        if len(_cache) > 64:  # the preview asks every frame: keep a few, sample again only after an edit
            _cache.clear()
        found = _cache[key] = tuple(float(fc.evaluate(f)) for f in range(first, last + 1))
    return found
