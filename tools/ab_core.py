"""Two versions of the simulation core timed against each other in one process, frame by frame in turn.

``.venv/bin/python tools/ab_core.py OLD_TREE NEW_TREE [spiders,frames,runs ...]`` (default ``1,120,5 16,60,3``):
each tree's ``arachnid_addon/sim`` is loaded side by side (as two packages), the same wandering spiders are
dropped on the same noise terrain (the Clouds grid of issue #13: 24 S, 120 x 120 quads, or 64 S and 320 x 320
for more than 16 spiders), and the two simulations are stepped one frame each in turn, alternating which goes
first. Each frame's time is the fastest of the runs; the sums are printed as microseconds a spider-frame and
their ratio (NEW / OLD). A shared, noisy machine moves single runs by 10-30 %; stepping the two in turn within
the same seconds cancels most of that. Also prints whether the two walks ended with identical joint angles,
body origins and frames (a speed change that must not change the walk should say True; ``tools/walk_hash.py``
compares whole walks).

For example, against the commit before a speed change::

    git worktree add --detach /tmp/old HEAD~1
    .venv/bin/python tools/ab_core.py /tmp/old . 1,120,5 16,60,3 64,40,2
"""

import importlib
import importlib.util
import os
import pathlib
import sys
import time
import types

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import bpy  # noqa: E402, F401  (mathutils needs bpy imported first)
import numpy as np  # noqa: E402

from bench.timing import grid_positions, wander_spiders  # noqa: E402
from tests import scenes  # noqa: E402


def load_core(tree: str, name: str) -> dict:
    """The ``world``, ``model`` and ``simulate`` modules of ``tree``'s simulation core, as package ``name``
    (the add-on's own ``__init__``, which registers Blender classes, is not run)."""
    pkg = os.path.join(os.path.abspath(tree), "arachnid_addon")
    top = types.ModuleType(name)
    top.__path__ = [pkg]
    sys.modules[name] = top
    spec = importlib.util.spec_from_file_location(name + ".sim", os.path.join(pkg, "sim", "__init__.py"),
                                                  submodule_search_locations=[os.path.join(pkg, "sim")])
    sim = importlib.util.module_from_spec(spec)
    sys.modules[name + ".sim"] = sim
    spec.loader.exec_module(sim)
    return {m: importlib.import_module(f"{name}.sim.{m}") for m in ("world", "model", "simulate")}


def _simulation(core: dict, world, count: int):
    spiders, starts = wander_spiders(world, 1.0, grid_positions(count, 2.5), model=core["model"])
    return core["simulate"].Simulation(world, spiders, starts, 24.0)


def compare(old: dict, new: dict, count: int, frames: int, runs: int) -> tuple[float, float, bool]:
    """(old, new) microseconds a spider-frame, the fastest of ``runs`` for each frame, and whether the walks
    ended with identical joint angles, origins and frames."""
    big = count > 16
    sc = scenes.noise_terrain(1.0, resolution=320 if big else 120, extent_S=64.0 if big else 24.0, amplitude_S=1.2)
    cores = (old, new)
    worlds = [c["world"].World.build(sc.vertices, sc.triangles) for c in cores]
    times = np.full((2, runs, frames - 1), np.inf)
    same = True
    for run in range(runs):
        sims = [_simulation(c, w, count) for c, w in zip(cores, worlds, strict=True)]
        for f in range(frames - 1):
            for k in ((0, 1) if (f + run) % 2 == 0 else (1, 0)):
                t = time.perf_counter()
                sims[k].advance()
                times[k, run, f] = time.perf_counter() - t
        same = same and all(np.array_equal(a.angles, b.angles) and np.array_equal(a.origin, b.origin)
                            and np.array_equal(a.frame, b.frame)
                            for a, b in zip(*[s.states for s in sims], strict=True))
    per = times.min(axis=1).sum(axis=1) / (count * (frames - 1)) * 1e6
    return float(per[0]), float(per[1]), same


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        sys.exit(__doc__)
    old, new = load_core(argv[0], "arachnid_old"), load_core(argv[1], "arachnid_new")
    for case in argv[2:] or ["1,120,5", "16,60,3"]:
        count, frames, runs = (int(x) for x in case.split(","))
        a, b, same = compare(old, new, count, frames, runs)
        print(f"{count} spider(s): old {a:.0f} us a spider-frame, new {b:.0f} us, new / old {b / a:.3f}; "
              f"identical at the end: {same}")


if __name__ == "__main__":
    main(sys.argv[1:])
