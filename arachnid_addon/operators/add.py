# SPDX-License-Identifier: GPL-3.0-or-later
"""Add a spider: an armature built from :func:`~..sim.skeleton.build_skeleton` with a rigid body mesh child.

The geometry comes from ``sim`` (the skeleton's bones and :func:`~..sim.body_mesh.build_body_mesh`);
this module only copies it into Blender data.
"""

from __future__ import annotations

import uuid

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty

from ..properties import SPECIES_ITEMS
from ..sim.body_mesh import BodyMesh, build_body_mesh
from ..sim.pose import rig_bones
from ..sim.skeleton import Skeleton, build_skeleton

MATERIAL_OWNER_KEY = "arachnid_material"
"""Custom property on materials the add-on created; its value is the material's role."""
SHADE_ATTRIBUTE = "arachnid_shade"
"""Per-vertex float attribute of the body mesh: cuticle darkness in [0, 1], read by the spider material."""
REST_ATTRIBUTE = "arachnid_rest"
"""Per-vertex vector attribute: the rest position in units of span, so procedural speckles stick to the cuticle."""
CONNECT_TOLERANCE = 1e-6
"""A child bone is connected to its parent when its head is this close to the parent's tail, in units of span."""


class ARACHNID_OT_spider_add(bpy.types.Operator):
    """Add a spider rig with a skinned body mesh at the 3D cursor"""

    bl_idname = "arachnid.spider_add"
    bl_label = "Add Spider"
    bl_options = {'REGISTER', 'UNDO'}

    span: FloatProperty(name="Leg Span", default=0.25, min=1e-3, soft_min=0.02, soft_max=2.0, subtype='DISTANCE',
                        unit='LENGTH', description="Tip-to-tip leg span of the standing spider")
    species: EnumProperty(name="Species", items=SPECIES_ITEMS, default="huntsman",
                          description="Body proportions of the spider")

    def execute(self, context):
        if context.mode != 'OBJECT':
            if not bpy.ops.object.mode_set.poll():
                self.report({'ERROR'}, "Add Spider works in Object Mode; leave the current mode first")
                return {'CANCELLED'}
            bpy.ops.object.mode_set(mode='OBJECT')
        skeleton = build_skeleton(self.span, self.species)
        collection = context.collection
        for obj in list(context.view_layer.objects.selected):
            obj.select_set(False)

        rig = _add_armature(context, collection, skeleton)
        rig.location = context.scene.cursor.location
        settings = rig.arachnid
        settings.is_spider = True
        settings.species = self.species
        settings.span = self.span
        settings.rig_uid = uuid.uuid4().hex
        settings.body_bone = "thorax"
        first, last = skeleton.segment_names[0], skeleton.segment_names[-1]
        for name in skeleton.legs.names:
            leg = settings.legs.add()
            leg.name, leg.root_bone, leg.tip_bone = name, f"{name}.{first}", f"{name}.{last}"

        body = _add_body(collection, rig, build_body_mesh(skeleton), skeleton.span)
        if rig.name in context.view_layer.objects:  # not when the active collection is excluded
            body.select_set(False)
            rig.select_set(True)
            context.view_layer.objects.active = rig
        return {'FINISHED'}


def _add_armature(context, collection: bpy.types.Collection, skeleton: Skeleton) -> bpy.types.Object:
    """A new armature object "Spider" whose rest bones are ``skeleton.bones``; left active, in Object Mode."""
    arm = bpy.data.armatures.new("Spider")
    arm.display_type = 'STICK'
    rig = bpy.data.objects.new("Spider", arm)
    # Edit Mode needs the rig visible in the view layer, which the scene's own collection always is; the
    # active collection may be hidden or excluded, so the rig moves there once its bones are made.
    scene_collection = context.scene.collection
    scene_collection.objects.link(rig)
    context.view_layer.objects.active = rig
    rig.select_set(True)

    bpy.ops.object.mode_set(mode='EDIT')
    tails = {}
    tolerance = CONNECT_TOLERANCE * skeleton.span
    for spec in skeleton.bones:
        bone = arm.edit_bones.new(spec.name)
        bone.head = spec.head.tolist()
        bone.tail = spec.tail.tolist()
        bone.align_roll(spec.z_axis.tolist())
        if spec.parent is not None:
            bone.parent = arm.edit_bones[spec.parent]
            bone.use_connect = bool(np.linalg.norm(spec.head - tails[spec.parent]) <= tolerance)
        tails[spec.name] = spec.tail
    bpy.ops.object.mode_set(mode='OBJECT')
    if collection != scene_collection:
        collection.objects.link(rig)
        scene_collection.objects.unlink(rig)

    modes = rig_bones(skeleton.legs, skeleton.segment_names).rotation_modes
    for pose_bone in rig.pose.bones:
        pose_bone.rotation_mode = modes.get(pose_bone.name, 'QUATERNION')
    return rig


