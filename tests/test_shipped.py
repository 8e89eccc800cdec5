"""What ships, tested the way CI sees it (a clean clone, no ../shared folder): the completion
models and the garment parser inside the installed package, their outputs on held-out synthetic
subjects against the figures their model card and metadata report, and ``diffav avatar`` end to
end on a photo with nothing but the photo (MediaPipe for the mask and keypoints, the shipped
parser for the labels, the default focal length, the shipped models).

The held-out subjects are seed 777 of ``diffav synth scans``; the shipped networks were trained
on seed 0 (subjects 0-359) and evaluated on seed 0 subjects 360-399 (train/README.md), so none
of these subjects was seen. Their maps are built with the model card's own build settings and
scored by :func:`diffav.completion.evaluate.evaluate_completion`, the code behind
``diffav eval completion`` that made the card's table.
"""

from __future__ import annotations

import fnmatch
import json
import re
import sys
from importlib import resources
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("texture", "segmentation", "displacement")
# Held-out subjects: another seed than the training data's (seed 0).
HELD_OUT_SEED = 777
# Subjects in the completion check, one frontal view each. Views of one subject score alike and
# subjects differ (per-subject spread of the unseen-texel texture L1 measured 0.025 on 16 such
# subjects), so the mean of 12 is within about 0.007 (one standard error) of the population's:
# a 15% band around the card's 0.0948 (0.014) is two standard errors wide. Measured on these 12:
# L1 0.0962, segmentation mIoU 0.911, displacement RMSE 3.54 mm (16 subjects: 0.0960, 0.914, 3.34).
# Cost: about 73 s of CPU for the 12 here (synthesis 2.7 s, build 2.1 s, evaluation 0.65 s each).
N_SUBJECTS = 12
# Relative band around the card's texture L1 and its displacement RMSE / zero-baseline ratio.
REL_BAND = 0.15
# Band around the card's segmentation mIoU (per-subject spread 0.026, one standard error 0.008).
MIOU_BAND = 0.03
# The photo of the end-to-end test: a held-out subject (seed 777 again, far from the 12 above).
PHOTO_INDEX = 100
PHOTO_RES = 256

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(autouse=True)
def _shipped_only(monkeypatch):
    # DIFFAV_MODELS_DIR would point every loader elsewhere: these tests are about what ships.
    monkeypatch.delenv("DIFFAV_MODELS_DIR", raising=False)


def package_models() -> Path:
    """diffav/assets/models of the installed package, found through importlib.resources."""
    return Path(str(resources.files("diffav") / "assets" / "models"))


# ------------------------------------------------------------------------------ the model card

def card_text() -> str:
    return (package_models() / "MODEL_CARD.md").read_text()


def card_figures(text: str) -> dict:
    """The card's held-out table: {(map, method): {region: {metric: value}}}, metric one of
    L1, PSNR, SSIM, mIoU, RMSE (the card's own words)."""
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 5 or cells[0] == "map" or set(cells[0]) <= {"-"}:
            continue
        rows[(cells[0], cells[1])] = {
            region: {k: float(v) for k, v in re.findall(r"(L1|PSNR|SSIM|mIoU|RMSE) (-?\d+(?:\.\d+)?)", cell)}
            for region, cell in zip(("visible", "invisible", "all"), cells[2:])
        }
    return rows


def card_build_settings(text: str) -> dict:
    """The ``diffav dataset build`` settings the card's data was made with."""
    m = re.search(r"Build settings: (\{.*\})", text)
    assert m, "MODEL_CARD.md has no 'Build settings: {...}' line"
    return json.loads(m.group(1))


def test_card_parses():
    """The card's table as the checks below read it (a reworded card fails here, not there)."""
    fig = card_figures(card_text())
    assert fig[("texture", "model")]["invisible"]["L1"] == pytest.approx(0.0948)
    assert fig[("segmentation", "model")]["invisible"]["mIoU"] == pytest.approx(0.910)
    assert fig[("displacement (gt segmentation)", "model")]["invisible"]["RMSE"] == pytest.approx(4.13)
    assert fig[("displacement (gt segmentation)", "zero")]["invisible"]["RMSE"] == pytest.approx(10.53)
    s = card_build_settings(card_text())
    assert (s["uv_res"], s["res"], s["spp"], s["corrupt"]) == (128, 256, 16, True)


# ------------------------------------------------------------------------------ the files

