"""Building the benchmark scenes in Blender: surface meshes from numpy arrays, spiders, camera and lights.

Only ``bpy``/``mathutils`` and numpy; the add-on is driven through its operators and settings
(``bpy.ops.arachnid.spider_add``, ``rig.arachnid``). Lengths are metres, the spider's leg span is ``span``.
"""

from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix, Quaternion, Vector

SURFACE_COLLECTION = "Surface"
#: Meshes above this size stay one object (splitting them into touching parts would take long).
SPLIT_LIMIT = 50_000


def touching_parts(vertices: np.ndarray, triangles: np.ndarray) -> list[np.ndarray]:
    """Triangle index sets of the parts of a mesh that touch nowhere (no shared or coincident vertex).

    A box standing on a floor becomes two objects; a cube whose faces only meet at coincident vertices stays
    one. Meshes above :data:`SPLIT_LIMIT` triangles are returned whole.
    """
    if len(triangles) > SPLIT_LIMIT:
        return [np.arange(len(triangles))]
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    _, weld = np.unique(np.round(vertices / (1e-6 * extent)), axis=0, return_inverse=True)
    tris = weld.ravel()[triangles]
    label = np.arange(int(tris.max()) + 1)
    while True:
        low = label[tris].min(axis=1)
        new = label.copy()
        np.minimum.at(new, tris.ravel(), np.repeat(low, 3))
        new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    tri_label = label[tris[:, 0]]
    return [np.flatnonzero(tri_label == lab) for lab in np.unique(tri_label)]


def add_mesh_object(name: str, vertices: np.ndarray, triangles: np.ndarray, collection) -> bpy.types.Object:
    """A mesh object made from (V, 3) vertices and (T, 3) triangles in bulk (``foreach_set``)."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.asarray(vertices, np.float32).ravel())
    n = len(triangles)
    mesh.loops.add(3 * n)
    mesh.loops.foreach_set("vertex_index", np.asarray(triangles, np.int32).ravel())
    mesh.polygons.add(n)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def surface_material(span: float) -> bpy.types.Material:
    """A matt grey with a faint checker of half a leg span, so motion and scale read in a still frame."""
    mat = bpy.data.materials.new("Bench Surface")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.85
    coords = nodes.new("ShaderNodeTexCoord")
    checker = nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 1.0 / (0.5 * span)
    checker.inputs["Color1"].default_value = (0.62, 0.60, 0.56, 1.0)
    checker.inputs["Color2"].default_value = (0.48, 0.47, 0.44, 1.0)
    links.new(coords.outputs["Object"], checker.inputs["Vector"])
    links.new(checker.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def build_surface(name: str, vertices: np.ndarray, triangles: np.ndarray, span: float) -> list[bpy.types.Object]:
    """The scene's surface in a new collection :data:`SURFACE_COLLECTION`, one object per touching part."""
    coll = bpy.data.collections.new(SURFACE_COLLECTION)
    bpy.context.scene.collection.children.link(coll)
    mat = surface_material(span)
    parts = touching_parts(vertices, triangles)
    objects = []
    for k, tri_ids in enumerate(parts):
        tris = triangles[tri_ids]
        used, local = np.unique(tris, return_inverse=True)
        obj = add_mesh_object(name if len(parts) == 1 else f"{name}.{k}", vertices[used], local.reshape(-1, 3),
                              coll)
        obj.data.materials.append(mat)
        objects.append(obj)
    return objects


def add_target(location) -> bpy.types.Object:
    target = bpy.data.objects.new("Target", None)
    target.location = tuple(float(v) for v in location)
    target.empty_display_size = 0.05
    bpy.context.scene.collection.objects.link(target)
    return target


def add_spider(location, up, span: float, surface, target=None, seed: int = 0,
               heading: float = 0.0) -> bpy.types.Object:
    """A spider rig through ``spider_add``, standing up along ``up`` (3,), turned ``heading`` radians."""
    bpy.context.scene.cursor.location = tuple(float(v) for v in location)
    if bpy.ops.arachnid.spider_add(span=span) != {"FINISHED"}:
        raise RuntimeError("arachnid.spider_add did not finish")
    rig = bpy.context.active_object
    rig.rotation_mode = "QUATERNION"
    tilt = Vector((0.0, 0.0, 1.0)).rotation_difference(Vector(tuple(float(v) for v in up)))
    rig.rotation_quaternion = tilt @ Quaternion((0.0, 0.0, 1.0), heading)
    rig.arachnid.surface = surface
    rig.arachnid.target = target
    rig.arachnid.seed = seed
    return rig


