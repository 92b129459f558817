"""Adopting the user's own armature as a walker: ``bpy.ops.arachnid.rig_adopt()``."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from ..blender import adopted, keys, scene_io
from ..blender.scene_io import InputError
from ..properties import FORWARD_ITEMS


def _check(context, rig) -> None:
    """Raises InputError when ``rig`` cannot be adopted for reasons other than its bones."""
    if rig is None or rig.type != "ARMATURE":
        what = f"'{rig.name}' is a {rig.type.lower()}" if rig is not None else "nothing is active"
        raise InputError(f"Adopt Rig works on the active armature: {what}. Select your creature's armature")
    problem = scene_io.linked_problem(rig)
    if problem:
        raise InputError(problem)
    if scene_io.is_spider(rig) and not adopted.is_adopted(rig):
        raise InputError(f"{rig.name} is a spider Arachnid made; it walks already")
    if keys.is_baked(rig) and keys.bake_conflict(rig):
        raise InputError(keys.bake_conflict(rig))


class ARACHNID_OT_rig_adopt(bpy.types.Operator):
    """Make the active armature a walker: find its body bone and legs, pair and order them, find its front"""

    bl_idname = "arachnid.rig_adopt"
    bl_label = "Adopt Rig"
    bl_options = {"REGISTER", "UNDO"}

    body_bone: StringProperty(name="Body Bone", default="",
                              description="The bone that carries the body (empty: find it)")
    forward_axis: EnumProperty(name="Forward", items=(("AUTO", "Detect", "Find it from names and geometry"),
                                                      *FORWARD_ITEMS),
                               default="AUTO", description="Which way the creature faces, in the armature's axes")

    def execute(self, context):
        rig = context.view_layer.objects.active
        owner = scene_io.spider_of(rig)
        if rig is not None and rig.type != "ARMATURE" and owner is not None and adopted.is_adopted(owner):
            rig = owner  # Detect pressed with the rig's skin active
        mode = context.mode
        try:
            _check(context, rig)
            if mode != "OBJECT":
                bpy.ops.object.mode_set(mode="OBJECT")  # edits of the rig's bones are read as they are
            forward = "" if self.forward_axis == "AUTO" else self.forward_axis
            found = adopted.adopt(rig, self.body_bone, forward)
        except InputError as exc:
            if mode != context.mode and mode in {"EDIT_ARMATURE", "POSE"}:
                bpy.ops.object.mode_set(mode="EDIT" if mode == "EDIT_ARMATURE" else "POSE")  # as it was
            self.report({"WARNING"}, str(exc))
            return {"CANCELLED"}
        n = len(found.legs)
        chains = ", ".join(f"{leg.name} {leg.bones[0]}..{leg.bones[-1]}" for leg in found.legs)
        axis = dict((k, label) for k, label, _d in FORWARD_ITEMS)[found.forward_axis]
        notes = list(found.notes)
        try:
            fighting = adopted.fighting_constraints(rig, adopted.creature_of(rig))
        except InputError as exc:  # adopted, but a bake would refuse it: say why now
            fighting, notes = [], [*notes, str(exc)]
        if fighting:
            notes.append("constraints that will override the walk's keys: " + ", ".join(fighting))
        skins = ", ".join(sorted(obj.name for obj in adopted.skins(rig)))
        measured = {item.name for item in rig.arachnid.bone_radii}
        bare = [leg.name for leg in found.legs if not measured.intersection(leg.bones)]
        thickness = (f"leg thickness from {skins}" if measured else
                     "no skin weighted to its legs: they get a generated spider's thickness")
        if measured and bare:  # (a skin mirrored by a modifier has no vertices of its own on that side)
            notes.append(f"no skin vertices are weighted to legs {', '.join(bare)}: they get a generated spider's "
                         "thickness (apply a Mirror modifier on the skin to measure them)")
        message = (f"Adopted {rig.name}: body bone {found.body_bone}, facing {axis}, {n} legs ({chains}), "
                   f"{thickness}")
        self.report({"WARNING"} if notes else {"INFO"}, "; ".join([message, *notes]))
        return {"FINISHED"}


classes = (ARACHNID_OT_rig_adopt,)
