# SPDX-License-Identifier: GPL-3.0-or-later
"""The baked action: keys evaluate as written, survive save/reload, re-bake replaces, user actions are safe."""

import importlib
import importlib.util
import os
import pathlib
import subprocess
import tempfile
import textwrap

import bpy
import numpy as np
import pytest
from numpy.testing import assert_allclose

ROOT = pathlib.Path(__file__).resolve().parent.parent
KEYS_PATH = ROOT / "arachnid_addon" / "blender" / "keys.py"
VENV42_PYTHON = ROOT / ".venv42" / "bin" / "python"


def _load_keys():
    """``arachnid_addon.blender.keys``; loaded from its file if the package cannot be imported yet."""
    try:
        return importlib.import_module("arachnid_addon.blender.keys")
    except ImportError:
        spec = importlib.util.spec_from_file_location("arachnid_keys_under_test", KEYS_PATH)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module


keys = _load_keys()

BONES = ("A", "B")
FRAMES = np.arange(1.0, 51.0)
ATOL = 1e-5  # keyframe coordinates are stored as float32


def _make_rig(name="Rig"):
    """An armature object with two bones and a ``contact_L1`` custom property, linked and active."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for i, bone_name in enumerate(BONES):
        bone = arm.edit_bones.new(bone_name)
        bone.head = (0.0, float(i), 0.0)
        bone.tail = (0.0, float(i) + 1.0, 0.0)
    bpy.ops.object.mode_set(mode='OBJECT')
    obj.rotation_mode = 'QUATERNION'
    obj["contact_L1"] = 0.0
    return obj


def _channels(seed=0):
    """Known values for every supported kind of channel: {(data_path, index): values (F,)}."""
    rng = np.random.default_rng(seed)
    n = FRAMES.size
    out = {}
    for i in range(3):
        out[("location", i)] = rng.uniform(-2.0, 2.0, n)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    for i in range(4):
        out[("rotation_quaternion", i)] = quat[:, i]
    for bone_name in BONES:
        base = f'pose.bones["{bone_name}"]'
        for i in range(3):
            out[(f"{base}.location", i)] = rng.uniform(-1.0, 1.0, n)
        quat = rng.normal(size=(n, 4))
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        for i in range(4):
            out[(f"{base}.rotation_quaternion", i)] = quat[:, i]
    out[('["contact_L1"]', 0)] = (rng.uniform(size=n) > 0.5).astype(float)
    out[('pose.bones["B"].location', 2)] = np.full(n, 0.3)  # held still, like a hinge's other axes
    return out


CONSTANT = {('pose.bones["B"].location', 2)}


def _as_list(channels):
    return [(path, index, values) for (path, index), values in channels.items()]


def _sample(obj):
    """The current evaluated value of every channel in ``_channels``, as {(data_path, index): float}."""
    out = {}
    for (path, index) in _channels():
        value = obj.path_resolve(path)
        out[(path, index)] = float(value[index]) if hasattr(value, "__len__") else float(value)
    return out


def _assert_evaluates(obj, channels, frames=FRAMES):
    scene = bpy.context.scene
    for k in (0, 1, 17, 48, 49):
        scene.frame_set(int(frames[k]))
        got = _sample(obj)
        for key, values in channels.items():
            assert_allclose(got[key], values[k], atol=ATOL, err_msg=f"{key} at frame {frames[k]}")


def _owned_actions():
    return [action for action in bpy.data.actions if keys.is_owned(action)]


def test_bake_evaluates_to_written_values(clean_scene):
    obj = _make_rig()
    channels = _channels()
    action = keys.write_bake(obj, _as_list(channels), FRAMES)

    assert obj.animation_data.action == action
    assert keys.is_owned(action)
    assert action[keys.OWNER_KEY] == obj.name
    assert action.name == f"{obj.name}_ArachnidBake"
    if hasattr(obj.animation_data, "action_slot"):
        assert obj.animation_data.action_slot is not None
        assert obj.animation_data.action_slot.target_id_type == 'OBJECT'
    _assert_evaluates(obj, channels)

    scene = clean_scene
    for k in range(FRAMES.size):
        scene.frame_set(int(FRAMES[k]))
        got = _sample(obj)
        for key, values in channels.items():
            assert_allclose(got[key], values[k], atol=ATOL, err_msg=f"{key} at frame {FRAMES[k]}")


def test_values_between_keys_are_linear(clean_scene):
    obj = _make_rig()
    channels = _channels()
    keys.write_bake(obj, _as_list(channels), FRAMES)
    for k in (0, 10, 30, 48):
        for t in (0.25, 0.5):
            clean_scene.frame_set(int(FRAMES[k]), subframe=t)
            got = _sample(obj)
            for key, values in channels.items():
                expected = (1.0 - t) * values[k] + t * values[k + 1]
                assert_allclose(got[key], expected, atol=ATOL, err_msg=f"{key} at frame {FRAMES[k] + t}")


def test_fcurves_grouped_and_linear(clean_scene):
    obj = _make_rig()
    action = keys.write_bake(obj, _as_list(_channels()), FRAMES)
    if hasattr(action, "layers"):
        from bpy_extras import anim_utils

        fcurves = anim_utils.action_get_channelbag_for_slot(action, obj.animation_data.action_slot).fcurves
    else:
        fcurves = action.fcurves
    groups = {(fc.data_path, fc.array_index): fc.group.name for fc in fcurves}
    assert groups[('pose.bones["A"].location', 0)] == "A"
    assert groups[('pose.bones["B"].rotation_quaternion', 3)] == "B"
    assert groups[("location", 2)] == "Object"
    assert groups[('["contact_L1"]', 0)] == "Arachnid"
    for fc in fcurves:
        # A channel held still is one key (it evaluates the same on every frame, tested above).
        expected = 1 if (fc.data_path, fc.array_index) in CONSTANT else FRAMES.size
        assert len(fc.keyframe_points) == expected
        assert {kp.interpolation for kp in fc.keyframe_points} == {'LINEAR'}


def test_survives_save_and_reload(clean_scene, tmp_path):
    obj = _make_rig()
    channels = _channels()
    keys.write_bake(obj, _as_list(channels), FRAMES)
    path = tmp_path / "bake.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "Rig" not in bpy.data.objects

    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = bpy.data.objects["Rig"]
    assert keys.is_owned(obj.animation_data.action)
    _assert_evaluates(obj, channels)


def test_rebake_replaces_owned_action(clean_scene):
    obj = _make_rig()
    first = keys.write_bake(obj, _as_list(_channels(seed=1)), FRAMES)
    first_name = first.name
    channels = _channels(seed=2)
    second = keys.write_bake(obj, _as_list(channels), FRAMES)

    assert first_name not in {a.name for a in bpy.data.actions} - {second.name}
    assert _owned_actions() == [second]
    assert len(bpy.data.actions) == 1
    assert second.name == f"{obj.name}_ArachnidBake"
    assert obj.animation_data.action == second
    _assert_evaluates(obj, channels)


def test_user_action_is_never_touched(clean_scene):
    obj = _make_rig()
    obj.keyframe_insert("location", frame=1)
    obj.location = (5.0, 6.0, 7.0)
    obj.keyframe_insert("location", frame=10)
    user_action = obj.animation_data.action
    user_name = user_action.name

    message = keys.bake_conflict(obj)
    assert message and user_name in message
    with pytest.raises(ValueError, match=user_name):
        keys.write_bake(obj, _as_list(_channels()), FRAMES)
    assert keys.clear_bake(obj) is False

    assert obj.animation_data.action == user_action
    assert list(bpy.data.actions) == [user_action]
    assert user_action.name == user_name
    assert not keys.is_owned(user_action)
    clean_scene.frame_set(10)
    assert_allclose(tuple(obj.location), (5.0, 6.0, 7.0), atol=ATOL)


def test_clear_bake_removes_only_ours(clean_scene):
    obj = _make_rig()
    other = bpy.data.objects.new("Other", None)
    clean_scene.collection.objects.link(other)
    other.keyframe_insert("location", frame=1)
    user_action = other.animation_data.action

    assert keys.bake_conflict(obj) is None
    keys.write_bake(obj, _as_list(_channels()), FRAMES)
    assert keys.clear_bake(obj) is True
    assert obj.animation_data is None
    assert _owned_actions() == []
    assert list(bpy.data.actions) == [user_action]
    assert other.animation_data.action == user_action
    assert keys.clear_bake(obj) is False


def test_clear_bake_keeps_drivers(clean_scene):
    obj = _make_rig()
    keys.write_bake(obj, _as_list(_channels()), FRAMES)
    obj.driver_add("scale", 0)
    assert keys.clear_bake(obj) is True
    assert obj.animation_data is not None
    assert obj.animation_data.action is None
    assert len(obj.animation_data.drivers) == 1


def test_bad_inputs_change_nothing(clean_scene):
    obj = _make_rig()
    good = _as_list(_channels())
    with pytest.raises(ValueError, match="shape"):
        keys.write_bake(obj, [("location", 0, np.zeros(3))], FRAMES)
    with pytest.raises(ValueError, match="data path"):
        keys.write_bake(obj, [('["missing"]', 0, np.zeros(FRAMES.size))], FRAMES)
    with pytest.raises(ValueError, match="index"):
        keys.write_bake(obj, [("location", 3, np.zeros(FRAMES.size))], FRAMES)
    with pytest.raises(ValueError, match="increasing"):
        keys.write_bake(obj, good, FRAMES[::-1])
    assert len(bpy.data.actions) == 0
    assert obj.animation_data is None


SCRIPT_42 = textwrap.dedent('''
    import importlib.util, sys
    import bpy
    import numpy as np

    spec = importlib.util.spec_from_file_location("keys", sys.argv[-1])
    keys = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(keys)

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    arm = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", arm)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    arm.edit_bones.new("A").tail = (0.0, 1.0, 0.0)
    bpy.ops.object.mode_set(mode="OBJECT")
    obj["contact_L1"] = 0.0

    frames = np.arange(1.0, 11.0)
    loc = frames * 0.5
    contact = (frames % 2).astype(float)
    quat_w = np.linspace(1.0, 0.5, 10)
    channels = [("location", 0, loc), ('pose.bones["A"].location', 1, -loc),
                ('pose.bones["A"].rotation_quaternion', 0, quat_w), ('["contact_L1"]', 0, contact)]
    assert keys.bake_conflict(obj) is None
    first = keys.write_bake(obj, channels, frames)
    action = keys.write_bake(obj, channels, frames)
    assert [a for a in bpy.data.actions if keys.is_owned(a)] == [action], list(bpy.data.actions)
    assert action.name == "Rig_ArachnidBake" and obj.animation_data.action == action

    def check(frame, subframe, k0, t):
        scene.frame_set(frame, subframe=subframe)
        lerp = lambda v: (1 - t) * v[k0] + t * v[min(k0 + 1, 9)]
        pb = obj.pose.bones["A"]
        for got, want in ((obj.location.x, lerp(loc)), (pb.location.y, -lerp(loc)),
                          (pb.rotation_quaternion.w, lerp(quat_w)), (obj["contact_L1"], lerp(contact))):
            assert abs(got - want) < 1e-5, (frame, subframe, got, want)

    for frame in (1, 4, 10):
        check(frame, 0.0, frame - 1, 0.0)
    check(3, 0.5, 2, 0.5)

    path = sys.argv[-2]
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene, obj = bpy.context.scene, bpy.data.objects["Rig"]
    check(7, 0.0, 6, 0.0)

    obj.animation_data.action = None
    user = bpy.data.actions.new("UserAction")
    obj.animation_data.action = user
    assert keys.bake_conflict(obj)
    try:
        keys.write_bake(obj, channels, frames)
        raise AssertionError("write_bake overwrote a user action")
    except ValueError:
        pass
    assert keys.clear_bake(obj) is False and obj.animation_data.action == user
    obj.animation_data.action = bpy.data.actions["Rig_ArachnidBake"]
    assert keys.clear_bake(obj) is True and obj.animation_data is None
    assert [a.name for a in bpy.data.actions] == ["UserAction"], list(bpy.data.actions)
    print("KEYS_42_OK", bpy.app.version_string)
''')


@pytest.mark.skipif(not VENV42_PYTHON.exists(), reason="no Blender 4.2 environment at .venv42")
def test_same_module_on_blender_42(tmp_path):
    script = tmp_path / "keys42.py"
    script.write_text(SCRIPT_42)
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="arachnid-user42-"))
    result = subprocess.run([str(VENV42_PYTHON), str(script), str(tmp_path / "bake42.blend"), str(KEYS_PATH)],
                            capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "KEYS_42_OK 4.2" in result.stdout, result.stdout + result.stderr
