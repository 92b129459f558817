"""The simulation core, pure numpy + mathutils (no ``bpy``). A map, in the order one frame runs
(``simulate.Simulation.step``):

- ``world`` (the surface and what is built on it once: ``surface``, ``borders``, ``orientation``'s polygon
  sensor, ``route``/``route_build``), ``model`` (a spider's settings, parts and state, and its start
  placement), ``leg_table`` (per-leg numbers of the spiders stepped together);
- separation and steering: ``steering`` (behaviours, the point mass), ``behaviour`` (pause and twitch),
  ``path_follow`` (progress along a route), ``direct`` (a path and waypoints built into one course);
- bodies: ``body`` (travel on the surface-following ``walker``, sensing), ``orientation`` (the body frame);
- legs: ``gait`` (timing and the neighbour rule), ``stepping`` (footholds, swing arcs, reflexes);
- leg IK: ``leg_ik`` (the batch, feet kept outside, neighbouring legs apart, knees out of edges) on ``ik``
  (the solver), ``body_clearance`` (leg bones kept out of the body's shells) and ``skeleton`` (the creature as
  data: legs, bones, limits, forward kinematics); ``skin_radii`` (an adopted rig's leg thickness from its skin);
- abdomen: ``abdomen``; then ``record`` (what one frame looks like) and ``pose`` (a frame as pose channels);
- the rig's render mesh: ``body_mesh`` from ``mesh_shapes``; ``topology`` (welding, connectivity).

Conventions: world space in metres, angles in radians, times in seconds, quaternions ``(w, x, y, z)``;
legs ordered left front to back, then right front to back (``skeleton.LegLayout``).
"""
