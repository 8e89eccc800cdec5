"""``diffav dataset build``: the completion dataset from a folder of registered scans.

The lead's ``diffav/cli/main.py`` wires :class:`DatasetBuildConfig` in as a subcommand and calls
:func:`run_dataset_build`; ``python -m diffav.cli.dataset_cmd --scans DIR --out DIR`` runs it
standalone.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Literal


@dataclass
class DatasetBuildConfig:
    """Build the completion dataset: per subject, random frontal views (partial texture,
    segmentation and visibility in UV), orbit and segmentation views, and a manifest. A rerun resumes.

    Attributes:
        scans: folder of subject folders (scan.obj/.mtl/.png, gt_* maps, params.json written last).
        out: output folder (manifest.jsonl, samples/, subjects/, contact/).
        res: view width and height, pixels.
        uv_res: side of the partial texture, segmentation and visibility maps, texels.
        spp: path-tracing samples per pixel of the frontal views (orbit and segmentation views use a quarter).
        frontal: random, roughly frontal views per subject (yaw in [-90, 90] degrees); one sample each.
        orbit: views evenly spaced around the subject (for registration init).
        seg_views: views on two elevation rings (for segmentation projection).
        seed: seed of everything random; the same seed gives an identical manifest.
        corrupt: corrupt the IUV like DensePose (misalignment, uv jitter, part bleeding, dropouts)
            before the partial maps are taken.
        shard: i/N: build the subjects at positions i, i+N, ... of the sorted list.
        workers: processes on this machine (with --executor ray and no --address: CPUs of the local Ray cluster).
        executor: local (this machine) or ray.
        address: a Ray cluster to join (ray.init(address=...)); omit for a local one.
        resume: skip subjects already built with the same settings from the same inputs.
        progress: show a progress bar over subjects.
        contact_sheets: write contact/<subject>.png.
    """

    scans: str
    out: str
    res: int = 256
    uv_res: int = 256
    spp: int = 64
    frontal: int = 10
    orbit: int = 8
    seg_views: int = 20
    seed: int = 0
    corrupt: bool = False
    shard: str = "0/1"
    workers: int = 1
    executor: Literal["local", "ray"] = "local"
    address: str | None = None
    resume: bool = True
    progress: bool = True
    contact_sheets: bool = True


def build_options(cfg: DatasetBuildConfig, **overrides):
    """(BuildConfig, RunOptions) of a command config; ``overrides`` set BuildConfig fields that
    have no option (e.g. ``shading="albedo"``)."""
    from diffav.data.dataset.config import BuildConfig, RunOptions, parse_shard

    build = BuildConfig(
        res=cfg.res, uv_res=cfg.uv_res, spp=cfg.spp, frontal=cfg.frontal, orbit=cfg.orbit, seg_views=cfg.seg_views,
        seed=cfg.seed, corrupt=cfg.corrupt, contact_sheets=cfg.contact_sheets, **overrides,
    ).validate()
    run = RunOptions(
        shard=parse_shard(cfg.shard), workers=cfg.workers, executor=cfg.executor, address=cfg.address,
        resume=cfg.resume, progress=cfg.progress,
    ).validate()
    return build, run


def run_dataset_build(cfg: DatasetBuildConfig, **overrides) -> dict:
    """Build (or resume) the dataset; returns the summary (see
    :func:`diffav.data.dataset.run.build_dataset`). Options are checked before any work.

    Raises:
        InputError: a bad option, a missing or empty scan folder, an unwritable output folder.
    """
    from diffav.data.dataset.run import build_dataset

    build, run = build_options(cfg, **overrides)
    return build_dataset(cfg.scans, cfg.out, build, run)


def dataset_build_command(cfg: DatasetBuildConfig) -> int:
    """Run the build and print the summary. Exit code 1 when a subject failed, else 0."""
    from diffav.data.dataset.run import format_summary

    summary = run_dataset_build(cfg)
    print(format_summary(summary))
    return 1 if summary["subjects"]["failed"] else 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m diffav.cli.dataset_cmd``); errors as ``diffav`` prints them."""
    from diffav.cli.common import run_cli

    return run_cli(
        DatasetBuildConfig, dataset_build_command, argv, "diffav dataset build",
        "finished subjects are kept, rerun the same command to resume",
    )


if __name__ == "__main__":
    sys.exit(main())
