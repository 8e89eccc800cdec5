"""``diffav dataset build``: the completion dataset from a folder of registered scans
(``--mode scans``, the default), or the product dataset of generated photos put through the
photo job (``--mode product``, :mod:`diffav.data.dataset.product`).

``diffav.cli.main`` runs :func:`main` for ``diffav dataset build``;
``python -m diffav.cli.dataset_cmd --scans DIR --out DIR`` runs it standalone.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields
from typing import Literal

from diffav.cli.common import run_cli
from diffav.data.dataset.config import BuildConfig, RunOptions, parse_shard
from diffav.data.dataset.product import ProductConfig
from diffav.data.dataset.run import build_dataset, format_summary
from diffav.errors import InputError
from diffav.photo.product_data import build_product_dataset, format_product_summary


# The options are the fields of the library's BuildConfig (what is written) and RunOptions (how
# the build runs), so each one's help lives there; this class adds the folders.
@dataclass(frozen=True, kw_only=True)
class DatasetBuildConfig(RunOptions, BuildConfig):
    """Build the completion dataset: per subject, random frontal views (partial texture, segmentation and visibility in UV), orbit and segmentation views, and a manifest. A rerun resumes.

    Attributes:
        scans: folder of subject folders (scan.obj/.mtl/.png, gt_* maps, params.json written last); --mode scans only.
        out: output folder (manifest.jsonl, samples/, subjects/, contact/).
        shard: i/N: build the subjects (or samples) at positions i, i+N, ... of the sorted list.
        mode: 'scans' renders views of registered scans; 'product' photographs generated subjects and runs the photo job on each
            photo (its settings are the --product.* options; the scans-mode view options are not used).
        product: the product dataset's settings (--mode product).
    """

    scans: str = ""
    out: str = ""
    shard: str = "0/1"  # RunOptions holds the parsed (i, N); the command line spells it i/N
    mode: Literal["scans", "product"] = "scans"
    product: ProductConfig = field(default_factory=ProductConfig)

    def options(self, **overrides) -> tuple[BuildConfig, RunOptions]:
        """(BuildConfig, RunOptions), each checked; ``overrides`` replace BuildConfig fields."""
        build = BuildConfig(**{**{f.name: getattr(self, f.name) for f in fields(BuildConfig)}, **overrides})
        run = {f.name: getattr(self, f.name) for f in fields(RunOptions)}
        return build.validate(), RunOptions(**{**run, "shard": parse_shard(self.shard)}).validate()


def run_dataset_build(cfg: DatasetBuildConfig, **overrides) -> dict:
    """Build (or resume) the dataset; returns the summary (see
    :func:`diffav.data.dataset.run.build_dataset`). Options are checked before any work.

    Raises:
        InputError: a bad option, a missing or empty scan folder, an unwritable output folder.
    """
    if not cfg.out:
        raise InputError("give the output folder: diffav dataset build --out DIR")
    if cfg.mode == "product":
        if cfg.scans:
            raise InputError("--scans is not used by --mode product (it photographs generated subjects)")
        _, run = cfg.options(**overrides)
        return build_product_dataset(cfg.out, cfg.product.validate(), run)
    if not cfg.scans:
        raise InputError("give the scan folder: diffav dataset build --scans DIR --out DIR (or --mode product)")
    build, run = cfg.options(**overrides)
    return build_dataset(cfg.scans, cfg.out, build, run)


def dataset_build_command(cfg: DatasetBuildConfig) -> int:
    """Run the build and print the summary. Exit code 1 when a subject (sample) failed, else 0."""
    summary = run_dataset_build(cfg)
    if cfg.mode == "product":
        print(format_product_summary(summary))
        return 1 if summary["this_run"]["failed"] else 0

    print(format_summary(summary))
    return 1 if summary["subjects"]["failed"] else 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m diffav.cli.dataset_cmd``); errors as ``diffav`` prints them."""
    return run_cli(
        DatasetBuildConfig, dataset_build_command, argv, "diffav dataset build",
        "finished subjects are kept, rerun the same command to resume",
    )


if __name__ == "__main__":
    sys.exit(main())
