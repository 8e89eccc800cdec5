"""Train one completion stage: ``python train/train.py STAGE --data DIR --out RUN [--config PRESET]``.

The same entry point as ``diffav train`` (:mod:`diffav.cli.train_cmd`), kept as a script path for
torchrun: ``torchrun --nproc_per_node 2 train/train.py texture --data DIR --out RUN``.
"""

from __future__ import annotations

import sys

from diffav.cli.train_cmd import build_parser, main, parse_overrides  # noqa: F401  (tests import them from here)

if __name__ == "__main__":
    sys.exit(main())
