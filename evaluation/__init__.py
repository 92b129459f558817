"""How good a walk is, measured from outside the add-on: shared by the tests and the benchmark, never
shipped in the extension's zip.

- ``metrics``: the walk figures of a recording (feet planted, slip, nothing inside, tilt, ...) and the
  issue targets they are checked against; ``to_recording`` stacks the core's frame records.
- ``readback``: a baked (or previewed) rig read back frame by frame from its evaluated bones, as it plays,
  with the add-on enabled, disabled or absent.
- ``scene``: the surface meshes of a collection, read independently of the add-on's own reader, and the
  traces the add-on leaves in a Blender (to prove a measurement ran without it).
"""
