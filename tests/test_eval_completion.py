"""`diffav eval completion`: the baselines and metrics on small maps with known answers, the
mean-displacement baseline's fit and file, and the whole command on a tiny built dataset (two
synthetic subjects, 64² UV) with untrained 64² models, plus its one-line errors."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from diffav.completion import baselines as bl
from diffav.completion import metrics as mt
from diffav.errors import InputError

R = 8


def toy_context(layout: np.ndarray | None = None, parts: np.ndarray | None = None, lr_mirror: bool = True):
    """An R x R context: layout columns 1..R-2 (gutter at the sides), parts by image half, and
    left/right mirror c <-> R-1-c (no front/back mirror)."""
    from diffav.completion.context import UVContext
    from diffav.core.labels import GARMENT_LABELS
    from diffav.uv.mirror import MirrorMaps
    from diffav.uv.parts import label_colors

    if layout is None:
        layout = np.zeros((R, R), bool)
        layout[:, 1:-1] = True
    if parts is None:
        parts = np.where(np.arange(R)[None, :] < R // 2, 1, 2).repeat(R, 0)
    parts = np.where(layout, parts, 0)
    rows, cols = np.indices((R, R))
    index = np.full((3, R * R), -1, np.int64)
    distance = np.full((3, R * R), np.inf, np.float32)
    if lr_mirror:
        mirror = (rows * R + (R - 1 - cols)).ravel()
        on = layout.ravel() & layout.ravel()[mirror]
        index[1, on], distance[1, on] = mirror[on], 0.0
    return UVContext(R, layout, parts.astype(np.int64), MirrorMaps(index, layout, distance),
                     label_colors(len(GARMENT_LABELS)).astype(np.float32) / 255, tuple(GARMENT_LABELS))


# ------------------------------------------------------------------------------ texture baselines


def test_telea_keeps_seen_texels_and_does_not_bleed_the_gutter():
    ctx = toy_context()
    rng = np.random.default_rng(0)
    tex = np.zeros((3, R, R), np.float32)  # black gutter
    tex[:, ctx.layout] = 0.3 + rng.uniform(-0.01, 0.01, (3, int(ctx.layout.sum())))
    vis = np.zeros((R, R), bool)
    vis[:3] = True
    out = bl.telea_fill(tex, vis, ctx.layout)
    seen = vis & ctx.layout
    assert np.array_equal(out[:, seen], tex[:, seen])
    assert np.array_equal(out[:, ~ctx.layout], tex[:, ~ctx.layout])
    fill = ctx.layout & ~vis
    # near 0.3 everywhere: had the black gutter counted as known, the edge columns would darken
    assert np.abs(out[:, fill] - 0.3).max() < 0.02, out[:, fill].min()
    assert np.allclose(bl.telea_fill(tex, np.zeros((R, R)), ctx.layout)[:, ctx.layout], bl.NO_EVIDENCE_GREY)


def test_mirror_fill_recovers_a_symmetric_pattern():
    ctx = toy_context()
    rng = np.random.default_rng(1)
    half = rng.uniform(0, 1, (3, R, R // 2)).astype(np.float32)
    tex = np.concatenate([half, half[:, :, ::-1]], 2)  # symmetric under c <-> R-1-c
    tex[:, ~ctx.layout] = 0
    vis = np.zeros((R, R), bool)
    vis[:, : R // 2] = True  # the left half only
    out = bl.mirror_fill_texture(tex, vis, ctx)
    assert np.array_equal(out[:, ctx.layout], tex[:, ctx.layout])
    # and it is the mirror that did it: the other fills don't recover the right half
    assert np.abs(bl.mean_part_fill(tex, vis, ctx) - tex)[:, ctx.layout].max() > 0.1


def test_mirror_fill_falls_back_to_the_nearest_filled_texel():
    ctx = toy_context(lr_mirror=False)
    tex = np.zeros((3, R, R), np.float32)
    tex[0, :, : R // 2] = np.arange(R)[:, None] / R  # row-wise ramp on the left half
    vis = np.zeros((R, R), bool)
    vis[:, : R // 2] = True
    out = bl.mirror_fill_texture(tex, vis, ctx)
    # every right-half texel copies the nearest seen one: same row, column R//2 - 1
    right = ctx.layout & ~vis
    rows = np.indices((R, R))[0]
    assert np.allclose(out[0][right], (rows / R)[right])


def test_mean_part_fill_is_the_part_mean_with_a_global_fallback():
    parts = np.ones((R, R), np.int64)
    parts[:, R // 2:] = 2
    parts[:2] = 3  # part 3 is never seen
    ctx = toy_context(parts=parts)
    rng = np.random.default_rng(2)
    tex = rng.uniform(0, 1, (3, R, R)).astype(np.float32)
    vis = np.zeros((R, R), bool)
    vis[4:, :] = True
    vis[4:, 1] = False
    out = bl.mean_part_fill(tex, vis, ctx)
    seen = vis & ctx.layout
    assert np.array_equal(out[:, seen], tex[:, seen])
    for p in (1, 2):
        src, dst = seen & (ctx.parts == p), ctx.layout & ~vis & (ctx.parts == p)
        assert np.allclose(out[:, dst], tex[:, src].mean(1, keepdims=True), atol=1e-6)
    assert np.allclose(out[:, ctx.parts == 3], tex[:, seen].mean(1, keepdims=True), atol=1e-6)


# ------------------------------------------------------------------------------ label baselines


def test_label_baselines_keep_seen_labels_and_fill_the_layout():
    ctx = toy_context()
    lab = np.zeros((R, R), np.int64)
    lab[:, : R // 2] = 4  # upper on the left half
    lab[:, R // 2:] = 5  # lower on the right half
    lab[~ctx.layout] = 0
    vis = np.zeros((R, R), bool)
    vis[:, : R // 2] = True
    vis[0, 2] = True
    lab_in = lab.copy()
    lab_in[0, 2] = 0  # visible but background: not evidence
    lab_in[:, R // 2:] = 0
    for fn in (bl.telea_fill_labels, bl.mirror_fill_labels, bl.part_majority_labels):
        out = fn(lab_in, vis, ctx)
        assert out.dtype == np.int64 and out.shape == (R, R)
        seen = vis & ctx.layout & (lab_in > 0)
        assert np.array_equal(out[seen], lab_in[seen]), fn.__name__
        assert (out[ctx.layout] > 0).all() and (out[~ctx.layout] == 0).all(), fn.__name__
    # the mirror of the left half is upper: the mirror baseline says so, on every texel
    assert (bl.mirror_fill_labels(lab_in, vis, ctx)[ctx.layout] == 4).all()


def test_part_majority_labels():
    parts = np.ones((R, R), np.int64)
    parts[:, R // 2:] = 2
    ctx = toy_context(parts=parts)
    lab = np.zeros((R, R), np.int64)
    vis = np.zeros((R, R), bool)
    lab[0, 1:4], vis[0, 1:4] = (1, 3, 3), True  # part 1 sees skin once, hair twice
    out = bl.part_majority_labels(lab, vis, ctx)
    assert (out[1:, 1:4] == 3).all()
    assert (out[ctx.layout & (ctx.parts == 2)] == 3).all()  # unseen part: the overall majority
    assert out[0, 1] == 1


# ------------------------------------------------------------------------------ metrics


def test_metrics_on_known_inputs():
    rng = np.random.default_rng(3)
    a = rng.uniform(0.2, 0.8, (3, 16, 16))
    mask = np.zeros((16, 16), bool)
    mask[4:12, 4:12] = True
    assert mt.masked_l1(a, a + 0.1, mask) == pytest.approx(0.1)
    assert mt.masked_psnr(a, a + 0.1, mask) == pytest.approx(20.0)
    assert mt.masked_psnr(a, a, mask) == mt.PSNR_CAP_DB
    assert mt.masked_ssim(a, a, mask) == pytest.approx(1.0)
    assert mt.masked_ssim(a, rng.uniform(0, 1, a.shape), mask) < 0.5
    assert math.isnan(mt.masked_l1(a, a, np.zeros((16, 16), bool)))
    # an error outside the mask does not count
    b = a.copy()
    b[:, 0, 0] += 0.5
    assert mt.masked_l1(a, b, mask) == 0.0

    lab = rng.integers(1, 5, (16, 16))
    iou = mt.label_iou(lab, lab, mask, 7)
    assert np.all(iou[1:5] == 1.0) and np.isnan(iou[[0, 5, 6]]).all()
    assert mt.mean_iou(iou) == 1.0
    p, t = np.zeros((4, 4), int), np.zeros((4, 4), int)
    p[:, :2], t[:, 1:3] = 2, 2  # 4 texels in common of 12: IoU 1/3; background in the union
    iou = mt.label_iou(p, t, np.ones((4, 4), bool), 3)
    assert iou[2] == pytest.approx(1 / 3) and iou[1] != iou[1]
    assert mt.mean_iou(iou) == pytest.approx(1 / 3)  # background left out

    d = np.zeros((3, 4, 4))
    e = d.copy()
    e[0], e[1] = 0.003, 0.004  # a 5 mm error everywhere
    assert mt.displacement_rmse_mm(e, d, np.ones((4, 4))) == pytest.approx(5.0)

    reg = mt.regions(mask, np.pad(np.ones((8, 4), bool), ((4, 4), (4, 8))))
    assert reg["visible"].sum() == 32 and reg["invisible"].sum() == 32 and not (reg["visible"] & reg["invisible"]).any()


# ------------------------------------------------------------------------------ mean displacement


def test_mean_displacement_fit_predict_and_round_trip(tmp_path):
    labels = ("background", "skin", "upper", "lower")
    s1, s2 = np.zeros((R, R), np.int64), np.zeros((R, R), np.int64)
    s1[:, 1:-1], s2[:, 1:-1] = 1, 1
    s1[:4, 1:-1] = 2  # upper on the top half of subject 1 only
    d1, d2 = np.zeros((3, R, R)), np.zeros((3, R, R))
    d1[2][s1 == 1], d1[2][s1 == 2] = 0.002, 0.010
    d2[2][s2 == 1] = 0.004
    md = bl.MeanDisplacement.fit([(s1, d1), (s2, d2)], labels)
    q = np.zeros((R, R), np.int64)
    q[:, 1:-1] = 1
    q[6, 2] = 2  # upper where no subject had it: the label's mean over its texels
    q[7, 2] = 3  # lower, never seen: no displacement
    q[0, 0] = 2  # off the layout, but upper was seen there by no subject either
    out = md.predict(q)
    assert out.shape == (3, R, R) and out.dtype == np.float32
    assert out[2, 5, 3] == pytest.approx(0.003)  # skin in both subjects there
    assert out[2, 0, 3] == pytest.approx(0.004)  # skin only in subject 2 there
    assert out[2, 6, 2] == pytest.approx(0.010) and out[2, 0, 0] == pytest.approx(0.010)
    assert out[2, 7, 2] == 0.0 and out[:, q == 0].max() == 0.0 and np.abs(out[:2]).max() == 0
    path = md.save(tmp_path / "md.npz")
    back = bl.MeanDisplacement.load(path)
    assert back.labels == labels and np.array_equal(back.predict(q), out)
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"texel_mean", "texel_count", "label_mean", "label_count", "labels"}
    with pytest.raises(InputError, match="fitted at 8x8"):
        md.predict(np.zeros((4, 4), np.int64))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        bl.MeanDisplacement.load(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="not found"):
        bl.MeanDisplacement.load(tmp_path / "none.npz")


# ------------------------------------------------------------------------------ the command


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, backend) -> Path:
    """Two synthetic subjects, two frontal 64 px views each, 64² UV maps."""
    from diffav.cli.dataset_cmd import DatasetBuildConfig, run_dataset_build
    from diffav.cli.synth_cmd import SynthScansConfig, run_synth_scans

    root = tmp_path_factory.mktemp("eval_data")
    run_synth_scans(SynthScansConfig(n=2, seed=3, out=str(root / "scans"), uv_res=64, texture_res=128, progress=False, preview=False))
    s = run_dataset_build(DatasetBuildConfig(scans=str(root / "scans"), out=str(root / "ds"), res=64, uv_res=64, spp=4,
                                             frontal=2, orbit=0, seg_views=0, progress=False, contact_sheets=False))
    assert s["samples"] == 4
    return root / "ds"


def run_cli(capsys, *args) -> tuple[int, str, str]:
    from diffav.cli.main import main

    rc = main(["eval", "completion", *map(str, args), "--no-progress"])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_eval_completion_end_to_end(tiny_dataset, tiny_models, tmp_path, capsys):
    out = tmp_path / "eval"
    rc, stdout, stderr = run_cli(capsys, "--data", tiny_dataset, "--model", tiny_models, "--train-data", tiny_dataset, "--out", out)
    assert rc == 0, stderr
    r = json.loads((out / "eval_completion.json").read_text())
    assert r["samples"] == 4 and r["subjects"] == 2 and r["uv_res"] == 64 and r["train_subjects"] == 2
    assert set(r["texture"]) == {"model", "telea", "mirror", "mean_part"}
    assert set(r["segmentation"]) == {"model", "telea", "mirror", "part_majority"}
    assert set(r["displacement"]) == {"gt_segmentation", "end_to_end"}
    for per in r["displacement"].values():
        assert set(per) == {"model", "mean", "zero"}
    for m, per in r["texture"].items():
        assert set(per) == {"visible", "invisible", "all"}
        for reg in per.values():
            assert 0 <= reg["l1"] <= 1 and -1 <= reg["ssim"] <= 1 and 8 < reg["psnr"] < 25, (m, reg)
    baselines = ["telea", "mirror", "mean_part"]
    # PSNR measured on this set: 22.6 dB where seen for the three baselines (they keep the
    # partial texture there), 14.4 for the untrained tiny model; 10.1-10.4 unseen for the
    # baselines, 11.6 for the model
    for b in baselines:
        assert 21 < r["texture"][b]["visible"]["psnr"] < 24 and 9 < r["texture"][b]["invisible"]["psnr"] < 12, b
    assert 13 < r["texture"]["model"]["visible"]["psnr"] < 16 and 10 < r["texture"]["model"]["invisible"]["psnr"] < 13
    # baselines keep what was seen: identical L1 and PSNR there, and the partial labels agree
    # with the ground truth where seen (a flipped or shifted map would not)
    assert len({round(r["texture"][b]["visible"]["l1"], 9) for b in baselines}) == 1
    for b in ("telea", "mirror", "part_majority"):
        assert r["segmentation"][b]["visible"]["miou"] > 0.95
        assert set(r["segmentation"][b]["all"]["iou"]) == {"skin", "face", "hair", "upper", "lower", "shoes"}
    # the mean displacement is fitted on this very set: far better than none
    gt = r["displacement"]["gt_segmentation"]
    assert gt["mean"]["all"]["rmse_mm"] < 0.6 * gt["zero"]["all"]["rmse_mm"]
    assert 0 < r["timing"]["model_seconds_per_subject"] < 5
    assert any("both the training and the test" in n for n in r["notes"])
    from diffav.io.images import read_image

    sheet = read_image(out / "eval_completion.png")
    assert sheet.shape[0] > 4 * 2 * 128 and sheet.shape[1] > 6 * 128  # 4 samples x 2 rows, 6 columns
    assert "mIoU" in stdout and "model inference" in stdout and "eval_completion.json" in stdout

    # without a training set the mean baseline is skipped, with a note
    rc, stdout, _ = run_cli(capsys, "--data", tiny_dataset, "--model", tiny_models, "--out", out, "--max-samples", 2)
    r = json.loads((out / "eval_completion.json").read_text())
    assert rc == 0 and r["samples"] == 2 and r["subjects"] == 2
    assert "mean" not in r["displacement"]["gt_segmentation"] and "skipped" in stdout


def test_eval_completion_bad_input(tiny_dataset, tiny_models, tmp_path, capsys):
    import shutil

    def fails(*args, match: str):
        rc, _, err = run_cli(capsys, *args)
        assert rc == 2 and "Traceback" not in err, err
        assert err.startswith("diffav: error:") and len(err.strip().splitlines()) == 1 and match in err, err

    out = tmp_path / "out"
    fails("--data", tmp_path / "nope", "--model", tiny_models, "--out", out, match="nope: dataset folder not found")
    fails("--data", tmp_path, "--model", tiny_models, "--out", out, match="no manifest.jsonl")
    fails("--data", tiny_dataset, "--model", tmp_path / "nomodel", "--out", out, match="nomodel: model folder not found")
    broken = shutil.copytree(tiny_models, tmp_path / "broken")
    (broken / "segmentation.safetensors").write_bytes((broken / "segmentation.safetensors").read_bytes()[:100])
    fails("--data", tiny_dataset, "--model", broken, "--out", out, match="segmentation.safetensors")
    (broken / "segmentation.safetensors").unlink()
    fails("--data", tiny_dataset, "--model", broken, "--out", out, match="no model for stage(s) segmentation")
    fails("--data", tiny_dataset, "--model", tiny_models, "--out", out, "--max-samples", 0, match="--max-samples")
    fails("--data", tiny_dataset, "--model", tiny_models, "--train-data", tmp_path / "nope", "--out", out, match="training dataset folder not found")
    (tmp_path / "file").write_text("x")
    fails("--data", tiny_dataset, "--model", tiny_models, "--out", tmp_path / "file" / "sub", match="cannot be written")
    assert not out.exists(), "a failed run must not leave an output folder"


def test_eval_completion_model_of_another_resolution(tiny_dataset, tmp_path, capsys):
    from conftest import write_tiny_models

    models = write_tiny_models(tmp_path, uv_res=32)
    rc, _, err = run_cli(capsys, "--data", tiny_dataset, "--model", models, "--out", tmp_path / "out")
    assert rc == 2 and "64² UV but the models" in err and "32²" in err, err


def test_benchmark_script_appends_a_section(tiny_dataset, tiny_models, tmp_path):
    spec = importlib.util.spec_from_file_location("eval_completion", Path(__file__).resolve().parents[1] / "eval" / "eval_completion.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    from bench_render import (
        HEAD,  # eval/ is on sys.path now: the scripts share their section writer
    )

    bench = tmp_path / "BENCHMARKS.md"
    bench.write_text(HEAD)
    args = ["--data", str(tiny_dataset), "--model", str(tiny_models), "--train-data", "none", "--benchmarks", str(bench),
            "--out", str(tmp_path / "out"), "--max-samples", "2"]
    assert script.main(args) == 0
    text = bench.read_text()
    assert text.startswith(HEAD) and "\n## eval_completion.py --max-samples 2, " in text and "\nMachine: " in text
    rows = [line.split(" | ") for line in text.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert all(len(r) == 5 for r in rows)
    by = {(r[0].lstrip("| "), r[1]): r for r in rows}
    tex = json.loads((tmp_path / "out" / "eval_completion.json").read_text())["texture"]
    best = min(tex[m]["invisible"]["l1"] for m in ("telea", "mirror", "mean_part"))
    met = by[("texture L1, invisible", "model")][4].rstrip(" |")
    assert met == ("yes" if tex["model"]["invisible"]["l1"] < best else "no")
    assert by[("inference, three stages", next(k[1] for k in by if k[0] == "inference, three stages"))][3] == "< 0.5 s"
    assert script.main([*args[:-2], "--max-samples", "0"]) == 2 and text == bench.read_text()