def _add_body(collection: bpy.types.Collection, rig: bpy.types.Object, body: BodyMesh,
              span: float) -> bpy.types.Object:
    """The body mesh object "Spider Body": skinned to ``rig`` by vertex groups and an Armature modifier."""
    mesh = bpy.data.meshes.new("Spider Body")
    mesh.vertices.add(len(body.vertices))
    mesh.vertices.foreach_set("co", body.vertices.astype(np.float32).ravel())
    mesh.loops.add(len(body.loops))
    mesh.loops.foreach_set("vertex_index", body.loops.astype(np.int32))
    mesh.polygons.add(len(body.loop_start))
    mesh.polygons.foreach_set("loop_start", body.loop_start.astype(np.int32))
    mesh.polygons.foreach_set("material_index", body.face_material.astype(np.int32))
    mesh.update(calc_edges=True)
    mesh.shade_smooth()
    shade = mesh.attributes.new(SHADE_ATTRIBUTE, 'FLOAT', 'POINT')
    shade.data.foreach_set("value", body.shade.astype(np.float32))
    rest = mesh.attributes.new(REST_ATTRIBUTE, 'FLOAT_VECTOR', 'POINT')
    rest.data.foreach_set("vector", (body.vertices / span).astype(np.float32).ravel())
    mesh.materials.append(_spider_material())  # slot MATERIAL_BODY
    mesh.materials.append(_eye_material())  # slot MATERIAL_EYES

    obj = bpy.data.objects.new("Spider Body", mesh)
    collection.objects.link(obj)
    obj.parent = rig
    obj.matrix_parent_inverse.identity()
    for index in np.unique(body.vertex_bone):
        group = obj.vertex_groups.new(name=body.bone_names[index])
        group.add(np.flatnonzero(body.vertex_bone == index).tolist(), 1.0, 'REPLACE')
    modifier = obj.modifiers.new("Armature", 'ARMATURE')
    modifier.object = rig
    modifier.use_vertex_groups = True
    modifier.use_bone_envelopes = False
    return obj


def _owned_material(name: str, role: str) -> tuple[bpy.types.Material, bool]:
    """The add-on's material for ``role`` (reused if it exists), and whether it was just created."""
    candidates = [bpy.data.materials.get(name), *bpy.data.materials]
    for mat in candidates:
        if mat is not None and mat.library is None and mat.get(MATERIAL_OWNER_KEY) == role:
            return mat, False
    mat = bpy.data.materials.new(name)
    mat[MATERIAL_OWNER_KEY] = role
    if mat.node_tree is None:  # Blender < 5.0 makes node trees on request; 5.0 always has one
        mat.use_nodes = True
    return mat, True


def _set_inputs(node: bpy.types.Node, values: dict) -> None:
    """Set the inputs of ``node`` that this Blender has (Principled BSDF input names vary by version)."""
    for key, value in values.items():
        if key in node.inputs:
            node.inputs[key].default_value = value


def _principled(mat: bpy.types.Material) -> bpy.types.Node:
    nodes = mat.node_tree.nodes
    for node in list(nodes):
        nodes.remove(node)
    output = nodes.new("ShaderNodeOutputMaterial")
    output.location = (300, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    mat.node_tree.links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])
    return bsdf


def _attribute(nodes, name: str, location: tuple[float, float]) -> bpy.types.Node:
    node = nodes.new("ShaderNodeAttribute")
    node.attribute_type = 'GEOMETRY'
    node.attribute_name = name
    node.location = location
    return node


