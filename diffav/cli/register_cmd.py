"""``diffav register SCAN --out DIR``: register a scan to the body model (issue 5).

``diffav.cli.main`` runs :func:`main` for the ``register`` command (its MODULES table); it also
runs on its own as ``python -m diffav.cli.register_cmd``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Annotated

import tyro

from diffav.cli.common import run_cli
from diffav.errors import InputError
from diffav.registration.pipeline import RegisterConfig, register_scan

_SCAN_HELP = "the scan: any mesh trimesh reads (OBJ+MTL with a texture, PLY with vertex colours, GLB)."


@dataclass
class RegisterCommand(RegisterConfig):
    """Register a scan to the body model (keypoint initialisation, non-rigid fit, Mitsuba refinement), bake its texture, displacement and segmentation into UV, and write a subject folder that 'diffav dataset build' reads like a generated one."""

    scan: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="SCAN", help=_SCAN_HELP)]


def format_summary(result) -> str:
    r = result.report
    m = r["metrics"]
    s2r = m["scan_to_registration"]
    lines = [
        (f"register: {r['input']['scan']} -> {r['id']} in {r['seconds_total']:.1f} s "
         f"(units {r['input']['units']}, up {r['input']['up']}, keypoints in {r['input']['keypoint_views_found']} views)"),
        (f"scan-to-registration: mean {s2r['mean_mm']:.2f} mm, p95 {s2r['p95_mm']:.2f} mm "
         f"(before refinement {m['scan_to_registration_before_refinement']['mean_mm']:.2f} mm)"),
    ]
    if r["input"].get("segmentation_labels"):
        lines.append(f"segmentation labels: {r['input']['segmentation_source']} ({r['input']['segmentation_labels']})")
    gt = m.get("ground_truth")
    if gt:
        extra = [f"vertex-to-vertex {gt['vertex_to_vertex']['mean_mm']:.1f} mm"]
        if "texture_psnr_db" in gt:
            extra.append(f"texture PSNR {gt['texture_psnr_db']:.1f} dB")
        if "segmentation_miou" in gt:
            extra.append(f"segmentation mIoU {gt['segmentation_miou']:.3f}")
        if "scan_face_label_miou" in gt:
            extra.append(f"per-face label mIoU {gt['scan_face_label_miou']:.3f}")
        lines.append("against the ground truth: " + ", ".join(extra))
    for what, why in r["skipped"].items():
        lines.append(f"skipped {what}: {why}")
    return "\n".join(lines)


def register_command(cfg: RegisterConfig) -> int:
    if not cfg.scan:
        raise InputError("give the scan to register: diffav register SCAN --out DIR")
    print(format_summary(register_scan(cfg)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m diffav.cli.register_cmd SCAN --out DIR [...]``: exit 0 on success, 2 on bad
    input (one line naming the problem)."""
    return run_cli(RegisterCommand, register_command, argv, "diffav register", "rerun the same command to start again")


if __name__ == "__main__":
    sys.exit(main())
