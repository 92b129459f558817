"""The spider's settings, ``rig.arachnid``: a PropertyGroup on the armature object."""

import math

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from .sim.skeleton import SPECIES

GAIT_ITEMS = (
    ("TETRAPOD", "Alternating tetrapod", "Two sets of four legs (L1 R2 L3 R4, R1 L2 R3 L4) half a cycle apart"),
    ("WAVE", "Wave", "One leg at a time, a back-to-front wave on each side: slow and very stable"),
)
INTERP_ITEMS = (
    ("LINEAR", "Linear", "Constant turn rate between the old and the new orientation"),
    ("COSINE", "Cosine", "Eases in and out along a cosine"),
    ("SMOOTH", "Slow in, slow out", "Smoothstep: slow start, fast middle, slow end"),
)
SPECIES_ITEMS = tuple((key, key.title(), f"Proportions of a {key} spider") for key in SPECIES)


FORWARD_ITEMS = (
    ("NEG_Y", "-Y", "The creature faces the armature's -Y (Blender's usual front)"),
    ("POS_Y", "+Y", "The creature faces the armature's +Y (many imports)"),
    ("POS_X", "+X", "The creature faces the armature's +X"),
    ("NEG_X", "-X", "The creature faces the armature's -X"),
    ("POS_Z", "+Z", "The creature faces the armature's +Z (a Y-up import)"),
    ("NEG_Z", "-Z", "The creature faces the armature's -Z (a Y-up import)"),
)


class ArachnidLeg(bpy.types.PropertyGroup):
    """One leg of a walker rig: its name (``L1`` ...), the first and last bones of its chain and, on an
    adopted rig, how far its joints may move from the rig's rest pose."""

    root_bone: StringProperty(name="Root Bone", description="First bone of the leg (at the hip)")
    tip_bone: StringProperty(name="Tip Bone", description="Last bone of the leg; its tail is the foot tip")
    hip_range: FloatProperty(name="Hip Range", default=math.radians(50.0), min=0.0, max=math.pi, subtype="ANGLE",
                             description="How far the hip may swing (yaw and pitch) either way from the rest pose")
    knee_range: FloatProperty(name="Knee Range", default=math.radians(60.0), min=0.0, max=math.pi,
                              subtype="ANGLE", description="How far each joint below the hip may bend either way "
                                                           "from the rest pose")
    hip_hinge: BoolProperty(name="Hinge Hip", default=False,
                            description="The hip turns about one axis only (found from the hip bone's rotation "
                                        "locks); off: a ball joint")


class ArachnidBoneRadius(bpy.types.PropertyGroup):
    """One leg bone's skin radius on an adopted rig (``name`` is the bone's)."""

    radius: FloatProperty(name="Radius", default=0.0, min=0.0, subtype="DISTANCE", unit="LENGTH",
                          description="How far the bone's skin reaches from its centre line (at object scale 1); "
                                      "the walk keeps legs at least the sum of their bones' radii apart")


