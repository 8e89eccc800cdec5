"""Write the bytecode (``__pycache__/*.pyc``) of every package diffav's commands import.

Why: the Makefile installs with ``pip --no-compile`` (byte-compiling all of jax, TensorBoard and
the rest cost about 1.5 min of a fresh ``make demo``), and where ``PYTHONDONTWRITEBYTECODE`` is
set (many container images set it; this machine does), Python never writes the bytecode itself,
so every command compiled some 2,300 modules from source again: about 3-6 s of each
``diffav`` command on 2 cores. This compiles only the packages the commands load: the modules a
command imports, and the rest of their top-level packages (for what they import lazily).

``make setup`` runs it once per install (a stamp in the venv); rerunning it is cheap, since
compileall skips up-to-date files. Usage: ``python tools/precompile.py [--list]``.
"""

from __future__ import annotations

import compileall
import importlib
import os
import re
import sys
import sysconfig
import time
from pathlib import Path

# What the commands import at their start and on their main paths (the photo job, the demo, the
# edits, rendering, training); each pulls in its own dependencies.
MODULES = (
    "diffav.cli.main", "diffav.cli.avatar_cmd", "diffav.cli.edit_cmd", "diffav.cli.train_cmd",
    "diffav.photo.pipeline", "diffav.photo.detect", "diffav.photo.refine", "diffav.edit.ops", "diffav.edit.writer",
    "diffav.demo", "diffav.render_job", "diffav.body.anny_body", "diffav.completion.model", "diffav.completion.training",
    "diffav.avatar.export", "diffav.data.synth", "diffav.data.dataset",
    "torch", "mitsuba", "drjit", "anny", "trimesh", "cv2", "scipy.spatial", "scipy.ndimage", "safetensors.torch",
    "tyro", "PIL.Image", "imageio", "tqdm", "roma", "warp", "mediapipe.python.solutions.pose",
)
# Packages too large to compile whole for the few modules a command needs: only what was imported.
IMPORTED_ONLY = {"mediapipe", "jax", "jaxlib", "tensorflow", "tensorboard", "matplotlib", "google"}


def _site_roots() -> list[Path]:
    paths = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    return [Path(p).resolve() for p in paths]


def targets() -> tuple[list[Path], list[Path]]:
    """(package folders to compile whole, single module files) under site-packages and diffav."""
    for name in MODULES:
        try:
            importlib.import_module(name)
        except Exception as exc:  # an optional extra that is not installed: nothing to compile
            print(f"precompile: skipped {name} ({type(exc).__name__})", file=sys.stderr)
    roots = _site_roots() + [Path(__file__).resolve().parents[1]]
    here = Path(__file__).resolve()
    folders: set[Path] = set()
    files: set[Path] = set()
    for mod in list(sys.modules.values()):
        f = getattr(mod, "__file__", None)
        if not f or not f.endswith(".py"):
            continue
        path = Path(f).resolve()
        if path.parent == here.parent:  # tools/ itself
            continue
        root = next((r for r in roots if r in path.parents), None)
        if root is None:
            continue
        top = path.relative_to(root).parts[0]
        if top in IMPORTED_ONLY or top.endswith(".py"):
            files.add(path)
        else:
            folders.add(root / top)
    return sorted(folders), sorted(files)


def main(argv: list[str]) -> int:
    t0 = time.perf_counter()
    folders, files = targets()
    if "--list" in argv:
        for f in folders:
            print(f)
        print(f"{len(files)} single modules")
        return 0
    # A package may ship files for newer Pythons (torch's py312 test intrinsics): they cannot be
    # imported here either, so a file that does not compile is skipped, as pip's own compile does.
    for folder in folders:  # quiet=2: not even errors
        compileall.compile_dir(folder, quiet=2, workers=os.cpu_count() or 1, rx=_TESTS)
    for f in files:
        compileall.compile_file(f, quiet=2)
    print(f"precompile: {len(folders)} packages and {len(files)} modules in {time.perf_counter() - t0:.1f} s")
    return 0


# compileall's ``rx``: skip the packages' own test suites, which nothing imports.
_TESTS = re.compile(r"[/\\]tests?[/\\]")

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
