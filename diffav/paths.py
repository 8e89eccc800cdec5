"""Every asset path diffav uses resolves here. Environment overrides:

- ``DIFFAV_SCENES_DIR``: folder of scene presets (default: ``diffav/assets/scenes/``, package data,
  so an installed wheel has them too).
"""

from __future__ import annotations

import os
from pathlib import Path

from diffav.errors import MissingDependencyError

REPO_ROOT = Path(__file__).resolve().parents[1]


PACKAGE_DIR = Path(__file__).resolve().parent


def scenes_dir() -> Path:
    """Folder of the scene presets (``NAME.json``)."""
    return Path(os.environ.get("DIFFAV_SCENES_DIR", PACKAGE_DIR / "assets" / "scenes"))


def anny_data_dir() -> Path:
    """Anny's shipped assets (textures, poses, segmentation), inside its wheel."""
    import importlib.util

    spec = importlib.util.find_spec("anny")
    if spec is None or spec.origin is None:
        raise MissingDependencyError("the default body needs the 'anny' package: pip install anny")
    return Path(spec.origin).parent / "data"
