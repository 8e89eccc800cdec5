"""``diffav train STAGE --data DIR --out RUN [--config PRESET]``: forwards to ``train/train.py``.

The training entry points and presets live in the source tree's ``train/`` folder (as in
nerfstudio and pix2pix), not in the installed package; this command finds them there.
"""

from __future__ import annotations

import importlib.util
import sys

from diffav.paths import REPO_ROOT


def main(argv: list[str] | None = None) -> int:
    path = REPO_ROOT / "train" / "train.py"
    if not path.is_file():
        print(f"diffav: error: 'diffav train' needs the training entry points of a source checkout; {path} not found "
              "(clone the repository and install it with pip install -e .)", file=sys.stderr)
        return 2
    spec = importlib.util.spec_from_file_location("diffav_train_entry", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(argv)
