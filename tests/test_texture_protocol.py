"""The texture-only protocol (diffav.photo.views): a texture on the TRUE body against the true
texture on the same body. The truth scores the cap on itself; one garment's colour shifted scores
lower, and only that garment's ΔE00 rises. Also its UV-space twin and the paired bootstrap."""

from __future__ import annotations

import numpy as np
import pytest

YAWS = (90.0, 180.0)
RES, SPP = 96, 4


@pytest.fixture(scope="module")
def subject(backend, body):
    """A generated subject (a small one) as the bench sees it: its scan as a RenderMesh, a
    photo camera framing it, its joints; and the texture's labels at the texture's size."""
    from dataclasses import replace

    import cv2
    import torch

    from diffav.core.mesh import body_render_mesh
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.generate import generate_subject
    from diffav.io.images import srgb_to_linear
    from diffav.io.mesh import bounds
    from diffav.render.camera import orbit_camera
    from diffav.render.framing import FRONTAL_MARGIN, ORBIT_ELEVATION, framing

    subj = generate_subject(body, 5, 0, get_preset("default"), uv_res=64, texture_res=128)
    s = subj.scan
    mesh, _ = body_render_mesh(s.vertices, s.faces, s.uv, s.uv_faces, texture=srgb_to_linear(subj.texture / 255.0).astype(np.float32),
                               label_map=subj.segmentation, name="subject")
    rig = replace(framing(*bounds([mesh]), fov=40.0), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    cam = orbit_camera(0.0, RES, RES, rig, "photo")
    with torch.no_grad():
        joints = body(pose=torch.from_numpy(subj.pose)[None].to(body.dtype), shape=torch.from_numpy(subj.shape)[None].to(body.dtype)).joints[0]
    t = subj.texture.shape[0]
    labels = cv2.resize(subj.segmentation, (t, t), interpolation=cv2.INTER_NEAREST)
    return {"subj": subj, "mesh": mesh, "camera": cam, "joints": joints.cpu().numpy().astype(np.float64), "labels": labels}


def _label(name):
    from diffav.core.labels import GARMENT_LABELS

    return GARMENT_LABELS.index(name)


def _shifted(texture: np.ndarray, labels: np.ndarray, name: str) -> np.ndarray:
    """(T, T, 3) uint8: the texture with garment ``name``'s colour shifted (a bluer, darker tone)."""
    out = texture.astype(np.float64)
    on = labels == _label(name)
    out[on] = out[on] * 0.7 + np.array([0.0, 10.0, 60.0])
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def truth(subject):
    from diffav.photo.views import turned_renders

    return turned_renders(subject["mesh"], subject["camera"], subject["joints"], YAWS, RES, SPP)


def test_the_true_texture_scores_the_cap_on_itself(subject, truth):
    from diffav.core.metrics import PSNR_CAP_DB
    from diffav.photo.views import texture_only_views

    rows = texture_only_views(subject["mesh"], subject["subj"].texture, subject["camera"], subject["joints"], YAWS, RES, SPP, truth=truth)
    assert [r["camera"] for r in rows] == ["yaw_90", "yaw_180"]
    for r in rows:
        m = r["metrics"]
        assert m["pixels"] > 350  # the body in view (a 96² side view shows about 700 pixels)
        assert m["psnr"] == PSNR_CAP_DB and m["ssim"] == pytest.approx(1.0, abs=1e-12)
        assert {"upper", "lower"} <= set(m["garments"])
        for g in m["garments"].values():
            assert g["psnr"] == PSNR_CAP_DB and g["delta_e00"] == 0.0


def test_one_garment_shifted_scores_lower_and_only_its_delta_e_rises(subject, truth):
    from diffav.core.metrics import PSNR_CAP_DB
    from diffav.photo.views import texture_only_views

    tex = _shifted(subject["subj"].texture, subject["labels"], "upper")
    rows = texture_only_views(subject["mesh"], tex, subject["camera"], subject["joints"], YAWS, RES, SPP, truth=truth)
    for r in rows:
        m = r["metrics"]
        assert m["psnr"] < 40.0 and m["ssim"] < 1.0
        upper = m["garments"]["upper"]
        assert upper["psnr"] < m["psnr"] < PSNR_CAP_DB
        assert upper["delta_e00"] > 10.0, upper  # the shift is about 20 ΔE00 on most colours
        for name, g in m["garments"].items():
            if name != "upper":
                # only the pixels straddling a garment border (the texture's bilinear filter,
                # the pixel footprint) see any of the shifted colour
                assert g["delta_e00"] < min(1.5, 0.1 * upper["delta_e00"]), (name, g)


def test_uv_scores_per_garment(subject):
    from diffav.core.metrics import PSNR_CAP_DB
    from diffav.photo.views import uv_texture_scores

    subj, labels = subject["subj"], subject["labels"]
    region = labels > 0
    same = uv_texture_scores(subj.texture, subj.texture, labels, region)
    assert same["psnr"] == PSNR_CAP_DB and same["delta_e00"] == 0.0
    assert same["texels"] == int(region.sum())
    shifted = uv_texture_scores(_shifted(subj.texture, labels, "lower"), subj.texture, labels, region)
    assert shifted["psnr"] < 40.0 and shifted["garments"]["lower"]["delta_e00"] > 10.0
    for name, g in shifted["garments"].items():
        if name != "lower":  # texel for texel: no other garment changed at all
            assert g["delta_e00"] == 0.0 and g["psnr"] == PSNR_CAP_DB, name
    with pytest.raises(ValueError, match="must agree"):
        uv_texture_scores(subj.texture[:64], subj.texture, labels, region)


def test_paired_bootstrap():
    from diffav.photo.views import paired_bootstrap

    rng = np.random.default_rng(0)
    d = 1.0 + rng.normal(0, 0.5, 30)
    b = paired_bootstrap(d)
    assert b["n"] == 30 and b["mean"] == pytest.approx(d.mean())
    assert b["low"] < b["mean"] < b["high"]
    # about mean ± 1.96 standard errors
    se = d.std(ddof=1) / np.sqrt(len(d))
    assert b["low"] == pytest.approx(d.mean() - 1.96 * se, abs=0.5 * se)
    assert b["high"] == pytest.approx(d.mean() + 1.96 * se, abs=0.5 * se)
    assert b["low"] > 0  # a clear improvement is above zero
    assert paired_bootstrap([2.0, 2.0, 2.0]) == {"mean": 2.0, "low": 2.0, "high": 2.0, "n": 3}
    assert paired_bootstrap([0.3, float("nan")])["n"] == 1
    assert paired_bootstrap([])["n"] == 0
    assert paired_bootstrap(d, seed=1) != b  # the draws do depend on the seed, and only on it
    assert paired_bootstrap(d) == b


@pytest.mark.parametrize("args, says", [
    (["--seed", "53"], "seed 53 is the test seed"),
    (["--methods", "guided,nonsense"], "--methods takes"),
    (["--reference", "mirror", "--methods", "guided,model"], "--reference 'mirror' is not one of --methods"),
])
def test_bench_refuses_the_test_seed_and_bad_methods_on_one_line(args, says):
    """The bench's test seed is scored once per release, with --release only; bad input is one
    line and exit 2, before anything is loaded or written."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, str(root / "eval" / "bench_novel_views.py"), *args, "--out", "/nonexistent/B.md"],
                       check=False, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], p.stderr
    assert "Traceback" not in p.stderr