def _spider_material() -> bpy.types.Material:
    """Dark brown, slightly hairy cuticle whose colour follows the mesh's shade attribute."""
    mat, created = _owned_material("Arachnid Spider", "spider")
    if not created:
        return mat
    mat.diffuse_color = (0.08, 0.045, 0.025, 1.0)
    mat.roughness = 0.45
    bsdf = _principled(mat)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    # Darkness = painted shade + fine speckles (noise on the rest position), through a brown colour ramp.
    shade = _attribute(nodes, SHADE_ATTRIBUTE, (-900, 100))
    rest = _attribute(nodes, REST_ATTRIBUTE, (-1100, -200))
    speckle = nodes.new("ShaderNodeTexNoise")
    speckle.location = (-900, -150)
    _set_inputs(speckle, {"Scale": 140.0, "Detail": 3.0, "Roughness": 0.6})
    links.new(rest.outputs["Vector"], speckle.inputs["Vector"])
    mix = nodes.new("ShaderNodeMath")
    mix.operation = 'MULTIPLY_ADD'
    mix.location = (-650, 0)
    mix.inputs[1].default_value = 0.7
    links.new(speckle.outputs["Fac"], mix.inputs[0])
    links.new(shade.outputs["Fac"], mix.inputs[2])
    centre = nodes.new("ShaderNodeMath")
    centre.operation = 'SUBTRACT'
    centre.use_clamp = True
    centre.location = (-450, 0)
    centre.inputs[1].default_value = 0.35
    links.new(mix.outputs["Value"], centre.inputs[0])
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.location = (-250, 0)
    stops = ramp.color_ramp.elements
    stops[0].position, stops[0].color = 0.0, (0.32, 0.2, 0.1, 1.0)
    stops[1].position, stops[1].color = 1.0, (0.01, 0.007, 0.005, 1.0)
    for position, colour in ((0.35, (0.12, 0.07, 0.035, 1.0)), (0.7, (0.035, 0.021, 0.012, 1.0))):
        stops.new(position).color = colour
    links.new(centre.outputs["Value"], ramp.inputs["Fac"])
    links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    # A fine bump for the hairy, matt cuticle.
    hair = nodes.new("ShaderNodeTexNoise")
    hair.location = (-650, -350)
    _set_inputs(hair, {"Scale": 900.0, "Detail": 2.0})
    links.new(rest.outputs["Vector"], hair.inputs["Vector"])
    bump = nodes.new("ShaderNodeBump")
    bump.location = (-250, -350)
    _set_inputs(bump, {"Strength": 0.25, "Distance": 0.0005})
    links.new(hair.outputs["Fac"], bump.inputs["Height"])
    links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    _set_inputs(bsdf, {
        "Roughness": 0.45,
        "Specular IOR Level": 0.2,  # setae scatter: a softer highlight than bare cuticle
        "Sheen Weight": 0.1, "Sheen Roughness": 0.4, "Sheen Tint": (0.5, 0.36, 0.22, 1.0),
        "Subsurface Weight": 0.05, "Subsurface Scale": 0.002,
    })
    return mat


def _eye_material() -> bpy.types.Material:
    """Black, glossy eyes."""
    mat, created = _owned_material("Arachnid Eyes", "eyes")
    if not created:
        return mat
    mat.diffuse_color = (0.005, 0.005, 0.005, 1.0)
    mat.roughness = 0.05
    bsdf = _principled(mat)
    _set_inputs(bsdf, {
        "Base Color": (0.004, 0.004, 0.005, 1.0), "Roughness": 0.04,
        "Coat Weight": 1.0, "Coat Roughness": 0.02,
    })
    return mat


def menu_func(self, context):
    self.layout.operator(ARACHNID_OT_spider_add.bl_idname, text="Spider", icon='OUTLINER_OB_ARMATURE')


classes = (ARACHNID_OT_spider_add,)


def register() -> None:
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_add.append(menu_func)


def unregister() -> None:
    bpy.types.VIEW3D_MT_add.remove(menu_func)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
