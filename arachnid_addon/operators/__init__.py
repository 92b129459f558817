"""Blender operators of Arachnid: add a spider, bake its walk, clear the bake."""

from . import add, bake


def register() -> None:
    import bpy

    add.register()
    for cls in bake.classes:
        bpy.utils.register_class(cls)


def unregister() -> None:
    import bpy

    for cls in reversed(bake.classes):
        bpy.utils.unregister_class(cls)
    add.unregister()