class ArachnidSettings(bpy.types.PropertyGroup):
    """Everything Arachnid needs to simulate one spider rig."""

    is_spider: BoolProperty(name="Is Spider", default=False, options={"HIDDEN"},
                            description="Set on rigs made by Arachnid")
    species: EnumProperty(name="Species", items=SPECIES_ITEMS, default="huntsman",
                          description="Body proportions the rig was built with")
    span: FloatProperty(name="Leg Span", default=0.25, min=1e-4, soft_min=0.01, soft_max=2.0, subtype="DISTANCE",
                        unit="LENGTH", description="Tip-to-tip leg span of the rig at object scale 1")
    legs: CollectionProperty(type=ArachnidLeg, name="Legs",
                             description="The legs, left front to back then right front to back")
    body_bone: StringProperty(name="Body Bone", default="thorax", description="The bone that carries the body")
    abdomen_bone: StringProperty(name="Abdomen Bone", default="",
                                 description="On an adopted rig, the bone the walk bends to keep the abdomen "
                                             "clear of the surface (empty: none)")
    bone_radii: CollectionProperty(type=ArachnidBoneRadius, name="Leg Bone Radii",
                                   description="On an adopted rig, each leg bone's skin radius, measured from the "
                                               "mesh it deforms by Adopt Rig (a leg with none measured gets a "
                                               "generated spider's leg thickness)")
    adopted: BoolProperty(name="Adopted", default=False, options={"HIDDEN"},
                          description="The rig is the user's own, made a walker by Adopt Rig")
    forward_axis: EnumProperty(name="Forward", items=FORWARD_ITEMS, default="NEG_Y",
                               description="Which way an adopted rig faces, in the armature's own axes")
    rig_uid: StringProperty(name="Rig UID", default="", options={"HIDDEN"},
                            description="Identifies this rig's bake and preview cache")

    surface: PointerProperty(name="Surface", type=bpy.types.Collection,
                             description="Meshes the spider walks on (all objects in the collection, recursively). "
                                         "Empty: every visible mesh in the scene except spiders")
    target: PointerProperty(name="Target", type=bpy.types.Object,
                            description="Travel over the surface to this object's location and stop there; "
                                        "a keyframed target is followed as it moves. Empty: wander")
    look_at: PointerProperty(name="Look At", type=bpy.types.Object,
                             description="Standing, turn to face this object, stepping round on the spot, and "
                                         "keep facing it as it moves (keyframed). Empty: face where it goes")
    path: PointerProperty(name="Path", type=bpy.types.Object, poll=lambda _self, obj: obj.type == "CURVE",
                          description="Walk along this curve as it lies over the surface (over edges, up walls, "
                                      "across ceilings), start to end; a cyclic curve round and round. Then the "
                                      "waypoints, then the target")
    waypoints: PointerProperty(name="Waypoints", type=bpy.types.Collection,
                               description="Visit the empties of this collection in order (by their Order, then "
                                           "by name), standing at each for its Wait; after the path, before "
                                           "the target")
    waypoint_order: IntProperty(name="Order", default=0,
                                description="On a waypoint empty: its place in the visiting order (lower first; "
                                            "equal orders go by name)")
    waypoint_wait: FloatProperty(name="Wait", default=0.0, min=0.0, soft_max=10.0, subtype="TIME_ABSOLUTE",
                                 unit="TIME_ABSOLUTE",
                                 description="On a waypoint empty: how long the spider stands there, seconds")
    speed: FloatProperty(name="Speed", default=0.25, min=0.0, soft_max=3.0, unit="VELOCITY",
                         description="Cruising speed of the body, metres per second")
    seed: IntProperty(name="Seed", default=0, min=0, description="Random seed: same settings and seed, same walk")

    wander_size: FloatProperty(name="Wander Size", default=0.35, min=0.0, soft_max=3.14, subtype="ANGLE",
                               description="Size of each random displacement of the wander heading. Small and "
                                           "frequent: smooth lizard-like arcs; large and rare: erratic darts")
    wander_rate: FloatProperty(name="Wander Rate", default=2.0, min=0.0, soft_max=20.0,
                               description="Random wander displacements per second")
    wander_bias: FloatProperty(name="Wander Bias", default=0.0, soft_min=-3.14, soft_max=3.14, subtype="ANGLE",
                               description="Manual steering: a constant turn added to the wander heading per second")

    gait: EnumProperty(name="Gait", items=GAIT_ITEMS, default="TETRAPOD", description="Leg coordination pattern")
    stride: FloatProperty(name="Stride", default=1.0, min=0.3, soft_max=2.0,
                          description="Stride length relative to the species' natural stride")
    step_height: FloatProperty(name="Step Height", default=1.0, min=0.0, soft_max=3.0,
                               description="How high feet lift while swinging, relative to the natural height")
    body_height: FloatProperty(name="Body Height", default=1.0, min=0.5, soft_max=1.5,
                               description="Body height above the surface relative to the natural height")

    pause: BoolProperty(name="Pause and Twitch", default=True,
                        description="Stop at random moments, twitch the palps, then go on")
    pause_rate: FloatProperty(name="Pause Rate", default=0.08, min=0.0, soft_max=1.0,
                              description="Pauses per second of walking, on average")
    pause_min: FloatProperty(name="Pause Min", default=0.6, min=0.0, soft_max=10.0, subtype="TIME_ABSOLUTE",
                             unit="TIME_ABSOLUTE", description="Shortest pause, seconds")
    pause_max: FloatProperty(name="Pause Max", default=2.0, min=0.0, soft_max=20.0, subtype="TIME_ABSOLUTE",
                             unit="TIME_ABSOLUTE", description="Longest pause, seconds")

    orient_interp: EnumProperty(name="Re-orientation", items=INTERP_ITEMS, default="SMOOTH",
                                description="How the body turns toward a new surface orientation")
    orient_time: FloatProperty(name="Re-orientation Time", default=0.2, min=0.0, soft_max=1.0,
                               subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE",
                               description="Time to turn 45 degrees onto a new surface orientation "
                                           "(in proportion for other turns)")

    preview: BoolProperty(name="Live Preview", default=True,
                          description="Pose the rig from the simulation as the timeline plays (until baked)")


classes = (ArachnidLeg, ArachnidBoneRadius, ArachnidSettings)


def register() -> None:
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Object.arachnid = PointerProperty(type=ArachnidSettings)


def unregister() -> None:
    del bpy.types.Object.arachnid
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