def test_shipped_files_resolve_inside_the_package_and_load():
    """The loaders' default paths are the installed package's files; each is a safetensors file
    of its format (no code runs on load) that the loader accepts."""
    from safetensors import safe_open

    import diffav
    from diffav.completion.model import FORMAT, StageModel, shipped_models_dir
    from diffav.nn.parser import FORMAT as PARSER_FORMAT
    from diffav.nn.parser import GarmentParser, shipped_parser_path

    pkg = Path(diffav.__file__).resolve().parent
    assert shipped_models_dir().resolve() == package_models().resolve()
    assert shipped_models_dir().resolve().is_relative_to(pkg)
    assert shipped_parser_path().resolve().is_relative_to(pkg)
    for stage in STAGES:
        path = shipped_models_dir() / f"{stage}.safetensors"
        with safe_open(str(path), "pt") as f:
            md = f.metadata()
            assert f.keys()
        assert (md["format"], md["stage"], md["uv_res"]) == (FORMAT, stage, "128")
        m = StageModel.load(path, stage)
        assert m.uv_res == 128 and m.meta.get("steps", 0) > 0  # trained, not a placeholder
    with safe_open(str(shipped_parser_path()), "pt") as f:
        assert f.metadata()["format"] == PARSER_FORMAT
    parser = GarmentParser.load(shipped_parser_path())
    assert parser.meta["held_out"]["views"] > 0 and parser.meta["steps"] > 0


def test_package_data_covers_every_shipped_asset():
    """pyproject.toml's package-data globs take every file under diffav/assets, so a wheel or a
    non-editable install carries the models, the parser and the card (an editable install would
    not notice a missing glob)."""
    tomllib = pytest.importorskip("tomllib", reason="tomllib is Python 3.11+")
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["diffav"]
    files = [p.relative_to(ROOT / "diffav").as_posix() for p in (ROOT / "diffav" / "assets").rglob("*") if p.is_file()]
    assert {"assets/models/parser.safetensors", "assets/models/MODEL_CARD.md"} | {f"assets/models/{s}.safetensors" for s in STAGES} <= set(files)
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not missing, f"not in [tool.setuptools.package-data] diffav: {missing}"


# ------------------------------------------------------------------------------ held-out data

@pytest.fixture(scope="module")
def held_out(backend, tmp_path_factory):
    """N_SUBJECTS held-out subjects, one corrupted frontal view each, built with the card's
    settings (texture 512² as train/README.md's synth step), and their evaluation."""
    from diffav.cli.dataset_cmd import DatasetBuildConfig, run_dataset_build
    from diffav.completion.evaluate import evaluate_completion
    from diffav.completion.model import shipped_models_dir
    from diffav.data.synth.generate import generate_scans

    s = card_build_settings(card_text())
    root = tmp_path_factory.mktemp("held_out")
    gen = generate_scans(root / "scans", N_SUBJECTS, seed=HELD_OUT_SEED, uv_res=s["uv_res"], texture_res=512, progress=False, preview=False)
    assert gen["generated"] == N_SUBJECTS, gen["errors"]
    run_dataset_build(DatasetBuildConfig(scans=str(root / "scans"), out=str(root / "ds"), res=s["res"], uv_res=s["uv_res"], spp=s["spp"],
                                         frontal=1, orbit=0, seg_views=0, corrupt=s["corrupt"], seed=HELD_OUT_SEED, progress=False,
                                         contact_sheets=False), shading=s["shading"], fov=s["fov"])
    result = evaluate_completion(root / "ds", shipped_models_dir(), progress=False)
    return root / "ds", result


@pytest.mark.slow
def test_shipped_completion_matches_its_model_card(held_out):
    """On unseen texels of held-out subjects the shipped models score what their card says."""
    _, r = held_out
    card = card_figures(card_text())
    assert r["samples"] == r["subjects"] == N_SUBJECTS and r["uv_res"] == 128
    inv = {m: v["invisible"] for m, v in r["texture"].items()}
    want = card[("texture", "model")]["invisible"]["L1"]
    assert abs(inv["model"]["l1"] / want - 1) <= REL_BAND, f"texture L1 on unseen texels {inv['model']['l1']:.4f}, card {want}"
    # The card's claim: better than every baseline on the unseen texels (0.095 vs >= 0.17 there).
    assert all(inv["model"]["l1"] < v["l1"] for m, v in inv.items() if m != "model"), inv

    seg = {m: v["invisible"]["miou"] for m, v in r["segmentation"].items()}
    want = card[("segmentation", "model")]["invisible"]["mIoU"]
    assert abs(seg["model"] - want) <= MIOU_BAND, f"segmentation mIoU on unseen texels {seg['model']:.3f}, card {want}"
    assert all(seg["model"] > v for m, v in seg.items() if m != "model"), seg

    # Displacement RMSE follows how much the subjects' clothes stand off the body, which varies
    # more between subjects (spread 1.1 mm) than texture does: the check is on the RMSE relative
    # to the zero baseline of the same subjects (card 4.13 / 10.53 = 0.39; measured 0.37 on these
    # 12), and an upper bound on the RMSE itself (a worse model, not easier subjects, breaks it).
    for feed, card_row in (("gt_segmentation", "displacement (gt segmentation)"), ("end_to_end", "displacement (end to end)")):
        d = {m: v["invisible"]["rmse_mm"] for m, v in r["displacement"][feed].items()}
        want = card[(card_row, "model")]["invisible"]["RMSE"]
        want_ratio = want / card[(card_row, "zero")]["invisible"]["RMSE"]
        assert d["model"] <= want * (1 + REL_BAND), f"{feed}: displacement RMSE on unseen texels {d['model']:.2f} mm, card {want} mm"
        assert abs(d["model"] / d["zero"] / want_ratio - 1) <= REL_BAND, f"{feed}: RMSE / zero baseline {d['model'] / d['zero']:.3f}, card {want_ratio:.3f}"


