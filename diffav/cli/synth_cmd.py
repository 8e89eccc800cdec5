"""``diffav synth scans``: procedural clothed scans with exact ground truth (issue 3).

``diffav.cli.main`` runs :func:`main` for ``diffav synth scans``; it also runs on its own as
``python -m diffav.cli.synth_cmd``.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass

from diffav.cli.common import run_cli
from diffav.data.synth.config import PRESETS
from diffav.errors import InputError
from diffav.io.atomic import check_writable_dir


@dataclass
class SynthScansConfig:
    """Generate synthetic clothed scans: one folder per subject with the textured scan and its ground truth (texture, segmentation, displacement, registration). A rerun resumes.

    Attributes:
        n: number of subjects.
        seed: dataset seed; subject i depends on (seed, i) alone.
        out: output folder (subjects go to OUT/subject_{i:05d}/).
        start: index of the first subject (shards of one dataset: same seed, disjoint ranges).
        uv_res: size of the ground-truth UV maps (gt_texture, gt_segmentation, gt_displacement).
        texture_res: size of the scan's texture (scan.png).
        preset: distribution preset: default, or hard (more hard poses, looser clothes).
        resume: skip subjects already written with the same settings.
        progress: show a progress bar.
        preview: write preview.png (front and back render, texture, segmentation) per subject.
    """

    n: int = 10
    seed: int = 0
    out: str = "out/synth"
    start: int = 0
    uv_res: int = 512
    texture_res: int = 1024
    preset: str = "default"
    resume: bool = True
    progress: bool = True
    preview: bool = True

    def validate(self) -> SynthScansConfig:
        """Raise InputError (one line, naming the option) for a bad value or an unwritable
        output folder; return self."""
        if self.n < 0:
            raise InputError(f"--n must be >= 0, got {self.n}")
        if self.start < 0:
            raise InputError(f"--start must be >= 0, got {self.start}")
        if self.start + self.n > 100000:
            raise InputError(f"subject indices go up to 99999 (subject_{{i:05d}}), got start {self.start} + n {self.n}")
        for name in ("uv_res", "texture_res"):
            res = getattr(self, name)
            if not 16 <= res <= 8192:
                raise InputError(f"--{name.replace('_', '-')} must be in [16, 8192], got {res}")
        if self.preset not in PRESETS:
            raise InputError(f"unknown --preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        check_writable_dir(self.out)
        return self


def run_synth_scans(cfg: SynthScansConfig) -> dict:
    """Generate the subjects; returns the summary of
    :func:`diffav.data.synth.generate.generate_scans` (generated, skipped, failed, seconds).

    Raises:
        InputError: a bad option or an unwritable output folder (nothing is written then).
    """
    from diffav.data.synth.generate import generate_scans

    kw = asdict(cfg.validate())  # the fields are generate_scans' keywords
    return generate_scans(kw.pop("out"), kw.pop("n"), **kw)


def format_summary(summary: dict) -> str:
    per = summary.get("seconds_per_subject")
    line = (
        f"synth: {summary['generated']} generated, {summary['skipped']} skipped, {len(summary['failed'])} failed "
        f"of {summary['requested']} in {summary['seconds']:.1f} s"
        + (f" ({per:.1f} s per subject)" if per else "")
        + f" -> {summary['out']}"
    )
    if summary["failed"]:
        line += "\nfailed: " + ", ".join(summary["failed"])
    return line


def synth_scans_command(cfg: SynthScansConfig) -> int:
    """Generate and print the summary. Exit code 1 when a subject failed, else 0."""
    summary = run_synth_scans(cfg)
    print(format_summary(summary))
    return 1 if summary["failed"] else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m diffav.cli.synth_cmd [--n N --seed S --out DIR ...]``: exit 0 when every
    subject was written, 1 when some failed, 2 on bad options."""
    return run_cli(
        SynthScansConfig, synth_scans_command, argv, "diffav synth scans",
        "finished subjects are kept, rerun the same command to resume",
    )


if __name__ == "__main__":
    sys.exit(main())
