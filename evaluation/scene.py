"""The scene as a measurement sees it, independent of the add-on's own reader."""

from __future__ import annotations

import bpy
import numpy as np


def addon_state() -> dict:
    """Traces of Arachnid in this Blender: enabled add-ons, the registered settings, its frame handler."""
    return {
        "addons": [a.module for a in bpy.context.preferences.addons if "arachnid" in a.module],
        "settings_registered": hasattr(bpy.types.Object, "arachnid"),
        "handlers": [getattr(f, "__name__", "") for f in bpy.app.handlers.frame_change_pre
                     if "arachnid" in getattr(f, "__name__", "")],
    }


def read_surface(collection, leave_out=()) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) and triangles (T, 3) of the evaluated meshes of ``collection``
    (recursively), without the objects in ``leave_out`` and their children (a spider's body mesh)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    verts, tris, offset = [], [], 0
    skip = set(leave_out)
    for obj in collection.all_objects:
        if obj.type != "MESH" or obj in skip or obj.parent in skip:
            continue
        ev = obj.evaluated_get(depsgraph)
        mesh = ev.to_mesh()
        mesh.calc_loop_triangles()
        co = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", co)
        tri = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tri)
        m = np.array(ev.matrix_world)
        verts.append(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])
        tris.append(tri.reshape(-1, 3) + offset)
        offset += len(mesh.vertices)
        ev.to_mesh_clear()
    return np.concatenate(verts), np.concatenate(tris)
