"""Shared fixtures: bpy imported with an isolated user folder, the built zip installed as a user would.

The environment variable must be set before bpy is imported, so this happens at import time. Pure core
tests need ``mathutils``, which only imports after ``bpy``.
"""

import os
import pathlib
import subprocess
import sys
import tempfile

USER_RESOURCES = tempfile.mkdtemp(prefix="arachnid-user-")
os.environ["BLENDER_USER_RESOURCES"] = USER_RESOURCES

import bpy  # noqa: E402  (must follow the environment set-up above)
import pytest  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
ADDON_MODULE = "bl_ext.user_default.arachnid"


@pytest.fixture(scope="session")
def addon_zip(tmp_path_factory) -> pathlib.Path:
    """The extension zip, built and validated once per test session by the same tool as ``make zip``."""
    out = tmp_path_factory.mktemp("zip")
    subprocess.run([sys.executable, str(ROOT / "tools" / "build_zip.py"), "--out", str(out)], check=True,
                   stdout=subprocess.DEVNULL)
    return out / "arachnid.zip"


@pytest.fixture(scope="session")
def installed_addon(addon_zip) -> str:
    """Install the built zip into the isolated user folder and enable it; returns the module name."""
    result = bpy.ops.extensions.package_install_files(filepath=str(addon_zip), repo="user_default",
                                                      enable_on_install=True)
    assert result == {"FINISHED"}, result
    assert ADDON_MODULE in bpy.context.preferences.addons, "the installed extension is not enabled"
    return ADDON_MODULE


@pytest.fixture()
def clean_scene():
    """An empty factory scene before and after the test."""
    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy.context.scene
    bpy.ops.wm.read_homefile(use_empty=True)


@pytest.fixture()
def addon(installed_addon, clean_scene):
    """The installed add-on in an empty scene: the fixture shell tests use."""
    return installed_addon
