"""Build the installable extension zip with the CLI that ships inside the bpy wheel, then validate it.

Usage: ``python tools/build_zip.py --out out`` writes ``out/arachnid.zip``. Exits non-zero when
the build or the validation (tags checked against Blender's own list) fails.
"""

import argparse
import importlib.util
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def bpy_scripts_dir() -> pathlib.Path:
    """The ``<version>/scripts`` folder of the installed bpy wheel, found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("bpy is not installed in this Python: run `make test` or `make demo` to set up .venv")
    pkg = pathlib.Path(next(iter(spec.submodule_search_locations)))
    found = sorted(pkg.glob("[0-9]*.[0-9]*/scripts"))
    if not found:
        sys.exit(f"no <version>/scripts folder inside {pkg}")
    return found[-1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out", help="output folder (created if missing)")
    args = parser.parse_args()
    out = (ROOT / args.out).resolve() if not pathlib.Path(args.out).is_absolute() else pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scripts = bpy_scripts_dir()
    cli = scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    tags = scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    zip_path = out / "arachnid.zip"
    zip_path.unlink(missing_ok=True)
    build = [sys.executable, str(cli), "build", "--source-dir", str(ROOT), "--output-filepath", str(zip_path)]
    if tags.exists():
        build += ["--valid-tags", str(tags)]
    subprocess.run(build, check=True)
    validate = [sys.executable, str(cli), "validate", str(zip_path)]
    if tags.exists():
        validate += ["--valid-tags", str(tags)]
    subprocess.run(validate, check=True)
    print(f"built and validated {zip_path.relative_to(ROOT) if zip_path.is_relative_to(ROOT) else zip_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
