"""Blender operators of Arachnid: add a spider, adopt the user's own rig, bake its walk, clear the bake."""

from . import add, adopt, bake


def register() -> None:
    import bpy

    add.register()
    for cls in (*adopt.classes, *bake.classes):
        bpy.utils.register_class(cls)


def unregister() -> None:
    import bpy

    for cls in reversed((*adopt.classes, *bake.classes)):
        bpy.utils.unregister_class(cls)
    add.unregister()
