"""``diffav avatar PHOTO --out DIR``: one photo of a person in, a textured, animatable avatar out.
``diffav avatar A.jpg B.jpg ... --out DIR``: each into ``DIR/<stem>``, in one process (see
:mod:`diffav.photo.batch`: the imports, models and kernels are loaded once; a rerun skips what
is finished).

``diffav.cli.main`` runs :func:`main` for the ``avatar`` command (its MODULES table); it also
runs on its own as ``python -m diffav.cli.avatar_cmd``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields
from typing import Annotated, Literal

import tyro

from diffav.cli.common import run_cli
from diffav.completion.methods import BASELINE_COMPLETIONS, LEARNT_COMPLETIONS
from diffav.errors import InputError
from diffav.io.atomic import check_writable_dir
from diffav.photo.batch import batch_configs, run_batch_parallel, write_batch_summary
from diffav.photo.inputs import check_photo_file
from diffav.photo.pipeline import PhotoAvatarConfig, format_summary, run_photo_avatar

# --completion's choices, from where the methods are declared (completion.methods): the
# networks' and the baselines', spelt with dashes; the underscore spelling the job has always
# accepted too (mean_part), last.
COMPLETION_CHOICES: tuple[str, ...] = (
    *LEARNT_COMPLETIONS,
    *(c.replace("_", "-") for c in BASELINE_COMPLETIONS),
    *(c for c in BASELINE_COMPLETIONS if "_" in c),
)
_COMPLETION_HELP = (
    "how the texture and segmentation are completed: guided (the default: the networks' labels with the "
    "long-sleeve and hair rules, the photo brought per garment to the networks' brightness, and the structural "
    "prior's colours), model (the networks as they are), learned (the structural prior corrected by the "
    "texture_residual network; off by default), or a baseline through the very same job: mirror (the body's 3D "
    "reflections), telea (inpainting in UV), mean-part (each body part's mean colour, majority label) or prior "
    "(the structural prior on the networks' segmentation). The displacement network always predicts the "
    "clothing from the segmentation chosen."
)


@dataclass
class AvatarCommand(PhotoAvatarConfig):
    """Build a textured, animatable avatar from one photo: fit body and camera, complete the 360-degree texture, segmentation and clothing displacement, export GLB/OBJ, check the re-render, animate. Several photos run in one process, each into OUT/<its stem>."""

    photos: Annotated[tuple[str, ...], tyro.conf.Positional, tyro.conf.arg(
        metavar="PHOTO [PHOTO ...]",
        help="the photo (JPEG or PNG, RGBA too); several: each into OUT/<its stem>, in one process, "
             "skipping those finished already.")] = ()
    photo: Annotated[str, tyro.conf.Suppress] = ""  # the job's own, set from ``photos`` (job_config)
    # The job's field as a choice, so the help lists the methods (the job checks any string).
    completion: Annotated[Literal[COMPLETION_CHOICES], tyro.conf.arg(help=_COMPLETION_HELP)] = "guided"  # type: ignore[valid-type]
    jobs: Annotated[int, tyro.conf.arg(help="several photos: how many run at once, each in its own process (2 on 2 cores: "
                                            "about 1.5x the photos per hour of a process per photo; memory: about 1 GB each).")] = 1


def job_config(cmd: AvatarCommand, photo: str) -> PhotoAvatarConfig:
    """The job's own config of one photo: the command's options, without ``photos``."""
    return PhotoAvatarConfig(**{**{f.name: getattr(cmd, f.name) for f in fields(PhotoAvatarConfig)}, "photo": photo})


def avatar_command(cmd: AvatarCommand) -> int:
    if isinstance(cmd.jobs, bool) or not isinstance(cmd.jobs, int) or cmd.jobs < 1:
        raise InputError(f"--jobs must be a positive integer, got {cmd.jobs!r}")
    photos = list(cmd.photos)
    _check_files_first(cmd.out, photos)
    if len(photos) <= 1:  # one photo: into --out itself, as always
        print(format_summary(run_photo_avatar(job_config(cmd, photos[0] if photos else ""))))
        return 0
    return _batch(cmd, photos)


def _check_files_first(out: str, photos: list[str]) -> None:
    """A bad --out or a missing or unreadable photo: one line now, before any option's check
    can import torch (a --completion baseline's does) and before the job's bar is drawn."""
    check_writable_dir(out)
    for p in photos:
        check_photo_file(p)


def _batch(cmd: AvatarCommand, photos: list[str]) -> int:
    import time

    t0 = time.perf_counter()
    cfgs = batch_configs(job_config(cmd, photos[0]), photos)  # every check before any work
    counts = {"done": 0, "skipped": 0, "failed": 0}
    # One photo at a time shows each job's own stage bar; several at once (their bars off), one
    # bar over the photos.
    from tqdm import tqdm

    bar = tqdm(total=len(cfgs), desc="avatar", unit="photo", disable=not (cmd.progress and cmd.jobs > 1 and len(cfgs) > 1))

    def show(item):
        counts[item.status] += 1
        if item.status == "done":
            bar.write(format_summary(item.report))
        elif item.status == "skipped":
            bar.write(f"avatar: {item.cfg.photo}: finished already in {item.cfg.out} (same settings), skipped")
        else:
            bar.write(f"diffav: error: {item.error}", file=sys.stderr)
        bar.update(1)

    try:
        items = list(run_batch_parallel(cfgs, cmd.jobs, show))
    finally:
        bar.close()
    order = {p: k for k, p in enumerate(photos)}  # the items come as they finish
    paths = write_batch_summary(cmd.out, sorted(items, key=lambda i: order[i.cfg.photo]))
    print(f"avatar: {len(cfgs)} photos: {counts['done']} written, {counts['skipped']} skipped, {counts['failed']} failed; "
          f"{time.perf_counter() - t0:.1f} s -> {cmd.out} ({', '.join(p.name for p in paths.values())})")
    return 2 if counts["failed"] else 0


def main(argv: list[str] | None = None) -> int:
    """Exit 0 when the avatar was written, 2 on bad input (one line), 1 on a system error."""
    return run_cli(AvatarCommand, avatar_command, argv, "diffav avatar", "rerun the same command to start again")


if __name__ == "__main__":
    sys.exit(main())
