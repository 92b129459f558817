"""The add-on's persistent handlers: the live preview on frame changes, surface edits noticed, caches
emptied when a file is loaded. Registered once, removed on disable."""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from .blender import preview, scene_io, session


@persistent
def arachnid_frame_change(scene, depsgraph=None):
    preview.pose_spiders(scene, depsgraph)


@persistent
def arachnid_frame_change_post(scene, depsgraph=None):
    """A mesh edited or an object moved by a script is evaluated by the next frame change, which tells no
    depsgraph update handler (and the frame-change-pre handler saw it unevaluated): a changed unanimated
    surface object here renews the preview (and the bake's surface). An object updated by two frame changes
    in a row changes by itself (through a dependency): it is time-dependent from then on, not renewed."""
    if depsgraph is None:
        return
    _frame_changes[0] += 1
    changed = False
    for update in depsgraph.updates:
        obj = getattr(update.id, "original", update.id)
        if not (isinstance(obj, bpy.types.Object) and scene_io.is_surface_source(obj)
                and (update.is_updated_geometry or update.is_updated_transform)) or session.moves_by_itself(obj):
            continue
        if _last_update.get(obj.name) == _frame_changes[0] - 1 and _can_follow_others(obj):
            session.SELF_UPDATING.add(obj.name)
        else:
            changed = True
        _last_update[obj.name] = _frame_changes[0]
    if changed:
        session.GEOMETRY_REVISION[0] += 1
        if not preview.busy():
            preview.pose_spiders(scene)


def _can_follow_others(obj) -> bool:
    """Whether ``obj`` could change through something else moving (modifiers, constraints, a parent); a plain
    mesh updated on every frame is being edited (by a script) and is renewed each time."""
    return bool(len(obj.modifiers) or len(obj.constraints) or obj.parent is not None)


_frame_changes = [0]  # frame-change-post calls so far
_last_update: dict[str, int] = {}  # object name -> the frame change that last updated it (see above)


@persistent
def arachnid_depsgraph_update(scene, depsgraph):
    _last_update.clear()  # the user edited something: the next frame change's updates may be that edit
    preview.unique_uids(scene)  # a rig duplicated with Shift+D copied its rig_uid
    for update in depsgraph.updates:
        obj = getattr(update.id, "original", update.id)
        if isinstance(obj, bpy.types.Object) and scene_io.is_surface_source(obj) \
                and (update.is_updated_geometry or update.is_updated_transform):
            session.GEOMETRY_REVISION[0] += 1
            return


@persistent
def arachnid_load_post(*_args):
    preview.clear_caches()


@persistent
def arachnid_render_init(*_args):
    preview.rendering[0] = True  # the preview does not jump frames under a render


@persistent
def arachnid_render_end(*_args):
    preview.rendering[0] = False


_HANDLERS = (
    (bpy.app.handlers.render_init, arachnid_render_init),
    (bpy.app.handlers.render_complete, arachnid_render_end),
    (bpy.app.handlers.render_cancel, arachnid_render_end),
    (bpy.app.handlers.frame_change_pre, arachnid_frame_change),
    (bpy.app.handlers.frame_change_post, arachnid_frame_change_post),
    (bpy.app.handlers.depsgraph_update_post, arachnid_depsgraph_update),
    (bpy.app.handlers.load_post, arachnid_load_post),
)


def _remove_ours(handler_list, name: str) -> None:
    for fn in [f for f in handler_list if getattr(f, "__name__", "") == name]:
        handler_list.remove(fn)


def register() -> None:
    for handler_list, fn in _HANDLERS:
        _remove_ours(handler_list, fn.__name__)  # never twice, even after a reload
        handler_list.append(fn)


def unregister() -> None:
    for handler_list, fn in _HANDLERS:
        _remove_ours(handler_list, fn.__name__)
    preview.clear_caches()
