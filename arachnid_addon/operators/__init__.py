"""Blender operators of Arachnid: add a spider, bake its walk, clear the bake."""
