"""Surfaces built from instances (a collection instance, a geometry-nodes scatter) are walked on as they
are rendered, as the default surface and inside a chosen surface collection."""

import bpy
import numpy as np
import pytest

from tests.test_shell import add_spider, select_only


def _hidden_source(name, size):
    """A collection holding one plane of ``size`` m, excluded from the view layer (only its instances show)."""
    source = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(source)
    bpy.ops.mesh.primitive_plane_add(size=size)
    plane = bpy.context.active_object
    for c in list(plane.users_collection):
        c.objects.unlink(plane)
    source.objects.link(plane)
    bpy.context.view_layer.layer_collection.children[name].exclude = True
    return source, plane


def _feet_heights(rig, frame):
    bpy.context.scene.frame_set(frame)
    return np.array([(rig.matrix_world @ rig.pose.bones[f"{leg}.tarsus"].tail).z
                     for leg in ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")])


@pytest.mark.parametrize("in_collection", [False, True])
def test_a_collection_instance_is_a_floor(addon, in_collection):
    source, _plane = _hidden_source("FloorSource", 3.0)
    instancer = bpy.data.objects.new("FloorInstance", None)
    instancer.instance_type, instancer.instance_collection = "COLLECTION", source
    instancer.location = (0.0, 0.0, 0.5)
    if in_collection:
        walk_on = bpy.data.collections.new("WalkOn")
        bpy.context.scene.collection.children.link(walk_on)
        walk_on.objects.link(instancer)
    else:
        bpy.context.scene.collection.objects.link(instancer)
    rig = add_spider(location=(0.0, 0.0, 0.5), pause=False)
    if in_collection:
        rig.arachnid.surface = walk_on
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"FINISHED"}
    for frame in (1, 12, 24):
        z = _feet_heights(rig, frame)
        assert np.abs(z - 0.5).min() < 0.003, f"no foot on the instanced floor at frame {frame}: {z}"
        assert z.min() > 0.5 - 0.005, f"a foot is inside the instanced floor at frame {frame}"


def test_a_geometry_nodes_instance_is_walked_on(addon):
    _source, rock = _hidden_source("RockSource", 2.0)
    bpy.ops.mesh.primitive_plane_add(size=0.01, location=(0.0, 0.0, 0.0))
    emitter = bpy.context.active_object
    emitter.name = "Scatter"
    tree = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = tree.nodes, tree.links
    inp, out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    points = nodes.new("GeometryNodePoints")
    points.inputs["Count"].default_value = 1
    points.inputs["Position"].default_value = (0.0, 0.0, 0.6)
    info = nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = rock
    place = nodes.new("GeometryNodeInstanceOnPoints")
    links.new(points.outputs["Points"], place.inputs["Points"])
    links.new(info.outputs["Geometry"], place.inputs["Instance"])
    links.new(place.outputs["Instances"], out.inputs[0])
    del inp
    emitter.modifiers.new("Scatter", "NODES").node_group = tree
    rig = add_spider(location=(0.0, 0.0, 0.6), pause=False)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"FINISHED"}
    z = _feet_heights(rig, 24)
    assert np.abs(z - 0.6).min() < 0.003 and z.min() > 0.6 - 0.005, z
