"""The Blender side of the add-on, between the operators and the pure core (``sim``):

- ``scene_io``: reading the scene (which rigs are spiders, their settings, the surface meshes and instances,
  targets) and judging it (bad input raises ``InputError`` with a message for the status bar);
- ``session``: a simulation set up for rigs (the surface world, cached; the spider; its start state);
- ``preview``: the live preview's bounded cache of simulated frames, and posing at the current frame;
- ``adopted``: the user's own rig as a walker (its rest bones read, adopted, its creature and pose mapping);
- ``posing``: simulated frames onto a rig, as a live pose or as keyframe channels;
- ``keys``: the add-on's own action, written in bulk and removed, never touching the user's animation.
"""
