"""The natural range of the garment-consistency score: what the ground truths themselves score.

:func:`diffav.completion.consistency.garment_consistency` compares, per garment label, the colours
of the texels a photo saw with those it did not. A generated subject's own ground-truth texture is
not perfectly consistent either (front-only prints, stripes, an open jacket over a shirt), so this
script measures the score on ground truths, which is what :data:`~diffav.completion.consistency.NATURAL_RANGE`
and the module docstring's table record. Per subject ``--first`` .. ``--first + --subjects - 1`` of
``--seed`` (:func:`diffav.data.synth.generate.generate_subject`, ``--preset``):

- texture and segmentation: the subject's ``gt_texture`` and ``segmentation`` at ``--res``
  (generated with ``uv_res=--res``, ``texture_res=--texture-res``; 512 reproduces the table);
- seen: the texels a yaw-0 ``--view``² view sees, exactly: the scan's surface pass (Mitsuba, one
  ray per pixel centre; the camera of :func:`diffav.photo.synthetic.synthetic_photo`) splatted
  to UV as the dataset builder does (:func:`diffav.data.dataset.partial.splat_mask` with
  erode 1 and its depth-edge rule, then :func:`~diffav.data.dataset.partial.partial_maps`);
- layout: the body's UV layout at ``--res`` (:func:`diffav.data.dataset.builder.body_uv_info`);
- score: ``garment_consistency(gt_texture / 255, segmentation, seen, layout, min_texels)`` with
  the spread floor ``--floor`` (``garment_consistency``'s ``spread_floor``).

Prints the seen share of the layout and the table of the module docstring (per label: subjects
scored, min / median / max of delta_e and of spread); ``--json`` writes the table as a
``NATURAL_RANGE``-shaped dict ``{label: {"delta_e": [min, median, max], "spread": [...]}}``,
rounded to 2 decimals. Deterministic (no sampling anywhere). About 20 s for the 12 default subjects (2 cores):

    .venv/bin/python eval/consistency_range.py [--seed 0] [--first 0] [--subjects 12] [--res 128]
        [--texture-res 512] [--view 384] [--floor 1.0] [--min-texels 50] [--preset default]
        [--json eval_out/consistency_range.json]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))


def frontal_seen(subj, view: int, res: int) -> np.ndarray:
    """(res, res) bool: the texels of the subject's scan that a yaw-0 ``view``² photo camera sees."""
    from bench_photo import scan_mesh  # the scan as synthetic_photo renders it

    from diffav.data.dataset.partial import partial_maps, splat_mask
    from diffav.io.mesh import bounds
    from diffav.photo.flat import FlatView
    from diffav.render.camera import orbit_camera
    from diffav.render.framing import FRONTAL_MARGIN, ORBIT_ELEVATION, framing
    from diffav.render.passes import render_surface

    mesh = scan_mesh(SimpleNamespace(subject=subj))
    rig = replace(framing(*bounds([mesh]), fov=40.0), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    surf = render_surface(FlatView([mesh], orbit_camera(math.radians(0.0), view, view, rig, "photo"), spp=1).rs)
    rgb = np.zeros(surf.mask.shape + (3,), np.float32)  # only the visibility is used
    keep = splat_mask(surf.mask, surf.depth, erode=1)
    return partial_maps(rgb, surf.uv, keep, surf.segmentation.astype(np.int32), res).visibility


def measure(args) -> tuple[dict[str, list[dict]], list[float]]:
    """Per label, the scores of the subjects where it was scored; and each subject's seen share."""
    from tqdm import tqdm

    from diffav.body import default_body
    from diffav.completion import consistency
    from diffav.data.dataset.builder import body_uv_info
    from diffav.data.dataset.partial import coverage
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject

    body, cfg = default_body(), get_preset(args.preset)
    layout = body_uv_info(args.res).layout
    scores: dict[str, list[dict]] = {n: [] for n in consistency.SCORED_LABELS}
    shares: list[float] = []
    for i in tqdm(range(args.first, args.first + args.subjects), desc="consistency_range", unit="subject"):
        subj = generate_subject(body, args.seed, i, cfg, uv_res=args.res, texture_res=args.texture_res)
        seen = frontal_seen(subj, args.view, args.res)
        shares.append(coverage(seen, layout))
        r = consistency.garment_consistency(subj.gt_texture / 255.0, subj.segmentation, seen, layout,
                                            min_texels=args.min_texels, spread_floor=args.floor)
        for name, s in r["labels"].items():
            scores[name].append(s)
    return scores, shares


def summary(scores: dict[str, list[dict]]) -> dict[str, dict[str, tuple[float, float, float]]]:
    """``NATURAL_RANGE``-shaped: {label: {"delta_e": (min, median, max), "spread": (...)}}."""
    out = {}
    for name, rows in scores.items():
        if rows:
            out[name] = {k: tuple(round(float(f(np.array([r[k] for r in rows]))), 2) for f in (np.min, np.median, np.max))
                         for k in ("delta_e", "spread")}
    return out


def table(scores: dict[str, list[dict]], rng: dict) -> str:
    """The module docstring's table."""
    lines = [f"{'label':<7}{'n':<4}{'delta_e min / median / max':<29}spread min / median / max"]
    for name, r in rng.items():
        de, sp = (" / ".join(f"{v:.2f}" for v in r[k]) for k in ("delta_e", "spread"))
        lines.append(f"{name:<7}{len(scores[name]):<4}{de:<29}{sp}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from diffav.completion.consistency import SPREAD_FLOOR

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--first", type=int, default=0, help="first subject index")
    ap.add_argument("--subjects", type=int, default=12, help="number of subjects")
    ap.add_argument("--preset", default="default", help="synth preset")
    ap.add_argument("--res", type=int, default=128, help="UV resolution of texture, segmentation and seen map")
    ap.add_argument("--texture-res", type=int, default=512, help="scan texture the gt_texture is resized from")
    ap.add_argument("--view", type=int, default=384, help="side of the frontal view, pixels")
    ap.add_argument("--floor", type=float, default=SPREAD_FLOOR, help="spread floor (default: the module's SPREAD_FLOOR)")
    ap.add_argument("--min-texels", type=int, default=50)
    ap.add_argument("--json", type=Path, default=None, help="write the per-label (min, median, max) here")
    args = ap.parse_args(argv)

    scores, shares = measure(args)
    rng = summary(scores)
    print(f"seed {args.seed}, subjects {args.first}-{args.first + args.subjects - 1} ({args.preset}), {args.res}² "
          f"(texture {args.texture_res}²), yaw-0 {args.view}² view, floor {args.floor:g}, min_texels {args.min_texels}")
    print(f"seen: {100 * np.mean(shares):.0f} % of the layout (mean; {100 * min(shares):.1f}-{100 * max(shares):.1f} %)")
    print(table(scores, rng))
    if args.json:
        from diffav.io.atomic import write_json

        args.json.parent.mkdir(parents=True, exist_ok=True)
        print(f"wrote {write_json(args.json, rng)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
