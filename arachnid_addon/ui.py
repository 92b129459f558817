"""The sidebar panel: View3D > Sidebar > Arachnid."""

import bpy

from .blender import keyed, keys, preview, scene_io


class ARACHNID_PT_spider(bpy.types.Panel):
    """Add spiders, set them up, preview, bake and clear"""

    bl_label = "Arachnid"
    bl_idname = "ARACHNID_PT_spider"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Arachnid"

    def draw(self, context):
        layout = self.layout
        layout.operator("arachnid.spider_add", icon="ADD")
        rig = scene_io.spider_of(context.active_object)
        if rig is None:
            active = context.active_object
            if active is not None and active.type == "ARMATURE":
                layout.operator("arachnid.rig_adopt", text=f"Adopt {active.name} as a Walker", icon="ARMATURE_DATA")
            layout.label(text="Select a spider to set it up", icon="INFO")
            return
        s = rig.arachnid
        layout.label(text=rig.name, icon="ARMATURE_DATA")
        if s.adopted:
            _draw_adopted(layout, rig)
        col = layout.column(align=True)
        col.prop(s, "surface")
        col.prop(s, "target")
        col.prop(s, "look_at")
        if s.target is not None and scene_io.live_target(rig, context.scene) is None:
            col.label(text=f"{s.target.name} is not in this scene: wandering", icon="INFO")
        _draw_direction(layout, col, rig, context.scene)
        col.prop(s, "speed")
        if keyed.setting_fcurve(rig, "speed") is not None:
            col.label(text="Speed is keyed: the walk follows its keys (0 stops)", icon="KEYINGSET")
        try:
            _speed, top, capped = scene_io.speed_limit(rig)
        except scene_io.InputError as exc:
            col.label(text=str(exc), icon="ERROR")
        else:
            if capped:
                col.label(text=f"Capped at {top:.3g} m/s: a {scene_io.creature_name(rig)}'s top speed at this size",
                          icon="INFO")
        col.prop(s, "seed")
        box = layout.box()
        box.label(text="Wander")
        box.prop(s, "wander_size")
        box.prop(s, "wander_rate")
        box.prop(s, "wander_bias")
        box = layout.box()
        box.label(text="Gait")
        box.prop(s, "gait")
        box.prop(s, "stride")
        box.prop(s, "step_height")
        box.prop(s, "body_height")
        box = layout.box()
        box.label(text="Behaviour")
        box.prop(s, "pause")
        sub = box.column(align=True)
        sub.active = s.pause
        sub.prop(s, "pause_rate")
        sub.prop(s, "pause_min")
        sub.prop(s, "pause_max")
        box.prop(s, "orient_interp")
        box.prop(s, "orient_time")
        layout.prop(s, "preview")
        error = preview.errors.get(preview.cache_id(rig))
        if error:
            layout.label(text=error, icon="ERROR")
        row = layout.row(align=True)
        op = row.operator("arachnid.bake", icon="REC")
        op.frame_start = context.scene.frame_start
        op.frame_end = context.scene.frame_end
        row.operator("arachnid.bake_clear", icon="TRASH")
        if keys.is_baked(rig):
            layout.label(text="Baked: playing from keyframes", icon="CHECKMARK")


def _draw_direction(layout, col, rig, scene) -> None:
    """The path and waypoints fields, and the waypoints in visiting order with their Order and Wait."""
    s = rig.arachnid
    col.prop(s, "path")
    if s.path is not None and scene_io.live_path(rig, scene) is None:
        col.label(text=f"{s.path.name} is not in this scene: no path", icon="INFO")
    col.prop(s, "waypoints")
    if s.waypoints is None:
        return
    try:
        empties = scene_io.waypoint_objects(rig)
    except scene_io.InputError as exc:
        col.label(text=str(exc), icon="ERROR")
        return
    box = layout.box()
    box.label(text=f"Waypoints, in order ({len(empties)})")
    for k, obj in enumerate(empties):
        row = box.row(align=True)
        row.label(text=f"{k + 1}. {obj.name}", icon="EMPTY_AXIS")
        row.prop(obj.arachnid, "waypoint_order", text="Order")
        row.prop(obj.arachnid, "waypoint_wait", text="Wait")


def _draw_adopted(layout, rig) -> None:
    """The mapping of an adopted rig, every choice editable: body bone, forward axis, the legs."""
    s = rig.arachnid
    box = layout.box()
    row = box.row()
    row.label(text="Your rig")
    row.operator("arachnid.rig_adopt", text="Detect", icon="VIEWZOOM")
    box.prop_search(s, "body_bone", rig.data, "bones")
    box.prop_search(s, "abdomen_bone", rig.data, "bones")
    box.prop(s, "forward_axis")
    for leg in s.legs:
        col = box.column(align=True)
        row = col.row(align=True)
        row.label(text=leg.name)
        row.prop(leg, "hip_hinge", text="Hinge")
        col.prop_search(leg, "root_bone", rig.data, "bones", text="First")
        col.prop_search(leg, "tip_bone", rig.data, "bones", text="Last")
        row = col.row(align=True)
        row.prop(leg, "hip_range", text="Hip")
        row.prop(leg, "knee_range", text="Knee")


classes = (ARACHNID_PT_spider,)


def register() -> None:
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
