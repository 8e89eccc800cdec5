"""Benchmark of ``diffav edit`` (issue 14): the time of each edit, as a user runs it (the whole
command, a fresh process) and inside a process that has the models loaded; what each edit keeps
and changes, on generated subjects whose ground truth is known; the README's pictures.

    python eval/bench_edit.py [--pairs 4] [--figures docs] [--out BENCHMARKS.md] [--json scores.json]

Subjects are seed 29 of the generator (held out from every network's training). Avatar folders
are written from the ground truth (completed maps = truth, partial maps = what a frontal camera
sees), so the numbers measure the edits, not the completion of a photo.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "eval"))

from bench_render import append_section, machine, section_text  # noqa: E402

SEED = 29


def _stats(xs) -> str:
    return f"{statistics.median(xs):.3f} (min {min(xs):.3f}, max {max(xs):.3f})"


def _cli(args: list[str]) -> float:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "diffav.cli.main", "edit", *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"diffav edit {' '.join(args)} failed: {r.stderr.strip()}")
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=4, help="subject pairs (A, B) = (2k, 2k+1); at least 2")
    ap.add_argument("--cli-runs", type=int, default=2, help="whole-command runs per edit")
    ap.add_argument("--figures", default=None, help="write the README pictures into this folder")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--json", default=None, help="also write every score and time here")
    ap.add_argument("--work", default=None, help="folder for the avatars (default: a temporary one)")
    args = ap.parse_args()

    import torch

    from diffav.body import default_body
    from diffav.completion.model import Completer
    from diffav.core.labels import GARMENT_LABELS
    from diffav.edit.evaluate import length_pair_scores
    from diffav.edit.folder import read_avatar
    from diffav.edit.ops import length_edit, load_length_model, swap_edit, texture_edit
    from diffav.edit.synthetic import synthetic_avatar, write_synthetic_avatar

    upper = GARMENT_LABELS.index("upper")
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_edit_"))
    body, completer, length_model = default_body(), Completer.load(), load_length_model()
    n = 2 * args.pairs
    subs = [write_synthetic_avatar(work / f"av{i}", body, completer, SEED, i) for i in range(n)]
    sample = _checker()
    sample_path = work / "sample.png"
    from diffav.io.images import write_png

    write_png(sample_path, sample)

    # ---------------------------------------------------------------- in-process edits and checks
    t_edit = {"texture": [], "swap": [], "length": []}
    outside_same, swap_same, cut_err = [], [], []
    scores = []
    for k in range(args.pairs):
        a, b = subs[2 * k], subs[2 * k + 1]
        ma, mb = read_avatar(a.folder), read_avatar(b.folder)
        t = time.perf_counter()
        r = texture_edit(ma, "upper", sample, 0.12, completer, body)
        t_edit["texture"].append(time.perf_counter() - t)
        outside_same.append(float(np.all(r.maps.texture[~r.changed] == ma.texture[~r.changed], axis=-1).mean()))
        t = time.perf_counter()
        r = swap_edit(ma, mb, "upper", completer)
        t_edit["swap"].append(time.perf_counter() - t)
        un = (ma.segmentation != upper) & (r.maps.segmentation != upper)
        swap_same.append(float(np.all(r.maps.texture[un] == ma.texture[un], axis=-1).mean()))
        from diffav.edit.length import limb_texels

        arms = limb_texels(body, ma.uv_res).arm_zone
        cut_err.append(abs(float((r.maps.segmentation[arms] == upper).mean() - (mb.segmentation[arms] == upper).mean())))
        t = time.perf_counter()
        length_edit(ma, min(b.lengths[0], 1.0), min(b.lengths[1], 1.0), completer, length_model, body)
        t_edit["length"].append(time.perf_counter() - t)
        for x, y, idx in ((a, b, 2 * k), (b, a, 2 * k + 1)):
            truth = synthetic_avatar(body, completer, SEED, idx, lengths=(min(y.lengths[0], 1.0), min(y.lengths[1], 1.0)))
            scores.append(length_pair_scores(body, completer, length_model, x, y, truth))

    # ---------------------------------------------------------------- whole commands
    # Subject 0 wears a long-sleeved jacket and shorts, subject 3 short sleeves: the swap shows B's cut.
    a, b = subs[0].folder, subs[3].folder
    cli = {"texture": [], "swap": [], "length": []}
    for i in range(args.cli_runs):
        cli["texture"].append(_cli(["texture", str(a), "--garment", "upper", "--sample", str(sample_path), "--scale", "0.12", "--out", str(work / f"t{i}")]))
        cli["swap"].append(_cli(["swap", str(a), str(b), "--garment", "upper", "--out", str(work / f"s{i}")]))
        cli["length"].append(_cli(["length", str(a), "--sleeve", "0.3", "--legs", "1.0", "--out", str(work / f"l{i}")]))
    timings = {e: json.loads((work / f"{e[0]}0" / "edit.json").read_text())["timings_s"] for e in cli}

    if args.figures:
        _figures(Path(args.figures), work, subs)

    def agg(key, sub):
        return [s[key][sub] for s in scores]

    threads = torch.get_num_threads()
    rows = []
    for e in ("texture", "swap", "length"):
        rows.append((f"diffav edit {e}: whole command (fresh process: imports, body and model load, edit, export, 12-view turntable, report)",
                     f"{args.cli_runs} runs, subjects 0 (and 3), defaults (views 12, res 192, spp 4)", f"{_stats(cli[e])} s", "< 10 s",
                     "yes" if statistics.median(cli[e]) < 10 else "no"))
        rows.append((f"diffav edit {e}: stage times of one command", "first run", ", ".join(f"{k} {v:.2f} s" for k, v in timings[e].items()), "", ""))
        rows.append((f"diffav edit {e}: the edit itself, models loaded", f"{args.pairs} subjects, torch {threads} threads", f"{_stats(t_edit[e])} s", "", ""))
    rows.append(("texture edit: texels outside the garment unchanged (texture.png)", f"{args.pairs} subjects", f"{min(outside_same):.4%} (min)", "100%",
                 "yes" if min(outside_same) == 1 else "no"))
    rows.append(("swap: A's texels outside its old and new garment unchanged", f"{args.pairs} pairs", f"{min(swap_same):.4%} (min)", "100%",
                 "yes" if min(swap_same) == 1 else "no"))
    rows.append(("swap: B's cut, |upper share of A's arm zone - B's|", f"{args.pairs} pairs", _stats(cut_err), "", ""))
    m_arms, m_legs = agg("vs_b", "arms"), agg("vs_b", "legs")
    both = min(min(m_arms), min(m_legs))
    rows.append(("length edit to B's lengths: IoU of the covered (not skin) texels of the arms / legs vs B's truth",
                 f"{len(scores)} edits (both ways of {args.pairs} pairs)", f"arms {_stats(m_arms)}, legs {_stats(m_legs)}", ">= 0.85",
                 "yes" if both >= 0.85 else f"no (min {both:.3f})"))
    rows.append(("length edit: garment-label IoU (upper on arms / lower on legs) vs B's truth", "same",
                 f"arms {_stats(agg('vs_b', 'arms_garment'))}, legs {_stats(agg('vs_b', 'legs_garment'))}", "", ""))
    rows.append(("length edit: covered IoU vs A's own outfit regenerated at B's lengths", "same",
                 f"arms {_stats(agg('vs_a_at_b', 'arms'))}, legs {_stats(agg('vs_a_at_b', 'legs'))}", "", ""))
    rows.append(("length edit: repainted texels' mean abs sRGB error vs A's outfit at B's lengths, colour-matched / network alone", "same",
                 f"{_stats(agg('texture_l1', 'colour_matched'))} / {_stats(agg('texture_l1', 'network'))}", "", ""))
    rows.append(("length edit: covered IoU of the rule's segmentation before the network, vs B's truth", "same",
                 f"arms {_stats(agg('rule_vs_b', 'arms'))}, legs {_stats(agg('rule_vs_b', 'legs'))}", "", ""))
    load = os.getloadavg()
    notes = [f"Machine: {machine()}; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} at the end (1, 5, 15 min; 2 means both cores busy).",
             f"Generated subjects of seed {SEED} (held out), UV 128², export texture 256², avatar folders from the ground truth "
             "(completed maps = truth, partial maps = a frontal camera's texels); shipped texture/segmentation/displacement and length networks."]
    append_section(args.out, section_text("bench_edit.py", notes, rows))
    if args.json:
        from diffav.io.atomic import write_json

        write_json(args.json, {"scores": scores, "edit_s": t_edit, "cli_s": cli, "stage_s": timings, "texture_outside_same": outside_same,
                               "swap_untouched_same": swap_same, "swap_cut_error": cut_err})
    for r in rows:
        print(" | ".join(r))
    return 0


def _checker(n: int = 64) -> np.ndarray:
    """A red, cream and navy tartan-like sample: (n, n, 3) uint8."""
    y, x = np.mgrid[0:n, 0:n]
    img = np.zeros((n, n, 3), np.float32) + (0.93, 0.9, 0.8)
    img[((x // (n // 4)) + (y // (n // 4))) % 2 == 0] = (0.75, 0.12, 0.14)
    img[(x % (n // 4) < 3) | (y % (n // 4) < 3)] = (0.1, 0.12, 0.3)
    return (img * 255 + 0.5).astype(np.uint8)


def _figures(folder: Path, work: Path, subs) -> None:
    """docs/edit_{texture,swap,length}.png: before and after, front and back (from report.png's renders)."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for name, sub in (("texture", "t0"), ("swap", "s0"), ("length", "l0")):
        img = cv2.imread(str(work / sub / "report.png"))
        cv2.imwrite(str(folder / f"edit_{name}.png"), img)
        print(f"wrote {folder / f'edit_{name}.png'}")


if __name__ == "__main__":
    sys.exit(main())