@pytest.mark.slow
def test_shipped_parser_matches_its_reported_miou(held_out):
    """The shipped garment parser on the held-out views (rendered as its test views were, by
    ``diffav dataset build``), scored by train/train_parser.py's own evaluation: its pooled mIoU
    is near the figure in its metadata (0.820 on 200 views; measured 0.840 on these 12)."""
    from diffav.nn.parser import GarmentParser, shipped_parser_path

    sys.path.insert(0, str(ROOT / "train"))
    import train_parser

    ds, _ = held_out
    parser = GarmentParser.load(shipped_parser_path())
    reported = parser.meta["held_out"]["miou"]
    assert reported == pytest.approx(0.820, abs=0.001)  # the figure README and BENCHMARKS.md quote
    got = train_parser.evaluate(parser, train_parser.view_folders(ds))
    assert got["views"] == N_SUBJECTS
    # 0.05: the per-class IoU of 12 views moves by a few hundredths with the subjects' garments.
    assert abs(got["miou"] - reported) <= 0.05, got


# ------------------------------------------------------------------------------ diffav avatar

@pytest.mark.slow
def test_avatar_from_the_photo_alone(backend, body, tmp_path):
    """``diffav avatar PHOTO`` with no mask, keypoints, labels or focal length: MediaPipe finds
    the person, the shipped parser labels the garments, the focal length is the default, the
    shipped models complete the maps, and the avatar covers the person it should."""
    from diffav.cli.main import main
    from diffav.io.mesh import load_meshes
    from diffav.photo.detect import mediapipe_available
    from diffav.photo.synthetic import synthetic_photo
    from diffav.render.camera import Camera
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, RenderSettings, load_preset

    assert mediapipe_available(), "mediapipe does not import (make test installs mediapipe==0.10.14 into .venv)"
    sp = synthetic_photo(body, seed=HELD_OUT_SEED, index=PHOTO_INDEX, res=PHOTO_RES, spp=16)
    photo = sp.write(tmp_path / "in")["photo"]  # the photo only is passed on; the rest is the truth
    out = tmp_path / "out"
    rc = main(["avatar", str(photo), "--out", str(out), "--views", "0", "--spp", "4", "--texture-size", "128", "--turntable-res", "64",
               "--keypoint-iters", "80", "--silhouette-iters", "10", "--silhouette-res", "96", "--no-progress"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    fit = json.loads((out / "fit.json").read_text())
    assert rep["input"]["sources"] == {"mask": "mediapipe", "keypoints": "mediapipe"}
    assert rep["input"]["labels"] == "parser (parser.safetensors)"
    assert fit["focal"]["source"].startswith("default 35 mm-equivalent")
    assert rep["settings"]["models"] is None and rep["metrics"]["partial"]["uv_res"] == 128  # the shipped models (tiny test ones are 64²)
    # Measured 0.921 (fit against MediaPipe's mask) and 0.888 (avatar against the true mask).
    assert rep["metrics"]["fit"]["silhouette_iou"] > 0.85, rep["metrics"]["fit"]
    cam = Camera.from_dict(fit["camera"])
    seen = render_surface(RenderScene(load_meshes(out / "avatar.obj"), cam, load_preset("plain"), RenderSettings(spp=1))).mask
    iou = float((seen & sp.mask).sum() / (seen | sp.mask).sum())
    assert iou > 0.8, f"avatar silhouette IoU with the true person mask {iou:.3f}"
