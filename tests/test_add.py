# SPDX-License-Identifier: GPL-3.0-or-later
"""Adding a spider: the body mesh from ``sim.body_mesh`` and the ``arachnid.spider_add`` operator.

The operator tests register the settings and the operator directly (the lead switches them to the installed
add-on once the whole extension registers); if an installed add-on already provides the operator, that is used.
"""

import math
import re

import bpy
import numpy as np
import pytest
from numpy.testing import assert_allclose

from arachnid_addon.sim.body_mesh import MATERIAL_EYES, build_body_mesh
from arachnid_addon.sim.skeleton import SPECIES, SPIDER_LEGS, build_skeleton

ATOL = 1e-5  # bone matrices are stored as float32


# --- the body mesh (pure numpy) ---------------------------------------------------------------------------


def _loop_total(mesh):
    """(F,) int: corners per face of a BodyMesh."""
    return np.diff(np.append(mesh.loop_start, len(mesh.loops)))


def _faces(mesh):
    ends = np.append(mesh.loop_start[1:], len(mesh.loops))
    return [tuple(mesh.loops[a:b].tolist()) for a, b in zip(mesh.loop_start, ends, strict=True)]


def _bone_vertices(mesh, bone):
    return np.flatnonzero(mesh.vertex_bone == mesh.bone_names.index(bone))


def _directed_edges(mesh):
    """(L, 2) every face edge as (from, to) in the face's corner order."""
    nxt = np.arange(1, len(mesh.loops) + 1)
    ends = np.append(mesh.loop_start[1:], len(mesh.loops))
    nxt[ends - 1] = mesh.loop_start  # the last corner of each face wraps to its first
    return np.stack([mesh.loops, mesh.loops[nxt]], -1)


def _components(n_verts, edges):
    """(V,) label of each vertex's connected component."""
    label = np.arange(n_verts)
    while True:
        low = np.minimum(label[edges[:, 0]], label[edges[:, 1]])
        new = label.copy()
        np.minimum.at(new, edges[:, 0], low)
        np.minimum.at(new, edges[:, 1], low)
        new = new[new]
        if np.array_equal(new, label):
            return label
        label = new


def _face_volumes(mesh):
    """(F,) signed volume of the cone from the origin to each face (fan triangulated)."""
    v = mesh.vertices
    first = v[mesh.loops[mesh.loop_start]]
    out = np.zeros(len(mesh.loop_start))
    for k in range(1, _loop_total(mesh).max() - 1):
        has = _loop_total(mesh) > k + 1
        b = v[mesh.loops[mesh.loop_start[has] + k]]
        c = v[mesh.loops[mesh.loop_start[has] + k + 1]]
        out[has] += np.einsum("ij,ij->i", first[has], np.cross(b, c)) / 6.0
    return out


@pytest.fixture(scope="module", params=[("huntsman", 0.25), ("wolf", 0.05), ("huntsman", 1.7), ("harvestman", 0.3),
                                        ("ant", 0.2)])
def skeleton_and_mesh(request):
    species, span = request.param
    skeleton = build_skeleton(span, species)
    return skeleton, build_body_mesh(skeleton)


def test_mesh_layout(skeleton_and_mesh):
    skeleton, mesh = skeleton_and_mesh
    n_verts, n_faces = len(mesh.vertices), len(mesh.loop_start)
    assert mesh.vertices.shape == (n_verts, 3) and 1000 < n_verts < 20000
    assert mesh.vertex_bone.shape == mesh.shade.shape == (n_verts,)
    assert mesh.face_material.shape == (n_faces,)
    assert set(np.unique(_loop_total(mesh))) <= {3, 4}
    assert _loop_total(mesh).sum() == len(mesh.loops)
    assert mesh.loops.min() >= 0 and mesh.loops.max() == n_verts - 1
    assert mesh.bone_names == tuple(b.name for b in skeleton.bones)
    assert mesh.vertex_bone.min() >= 0 and mesh.vertex_bone.max() < len(skeleton.bones)
    assert set(np.unique(mesh.face_material)) == {0, MATERIAL_EYES}
    assert np.all((mesh.shade >= 0) & (mesh.shade <= 1))
    assert len(_faces(mesh)) == n_faces and _faces(mesh)[0] == tuple(mesh.loops[: _loop_total(mesh)[0]])
    owners = {mesh.bone_names[i] for i in np.unique(mesh.vertex_bone)}
    expected = {"thorax", "abdomen", "chelicera.L", "chelicera.R", "palp.L", "palp.R", "palp_tip.L", "palp_tip.R"}
    expected |= {f"{leg}.{seg}" for leg in skeleton.legs.names for seg in skeleton.segment_names}
    if skeleton.species.head_length > 0:  # an insect's head is a shell of its own
        expected.add("head")
    assert owners == expected


