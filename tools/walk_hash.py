"""A fingerprint of the walk: every test scene (two sizes, two species, to a target and wandering) and a
crowd, simulated by the pure core; prints one hash per walk and one over all.

Run before and after a refactor that must not change the walk: ``.venv/bin/python tools/walk_hash.py``.
"""

import hashlib
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import bpy  # noqa: E402, F401  (mathutils needs bpy imported first)
import numpy as np  # noqa: E402

from arachnid_addon.sim.model import Spider, SpiderParams  # noqa: E402
from arachnid_addon.sim.simulate import simulate  # noqa: E402
from arachnid_addon.sim.world import World  # noqa: E402
from tests import scenes  # noqa: E402

FPS = 24.0


def digest(records) -> str:
    h = hashlib.sha256()
    for r in records:
        for a in (r.origin, r.frame, r.angles, np.array([r.abdomen_pitch, r.abdomen_sway]), r.palps,
                  r.contact.astype(float)):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def walks():
    for span in (1.0, 0.25):
        for sc in scenes.all_scenes(span):
            world = World.build(sc.vertices, sc.triangles)
            for species in ("huntsman", "wolf"):
                for target in (tuple(sc.target), None):
                    sp = Spider(SpiderParams(span=span, speed=span, seed=3, species=species, target=target))
                    name = f"{sc.name}@{span}/{species}/{'target' if target else 'wander'}"
                    yield name, simulate(world, [sp], [sc.start], 120, FPS)[0]
    terrain = scenes.noise_terrain(1.0)
    world = World.build(terrain.vertices, terrain.triangles)
    spiders = [Spider(SpiderParams(span=1.0, speed=1.0, seed=k)) for k in range(16)]
    starts = [np.array([2.5 * (k % 4) - 3.75, 2.5 * (k // 4) - 3.75, 2.0]) for k in range(16)]
    for k, recs in enumerate(simulate(world, spiders, starts, 60, FPS)):
        yield f"crowd/{k}", recs


def main() -> int:
    total = hashlib.sha256()
    for name, records in walks():
        d = digest(records)
        total.update(d.encode())
        print(f"{name:50s} {d}")
    print("ALL", total.hexdigest()[:16])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
