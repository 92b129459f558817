"""What the render tools (``demo.py``, ``render_path.py``, ``render_moving.py``) share: the built extension
installed as a user would, a camera aimed at a point, a world's light, and Cycles settings."""

import math
import os
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent


def install_addon(out: str, prefix: str):
    """Install ``<out>/arachnid.zip`` (built by ``tools/build_zip.py``) into a fresh, isolated user folder, as a
    user would (Install from Disk), and return the ``bpy`` module; exit with a message when the zip is missing.
    ``bpy`` is imported here: the user folder must be set before it is."""
    zip_path = ROOT / out / "arachnid.zip"
    if not zip_path.exists():
        sys.exit(f"{zip_path} is missing: build it first (python tools/build_zip.py --out {out})")
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix=prefix)
    import bpy

    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    return bpy


def aim_camera(bpy, scene, location, look, lens: float | None = None):
    """A camera at ``location`` (3,) looking at ``look`` (3,), level (no roll), made the scene's camera."""
    data = bpy.data.cameras.new("Camera")
    if lens is not None:
        data.lens = lens
    cam = bpy.data.objects.new("Camera", data)
    cam.location = location
    scene.collection.objects.link(cam)
    scene.camera = cam
    d = [a - b for a, b in zip(look, cam.location, strict=True)]
    cam.rotation_euler = (math.pi / 2 + math.atan2(d[2], math.hypot(d[0], d[1])), 0.0,
                          math.atan2(d[1], d[0]) - math.pi / 2)
    return cam


def add_lamp(bpy, scene, kind: str, location, energy: float, **settings):
    """A lamp of ``kind`` ("POINT", "AREA", ...) at ``location`` with ``energy`` W and its other ``settings``."""
    data = bpy.data.lights.new("Lamp", type=kind)
    data.energy = energy
    for key, value in settings.items():
        setattr(data, key, value)
    lamp = bpy.data.objects.new("Lamp", data)
    lamp.location = location
    scene.collection.objects.link(lamp)
    return lamp


def set_world(bpy, scene, strength: float) -> None:
    """A new world whose background lights the scene with ``strength``."""
    world = bpy.data.worlds.new("World")
    if not world.use_nodes:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = strength
    scene.world = world


def cycles(scene, samples: int, size: tuple[int, int]) -> None:
    """Cycles on the CPU at ``samples`` with denoising (OpenImageDenoise runs on the CPU), PNG at ``size``."""
    scene.render.engine = "CYCLES"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = True
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.image_settings.file_format = "PNG"