def select_only(objects) -> None:
    bpy.ops.object.select_all(action="DESELECT")
    for obj in objects:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objects[0] if objects else None


def _look_at(position: np.ndarray, target: np.ndarray, image_up: np.ndarray) -> Matrix:
    """Camera world matrix at ``position`` looking at ``target`` with ``image_up`` pointing up in the image."""
    back = position - target
    back /= np.linalg.norm(back)
    up = image_up - np.dot(image_up, back) * back
    if np.linalg.norm(up) < 1e-6:
        up = np.cross(back, [1.0, 0.0, 0.0])
    up /= np.linalg.norm(up)
    right = np.cross(up, back)
    m = Matrix.Identity(4)
    for row in range(3):
        m[row][0], m[row][1], m[row][2], m[row][3] = right[row], up[row], back[row], position[row]
    return m


def frame_camera(bvh, points: np.ndarray, up: np.ndarray, forward: np.ndarray, span: float,
                 lens_mm: float = 30.0) -> tuple[np.ndarray, float]:
    """Add a camera showing ``points`` (N, 3) (spider bodies at one frame) from their dorsal side.

    Tries views from above-behind-left round to straight above and keeps the first whose line of sight is
    clear of the surface (``bvh``), else the one that gets closest to full distance. Returns the camera
    position and its distance to the middle of ``points``.
    """
    scene = bpy.context.scene
    centre = points.mean(axis=0)
    radius = float(np.linalg.norm(points - centre, axis=1).max()) + 1.0 * span
    half_fov = math.atan(0.5 * 36.0 / lens_mm) * 0.75  # the 4:3 frame's shorter side limits
    distance = radius / math.tan(half_fov)
    up = up / np.linalg.norm(up)
    fwd = forward - np.dot(forward, up) * up
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    best, best_clear = None, -1.0
    for elevation in (50.0, 65.0, 80.0, 35.0, 90.0):
        for azimuth in (200.0, 160.0, 250.0, 110.0, 20.0, 340.0):
            e, a = math.radians(elevation), math.radians(azimuth)
            direction = math.sin(e) * up + math.cos(e) * (math.cos(a) * fwd + math.sin(a) * right)
            origin = centre + 0.3 * span * up
            hit = bvh.ray_cast(Vector(origin.tolist()), Vector(direction.tolist()), distance)
            clear = distance if hit[0] is None else max(hit[3] - 0.15 * span, 0.0)
            if clear > best_clear + 1e-9:
                best, best_clear = direction, clear
            if clear >= distance:
                break
        if best_clear >= distance:
            break
    position = centre + 0.3 * span * up + best * best_clear
    cam_data = bpy.data.cameras.new("Bench Camera")
    cam_data.lens = lens_mm
    cam_data.clip_start = 0.02 * span
    cam_data.clip_end = 200.0 * span
    cam = bpy.data.objects.new("Bench Camera", cam_data)
    view = (centre - position) / np.linalg.norm(centre - position)
    # World up stays up in the picture (a wall looks like a wall), unless the camera looks straight up or down.
    image_up = np.array([0.0, 0.0, 1.0]) if abs(view[2]) < 0.9 else fwd
    cam.matrix_world = _look_at(position, centre, image_up)
    scene.collection.objects.link(cam)
    scene.camera = cam
    return position, best_clear


def add_lights(camera_position: np.ndarray, distance: float, up: np.ndarray) -> None:
    """A sun from above and a soft point light beside the camera (which also lights rooms and insides)."""
    scene = bpy.context.scene
    sun_data = bpy.data.lights.new("Bench Sun", type="SUN")
    sun_data.energy = 1.5
    sun_data.angle = math.radians(8.0)
    sun = bpy.data.objects.new("Bench Sun", sun_data)
    sun.rotation_euler = (math.radians(35.0), math.radians(10.0), math.radians(30.0))
    scene.collection.objects.link(sun)
    lamp_data = bpy.data.lights.new("Bench Lamp", type="POINT")
    lamp_data.energy = 30.0 * distance ** 2
    lamp_data.shadow_soft_size = 0.25 * distance
    lamp = bpy.data.objects.new("Bench Lamp", lamp_data)
    lamp.location = tuple(camera_position + 0.2 * distance * up / np.linalg.norm(up))
    scene.collection.objects.link(lamp)
    world = bpy.data.worlds.new("Bench World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.55, 0.6, 0.68, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
    scene.world = world


def render_settings(samples: int, size: tuple[int, int] = (320, 240)) -> None:
    """Small, quick Cycles stills on the CPU (no denoiser, few bounces)."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 4
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
