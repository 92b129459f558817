"""Arachnid's benchmark: walk quality, gait realism and speed of the extension, measured through Blender."""
