"""Train one completion stage: ``python train/train.py PRESET --data DIR --out RUN [--steps N ...]``.

The same entry point as ``diffav train`` (:mod:`diffav.cli.train_cmd`), kept as a script path for
torchrun: ``torchrun --nproc_per_node 2 train/train.py texture --data DIR --out RUN``.
"""

from __future__ import annotations

import sys

from diffav.cli.train_cmd import main, parse_overrides  # noqa: F401  (train_length.py imports parse_overrides from here)

if __name__ == "__main__":
    sys.exit(main())
