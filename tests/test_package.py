"""The shipped zip holds only what the add-on needs at run time."""

import zipfile


def test_the_zip_holds_only_the_add_on(addon_zip):
    names = zipfile.ZipFile(addon_zip).namelist()
    assert {"blender_manifest.toml", "LICENSE", "__init__.py"} <= set(names)
    stray = [n for n in names if n not in {"blender_manifest.toml", "LICENSE", "__init__.py"}
             and not (n.startswith("arachnid_addon/") and n.endswith(".py"))]
    assert not stray, f"not part of the add-on: {stray}"
    evaluation_only = [n for n in names if any(word in n for word in ("metrics", "readback", "evaluation", "fuzz"))]
    assert not evaluation_only, f"evaluation code shipped: {evaluation_only}"
