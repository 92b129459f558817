"""A slice of the fuzz harness (``bench/fuzz.py``) in the suite: random scenes baked through the installed zip.

Each case comes from ``(SEED, index)`` alone; the scene kind cycles with the index, so the slice holds every
kind (planes, noisy grids, cubes, rooms, spheres inside and out, cylinders, tori, clusters, degenerate meshes)
several times, with random spans 1 mm .. 3 m, transforms, settings, targets and frame ranges. A case fails on an
escaped exception, a non-finite key, a refused bake that changed the scene, a bake slower than
``fuzz.SLOW_S`` or a ``bake_clear`` that leaves something behind. The full run (500 cases, each in a worker
process with a wall and memory limit) is ``.venv/bin/python bench/fuzz.py --cases 500 --seed 0 --out out/fuzz``;
a failing case here is reproduced with the command in its message.
"""

import json

import pytest

from bench import fuzz

SEED = 0
CASES = range(40)


def test_the_generator_covers_the_issue_ranges_and_is_reproducible():
    specs = [fuzz.make_spec(SEED, i) for i in range(500)]
    spans = [s["span"] for s in specs]
    assert min(spans) < 0.002 and max(spans) > 2.5 and all(1e-3 <= v <= 3.0 for v in spans)
    assert max(s["size"] for s in specs) > 90.0
    assert {s["kind"] for s in specs} == set(fuzz.KINDS)
    assert {s["target"]["mode"] for s in specs} >= {"none", "near", "far", "object", "keyed", "keyed_parent"}
    scales = {o["transform"]["scale_kind"] for s in specs for o in s["objects"]}
    assert {"nonuniform", "mirrored", "flat"} <= scales
    assert any(s["frame_end"] - s["frame_start"] >= 50 for s in specs)
    assert fuzz.make_spec(SEED, 7) == json.loads(json.dumps(fuzz.make_spec(SEED, 7)))  # (seed, index) alone
    assert fuzz.make_spec(SEED, 7) != fuzz.make_spec(SEED + 1, 7)


@pytest.mark.parametrize("index", CASES)
def test_fuzz_case(addon, index):
    spec = fuzz.make_spec(SEED, index)
    res = fuzz.run_case(spec, timeout=fuzz.HARD_TIMEOUT_S)
    failures = "\n".join(f"  {f['kind']}: {f['detail']} {f.get('where', '')}" for f in res["failures"])
    assert not res["failures"], (f"fuzz case {index} ({res['status']}): {res['describe']}\n{failures}\n"
                                 f"repro: {fuzz.repro_command(spec)}")
