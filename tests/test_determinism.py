"""The same scene bakes the same keys in any process: ties between triangles (a pole shared by 48, a cube's
corner, a grid vertex) and the order Blender lists a mesh's triangles in do not change the walk."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _digests(addon_zip) -> list[str]:
    out = subprocess.run([sys.executable, str(ROOT / "tests" / "bake_digest.py"), str(addon_zip)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return [line for line in out.stdout.splitlines() if line.startswith("DIGEST")]


def test_every_key_is_the_same_in_two_fresh_processes(addon_zip):
    first, second = _digests(addon_zip), _digests(addon_zip)
    assert len(first) == 3
    assert first == second, f"{first} != {second}"