def test_mesh_closed_and_outward(skeleton_and_mesh):
    """Every shell is closed and consistently oriented, with its normals pointing outward."""
    skeleton, mesh = skeleton_and_mesh
    edges = _directed_edges(mesh)
    keys = edges[:, 0] * len(mesh.vertices) + edges[:, 1]
    reverse = edges[:, 1] * len(mesh.vertices) + edges[:, 0]
    assert len(np.unique(keys)) == len(keys), "an edge is used twice in the same direction"
    assert np.isin(reverse, keys).all(), "an edge has no opposite half: the surface is open"

    label = _components(len(mesh.vertices), edges)
    face_label = label[mesh.loops[mesh.loop_start]]
    volume = np.bincount(face_label, weights=_face_volumes(mesh), minlength=len(mesh.vertices))
    shells = np.unique(label)
    assert (volume[shells] > 0).all(), "a shell faces inward"
    # Each shell belongs to one bone; a spider's eyes are eight shells, an insect's two compound eyes.
    for shell in shells:
        assert len(np.unique(mesh.vertex_bone[label == shell])) == 1
    eyes = 2 if skeleton.species.head_length > 0 else 8
    assert len(np.unique(face_label[mesh.face_material == MATERIAL_EYES])) == eyes


def test_mesh_follows_the_skeleton(skeleton_and_mesh):
    skeleton, mesh = skeleton_and_mesh
    S = skeleton.span
    bones = {b.name: b for b in skeleton.bones}
    for leg in skeleton.legs.names:
        for seg in skeleton.segment_names:
            bone = bones[f"{leg}.{seg}"]
            pts = mesh.vertices[_bone_vertices(mesh, bone.name)]
            axis = (bone.tail - bone.head) / np.linalg.norm(bone.tail - bone.head)
            along = (pts - bone.head) @ axis
            radial = np.linalg.norm(pts - bone.head - along[:, None] * axis, axis=1)
            length = np.linalg.norm(bone.tail - bone.head)
            assert along.min() < 0.05 * length and along.max() > 0.95 * length  # head to tail
            assert radial.max() < 0.03 * S  # a slim tube around the bone (spines included)
        tip = mesh.vertices[_bone_vertices(mesh, f"{leg}.tarsus")]
        assert tip[:, 2].min() > -0.005 * S  # the feet stand on the ground, barely touching it
    # The body shells match the skeleton's semi-axes.
    body = mesh.vertices[_bone_vertices(mesh, "thorax")]
    assert_allclose(body[:, 1].max(), skeleton.cephalothorax[0], rtol=0.05)
    abdomen = mesh.vertices[_bone_vertices(mesh, "abdomen")]
    assert_allclose(abdomen[:, 1].min(), bones["abdomen"].tail[1], atol=1e-9)
    assert abdomen[:, 2].min() > 0.2 * skeleton.body_height  # off the ground


def test_mesh_scales_with_span():
    small, large = build_body_mesh(build_skeleton(0.1)), build_body_mesh(build_skeleton(0.3))
    assert_allclose(large.vertices, 3.0 * small.vertices, atol=1e-6 * 0.3)
    np.testing.assert_array_equal(small.loops, large.loops)


# --- the operator -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def registered():
    """The settings and the add operator, registered directly unless an installed add-on already has them."""
    if hasattr(bpy.types, "ARACHNID_OT_spider_add"):
        yield None
        return
    from arachnid_addon import properties
    from arachnid_addon.operators import add

    properties.register()
    add.register()
    yield add
    add.unregister()
    properties.unregister()


@pytest.fixture()
def scene(registered, clean_scene):
    return clean_scene


def _objects(kind):
    return [o for o in bpy.data.objects if o.type == kind]


def _expected_frame(spec):
    y = (spec.tail - spec.head) / np.linalg.norm(spec.tail - spec.head)
    z = spec.z_axis - np.dot(spec.z_axis, y) * y
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], -1)


def _evaluated_coords(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).data
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def test_add_creates_rig_and_body(scene):
    scene.cursor.location = (0.5, -1.25, 2.0)
    assert bpy.ops.arachnid.spider_add() == {"FINISHED"}
    rigs, meshes = _objects("ARMATURE"), _objects("MESH")
    assert len(rigs) == 1 and len(meshes) == 1
    rig, body = rigs[0], meshes[0]
    assert rig.name == rig.data.name == "Spider"
    assert body.name == body.data.name == "Spider Body"
    assert bpy.context.view_layer.objects.active == rig
    assert rig.select_get() and not body.select_get()
    assert bpy.context.mode == "OBJECT"
    assert_allclose(rig.location, (0.5, -1.25, 2.0))
    assert rig.name in scene.collection.objects  # the active collection of an empty scene

    assert body.parent == rig
    assert_allclose(np.array(body.matrix_local), np.eye(4), atol=1e-12)
    assert_allclose(np.array(body.matrix_world), np.array(rig.matrix_world), atol=1e-12)
    modifiers = [m for m in body.modifiers if m.type == "ARMATURE"]
    assert len(modifiers) == 1 and modifiers[0].object == rig

    settings = rig.arachnid
    assert settings.is_spider and settings.species == "huntsman"
    assert settings.span == pytest.approx(0.25)
    assert re.fullmatch(r"[0-9a-f]{32}", settings.rig_uid)

    assert [m.name for m in body.data.materials] == ["Arachnid Spider", "Arachnid Eyes"]
    assert all(m.get("arachnid_material") for m in body.data.materials)
    assert all(p.use_smooth for p in body.data.polygons)


