"""The product dataset (``diffav dataset build --mode product``): generated photos (lights,
backdrops, a held object, a crop) through the photo job's own stages, with the truth as targets;
deterministic, resumable, sharded; bad input and missing samples as one line, exit 2."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from diffav.data.dataset.config import RunOptions
from diffav.data.dataset.product import ProductConfig

# Small photos and a short fit keep a sample at a few seconds (the job's defaults: 384x512, 200 + 40).
SMALL = {"n": 2, "start": 1, "seed": 2, "uv_res": 32, "texture_res": 128, "width": 192, "height": 256, "spp": 4,
         "keypoint_iters": 15, "silhouette_iters": 0}
COMPARED = ("photo.png", "person_mask.png", "gt_texture.png", "gt_segmentation.png", "gt_displacement.exr", "mask.png",
            "partial_texture.png", "partial_segmentation.png", "visibility.png")


def _build(out, shard=(0, 1), **kw):
    from diffav.photo.product_data import build_product_dataset

    return build_product_dataset(out, ProductConfig(**{**SMALL, **kw}), RunOptions(shard=shard, progress=False))


@pytest.fixture(scope="module")
def built(tmp_path_factory, backend):
    """The same samples twice: once whole, once as two shards into one folder."""
    root = tmp_path_factory.mktemp("product")
    whole = _build(root / "whole")
    _build(root / "sharded", shard=(1, 2))
    sharded = _build(root / "sharded", shard=(0, 2))
    return {"root": root, "whole": whole, "sharded": sharded}


def _lines(folder):
    return [json.loads(x) for x in (folder / "manifest.jsonl").read_text().splitlines() if x]


def test_samples_hold_the_job_s_inputs_and_the_truth(built, body):
    from diffav.completion.dataset import CompletionDataset
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject
    from diffav.io.images import read_image

    out = built["root"] / "whole"
    s = built["whole"]
    assert s["requested"] == 2 and s["this_run"]["failed"] == 0, s
    lines = _lines(out)
    assert len(lines) == s["samples"] == 2 - s["this_run"]["rejected"] >= 1
    ds = CompletionDataset(out / "manifest.jsonl")
    item = ds[0]
    R = SMALL["uv_res"]
    assert item["partial_texture"].shape == (3, R, R) and item["gt_texture"].shape == (3, R, R)
    assert item["gt_displacement"].shape == (3, R, R) and item["partial_segmentation"].shape == (R, R)
    assert 0 < item["visibility"].mean() < 1
    rec = lines[0]
    assert rec["label_source"].startswith("parser") and rec["sources"]["mask"] == "mediapipe"
    # The targets are the subject's own maps, byte for byte.
    subj = generate_subject(body, rec["seed"], rec["index"], get_preset("product"), uv_res=R, texture_res=SMALL["texture_res"])
    gt = read_image(out / rec["gt"]["texture"])
    assert np.array_equal((gt[..., :3] * 255 + 0.5).astype(np.uint8), subj.gt_texture)
    assert rec["cases"] == subj.outfit.get("cases", {})


def test_same_settings_same_samples_whole_or_sharded(built):
    a, b = built["root"] / "whole", built["root"] / "sharded"
    assert built["sharded"]["samples"] == built["whole"]["samples"]
    assert _lines(a) == _lines(b)
    for rec in _lines(a):
        for f in COMPARED:
            pa, pb = a / "samples" / rec["subject"] / f, b / "samples" / rec["subject"] / f
            assert pa.read_bytes() == pb.read_bytes(), f


def test_resume_skips_finished_samples_and_redoes_a_killed_one(built, tmp_path):
    import shutil

    src = built["root"] / "whole"
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    done = sorted(p.name for p in (out / "samples").iterdir())
    keep, redo = done[0], done[-1]
    mtime = os.stat(out / "samples" / keep / "photo.png").st_mtime_ns
    # A run killed while writing `redo`: its finished folder never appeared, its temporary one did.
    shutil.rmtree(out / "samples" / redo)
    tmp = out / "samples" / f".{redo}.123-abcd.tmp"
    tmp.mkdir()
    (tmp / "photo.png").write_bytes(b"half")
    again = _build(out)
    assert again["this_run"]["skipped"] == 1 and again["this_run"]["built"] + again["this_run"]["rejected"] == 1
    assert os.stat(out / "samples" / keep / "photo.png").st_mtime_ns == mtime
    assert not tmp.exists()
    assert _lines(out) == _lines(src)
    # Other settings: nothing counts as done.
    assert _build(out, spp=3, n=1)["this_run"]["skipped"] == 0


def test_the_pool_runs_the_product_task(built, tmp_path):
    """The spawn pool carries the product task function to its workers (finished samples only:
    the workers skip them without loading a body)."""
    from diffav.data.dataset.builder import BodyUV
    from diffav.data.dataset.executors import run_tasks
    from diffav.photo.product_data import ProductTask, build_sample

    out = built["root"] / "whole"
    cfg = ProductConfig(**SMALL)
    tasks = [ProductTask(f"sample_{k:05d}", k, str(out), cfg) for k in cfg.indices()]
    res = list(run_tasks(tasks, BodyUV(None, None), RunOptions(workers=2, progress=False), build_sample))
    assert sorted(r.status for r in res) == ["skipped", "skipped"]


def test_missing_samples_read_by_training_one_line_exit_2(built, tmp_path, capsys):
    import shutil

    from diffav.cli.main import main
    from diffav.data.dataset.product import check_product_dataset
    from diffav.errors import InputError

    out = tmp_path / "gone"
    shutil.copytree(built["root"] / "whole", out)
    rec = _lines(out)[0]
    (out / rec["files"]["partial_texture"]).unlink()
    with pytest.raises(InputError, match="1 of"):
        check_product_dataset(out)
    code = main(["train", "texture", "--data", str(out), "--out", str(tmp_path / "run"), "--steps", "1"])
    err = capsys.readouterr().err
    # (training's own progress bar may have started on stderr before the error)
    lines = [x for x in err.splitlines() if x.startswith("diffav: error")]
    assert code == 2 and "Traceback" not in err
    assert len(lines) == 1 and "partial_texture.png" in lines[0], err


@pytest.mark.parametrize("args, needle", [
    (["--product.seed", "31"], "validation"),
    (["--product.seed", "53"], "test seed"),
    (["--product.uv-res", "0"], "--uv-res"),
    (["--product.width", "64"], "--width"),
    (["--scans", "x"], "--scans is not used"),
])
def test_bad_options_one_line_exit_2(tmp_path, capsys, args, needle):
    from diffav.cli.main import main

    code = main(["dataset", "build", "--mode", "product", "--out", str(tmp_path / "o"), "--product.n", "1", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o" / "samples").exists()


# --------------------------------------------------------------------------------- the photos


@pytest.fixture(scope="module")
def case_subjects(body):
    from diffav.data.synth.config import get_preset, with_cases
    from diffav.data.synth.generate import generate_subject

    def make(*cases):
        return generate_subject(body, 2, 4, with_cases(get_preset("default"), *cases), uv_res=32, texture_res=128)

    return {"crop": make("crop"), "hand": make("hand_front"), "held": make("held_object")}


def test_a_cropped_photo_ends_at_the_frame(case_subjects, body, backend):
    import torch

    from diffav.data.synth.photo import PhotoConfig, crop_height, subject_photo

    subj = case_subjects["crop"]
    level = subj.outfit["cases"]["crop"]["level"]
    cfg = PhotoConfig(width=160, height=200, spp=2)
    ph = subject_photo(subj, body, cfg, seed=3)
    assert ph.info["crop"] == level
    # The person runs into the bottom edge; the body below the crop line is out of the frame.
    assert ph.person[-1].sum() > 5
    with torch.no_grad():
        out = body(pose=torch.from_numpy(subj.pose)[None].to(body.dtype), shape=torch.from_numpy(subj.shape)[None].to(body.dtype))
    j = {n: out.joints[0, k].double().numpy() for k, n in enumerate(body.joint_names)}
    y = crop_height(level, j, subj.outfit["cases"]["crop"]["jitter"])
    px, _ = ph.camera.project(np.array([[(j["left_hip"][0] + j["right_hip"][0]) / 2, y, (j["left_hip"][2] + j["right_hip"][2]) / 2]]))
    assert abs(px[0, 1] - (cfg.height - 0.5)) < 1.5
    ankles, _ = ph.camera.project(np.stack([j["left_ankle"], j["right_ankle"]]))
    assert (ankles[:, 1] > cfg.height).all()
    # The same subject uncropped: its feet are in the frame.
    import dataclasses

    whole = dataclasses.replace(subj, outfit={k: v for k, v in subj.outfit.items() if k != "cases"})
    full = subject_photo(whole, body, cfg, seed=3)
    assert full.person[-1].sum() == 0 and full.info["crop"] is None


def test_a_held_object_is_in_the_photo_only(case_subjects, body, backend):
    from diffav.data.synth.photo import PhotoConfig, subject_photo

    hand, held = case_subjects["hand"], case_subjects["held"]
    assert held.outfit["cases"]["held_object"]["kind"]
    # Its texture and maps are the hand-in-front subject's: the object is no part of the truth.
    assert np.array_equal(hand.texture, held.texture) and np.array_equal(hand.segmentation, held.segmentation)
    cfg = PhotoConfig(width=160, height=200, spp=2)
    a, b = subject_photo(hand, body, cfg, seed=5), subject_photo(held, body, cfg, seed=5)
    assert not a.occluder.any() and b.occluder.sum() > 20
    # It hides part of the person that the photo without it shows.
    assert (a.person & b.occluder).sum() > 10
    assert not (b.person & b.occluder).any()


@pytest.mark.parametrize("light", ["studio", "outdoor", "indoor", "coloured", "hard"])
def test_every_light_renders_a_lit_person(case_subjects, body, backend, light):
    from diffav.data.synth.photo import LIGHTS, PhotoConfig, subject_photo

    probs = tuple(float(x == light) for x in LIGHTS)
    ph = subject_photo(case_subjects["hand"], body, PhotoConfig(width=128, height=160, spp=2, light_probs=probs), seed=7)
    assert ph.info["light"] == light
    person = ph.srgb8[ph.person].astype(np.float64)
    assert ph.person.sum() > 200 and 15 < person.mean() < 245