def test_bones_follow_the_interface_and_the_skeleton(scene):
    bpy.ops.arachnid.spider_add(span=0.4)
    rig = _objects("ARMATURE")[0]
    bones = rig.data.bones
    names = set(bones.keys())
    assert {"thorax", "abdomen"} <= names
    for leg in SPIDER_LEGS.names:
        chain = [b for b in bones if b.name.startswith(f"{leg}.")]
        assert len(chain) == 5
        last = [b for b in chain if not any(c.name.startswith(f"{leg}.") for c in b.children)]
        assert [b.name for b in last] == [f"{leg}.tarsus"]
    # Hinges (one axis) are posed in Euler angles, the root and the 3-DOF coxae in quaternions.
    modes = {pb.name: pb.rotation_mode for pb in rig.pose.bones}
    assert modes["L2.tibia"] == "XYZ" and modes["palp.L"] == "ZYX" and modes["abdomen"] == "XYZ"
    assert modes["root"] == modes["L2.coxa"] == "QUATERNION" and modes["thorax"] == "QUATERNION"

    skeleton = build_skeleton(0.4, "huntsman")
    assert len(bones) == len(skeleton.bones)
    for spec in skeleton.bones:
        bone = bones[spec.name]
        assert (bone.parent.name if bone.parent else None) == spec.parent
        assert_allclose(bone.head_local, spec.head, atol=ATOL)
        assert_allclose(bone.tail_local, spec.tail, atol=ATOL)
        assert_allclose(np.array(bone.matrix_local.to_3x3()), _expected_frame(spec), atol=ATOL,
                        err_msg=spec.name)
        if bone.parent is not None:
            joined = np.linalg.norm(spec.head - bones[spec.parent].tail_local) < 1e-6
            assert bone.use_connect == joined, spec.name
    assert bones["L1.femur"].use_connect and not bones["L1.coxa"].use_connect

    thorax = np.array(bones["thorax"].matrix_local.to_3x3())
    assert_allclose(thorax[:, 1], (0, 1, 0), atol=ATOL)  # +Y forward
    assert_allclose(thorax[:, 2], (0, 0, 1), atol=ATOL)  # +Z up
    assert_allclose(bones["abdomen"].tail_local[1], skeleton.bones[2].tail[1], atol=ATOL)


def test_every_vertex_has_one_bone(scene):
    bpy.ops.arachnid.spider_add()
    body = _objects("MESH")[0]
    bone_names = set(_objects("ARMATURE")[0].data.bones.keys())
    assert {g.name for g in body.vertex_groups} <= bone_names
    group_names = [g.name for g in body.vertex_groups]
    expected = build_body_mesh(build_skeleton(0.25, "huntsman"))
    for vertex, bone in zip(body.data.vertices, expected.vertex_bone, strict=True):
        assert len(vertex.groups) == 1
        assert vertex.groups[0].weight == 1.0
        assert group_names[vertex.groups[0].group] == expected.bone_names[bone]
    co = np.empty(len(body.data.vertices) * 3)
    body.data.vertices.foreach_get("co", co)
    assert_allclose(co.reshape(-1, 3), expected.vertices, atol=1e-6)
    assert "arachnid_shade" in body.data.attributes


def test_mesh_deforms_with_the_rig(scene):
    bpy.ops.arachnid.spider_add()
    rig, body = _objects("ARMATURE")[0], _objects("MESH")[0]
    rest = _evaluated_coords(body)
    assert_allclose(rest, np.array([v.co for v in body.data.vertices]), atol=1e-7)

    rig.pose.bones["L2.femur"].rotation_euler = (math.radians(30), 0.0, 0.0)
    rig.pose.bones["abdomen"].rotation_euler = (0.0, 0.0, math.radians(-15))
    bpy.context.view_layer.update()
    posed = _evaluated_coords(body)

    groups = np.array([v.groups[0].group for v in body.data.vertices])
    names = np.array([body.vertex_groups[i].name for i in groups])
    moving = {"L2.femur", "L2.patella", "L2.tibia", "L2.tarsus", "abdomen"}
    moved = np.linalg.norm(posed - rest, axis=1) > 1e-6
    in_moving = np.isin(names, list(moving))
    assert not moved[~in_moving].any()
    assert moved[in_moving].mean() > 0.99  # all but the few vertices on a rotation axis
    # Each vertex moves rigidly with its bone: pose matrix times inverse rest matrix.
    for name in set(names):
        deform = np.array(rig.pose.bones[name].matrix @ rig.data.bones[name].matrix_local.inverted())
        idx = names == name
        expected = rest[idx] @ deform[:3, :3].T + deform[:3, 3]
        assert_allclose(posed[idx], expected, atol=1e-6, err_msg=name)


def test_two_spiders_are_independent(scene):
    bpy.ops.arachnid.spider_add()
    scene.cursor.location = (1.0, 0.0, 0.0)
    bpy.ops.arachnid.spider_add(span=0.5, species="wolf")
    rigs, meshes = _objects("ARMATURE"), _objects("MESH")
    assert len(rigs) == 2 and len(meshes) == 2
    first, second = bpy.data.objects["Spider"], bpy.data.objects["Spider.001"]
    assert bpy.context.view_layer.objects.active == second
    assert second.select_get() and not first.select_get()
    assert first.arachnid.rig_uid != second.arachnid.rig_uid
    assert first.data != second.data
    assert second.arachnid.species == "wolf" and second.arachnid.span == pytest.approx(0.5)
    assert first.children[0].modifiers["Armature"].object == first
    assert second.children[0].modifiers["Armature"].object == second
    assert first.children[0].data != second.children[0].data
    # The add-on's materials are shared, not duplicated.
    assert sorted(m.name for m in bpy.data.materials) == ["Arachnid Eyes", "Arachnid Spider"]
    skeleton = build_skeleton(0.5, SPECIES["wolf"])
    assert_allclose(second.data.bones["R4.tarsus"].tail_local, skeleton.bones[-1].tail, atol=ATOL)


def test_user_material_with_the_same_name_is_left_alone(scene):
    mine = bpy.data.materials.new("Arachnid Spider")
    mine.diffuse_color = (0.0, 1.0, 0.0, 1.0)
    bpy.ops.arachnid.spider_add()
    body = _objects("MESH")[0]
    used = body.data.materials[0]
    assert used != mine and used.get("arachnid_material") == "spider"
    assert tuple(mine.diffuse_color) == (0.0, 1.0, 0.0, 1.0) and "arachnid_material" not in mine


def test_add_from_edit_mode_switches_to_object_mode(scene):
    bpy.ops.mesh.primitive_cube_add()
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.context.mode == "EDIT_MESH"
    assert bpy.ops.arachnid.spider_add() == {"FINISHED"}
    assert bpy.context.mode == "OBJECT"
    assert bpy.context.view_layer.objects.active.name == "Spider"
    assert not bpy.data.objects["Cube"].select_get()


def test_operator_is_undoable_and_in_the_add_menu(registered, scene):
    op = bpy.types.ARACHNID_OT_spider_add
    assert {"REGISTER", "UNDO"} <= set(op.bl_options)
    assert op.__doc__.strip() and "\n" not in op.__doc__.strip()
    if registered is not None:
        assert registered.menu_func in bpy.types.VIEW3D_MT_add._dyn_ui_initialize()


def test_undo_removes_the_spider(scene):
    bpy.ops.ed.undo_push(message="before spider")
    bpy.ops.arachnid.spider_add()
    if not bpy.ops.ed.undo.poll():
        pytest.skip("bpy runs in background mode, which keeps no undo stack (ed.undo never polls)")
    bpy.ops.ed.undo()
    assert not _objects("ARMATURE") and not _objects("MESH")


def test_the_rig_lists_its_legs_and_body_bone_for_scripts(scene):
    """``rig.arachnid.legs`` (INTERFACE): one item per leg, left front to back then right, with the first and
    last bone of its chain (the last bone's tail is the foot tip); ``body_bone`` is the body's bone."""
    assert bpy.ops.arachnid.spider_add(span=0.3) == {"FINISHED"}
    rig = bpy.context.active_object
    s = rig.arachnid
    assert [leg.name for leg in s.legs] == ["L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4"]
    assert s.body_bone == "thorax" and s.body_bone in rig.data.bones
    skel = build_skeleton(0.3, "huntsman")
    for k, leg in enumerate(s.legs):
        assert rig.data.bones[leg.root_bone].parent.name == s.body_bone
        tip = np.array(rig.data.bones[leg.tip_bone].tail_local)
        np.testing.assert_allclose(tip, skel.neutral_feet[k], atol=1e-4)  # the rest pose is solved to 2e-4 S
