"""The avatar library and the demo job: assembly on the body, GLB/OBJ export and reload,
re-render metrics against naive references, the ground-truth maps reproducing their photo, the
demo's novel-view cameras, and the whole demo (as a user and as an oracle) on untrained tiny
models."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from diffav.avatar import (
    assemble_avatar,
    avatar_render_mesh,
    compare_images,
    error_heatmap,
    export_glb,
    export_obj,
    masked_psnr,
    masked_ssim,
)
from diffav.completion.model import Completion
from diffav.core.metrics import PSNR_CAP_DB
from diffav.errors import InputError

R = 64


def completion(texture=0.5, label=1, displacement=(0.0, 0.0, 0.0), res: int = R) -> Completion:
    """Constant completed maps: texture (3, R, R), labels (R, R), displacement (t, b, n) metres."""
    tex = torch.full((3, res, res), float(texture))
    disp = torch.tensor(displacement, dtype=torch.float32)[:, None, None].expand(3, res, res).clone()
    seg = torch.full((res, res), int(label), dtype=torch.int64)
    return Completion(tex, seg, torch.zeros(3, res, res), disp)


def bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, C) bilinear lookups of (H, W, C) at uv (N, 2), v up, row 0 at v = 1 (a naive reference)."""
    h, w = img.shape[:2]
    x = np.clip(uv[:, 0] * w - 0.5, 0, w - 1)
    y = np.clip((1 - uv[:, 1]) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x1] * fx * (1 - fy)
            + img[y1, x0] * (1 - fx) * fy + img[y1, x1] * fx * fy)


# ---------------------------------------------------------------------------------------------
# Assembly


def test_assembly_shapes_and_bare_body(body):
    a = assemble_avatar(body, completion(0.5), texture_size=128)
    with torch.no_grad():
        bare = body().vertices[0].numpy()
    V, F = body.num_vertices, len(body.faces)
    assert a.vertices.shape == a.rest_vertices.shape == a.offsets.shape == (V, 3)
    assert a.faces.shape == a.uv_faces.shape == (F, 3) and a.uv.shape == (len(body.uv), 2)
    assert a.texture.shape == (128, 128, 3) and a.texture.dtype == np.float32
    assert a.texture8.dtype == np.uint8 and a.segmentation.shape == (R, R) and a.displacement.shape == (R, R, 3)
    assert a.shape.shape == (body.shape_dim,) and a.pose.shape == (body.num_joints, 3)
    np.testing.assert_allclose(a.texture, 0.5, atol=1e-6)
    assert np.abs(a.offsets).max() == 0.0
    np.testing.assert_allclose(a.vertices, bare, atol=1e-6)


def test_texture_gutters_are_filled_before_upsampling(body):
    """White on the layout, black off it: the upsampled texture read at every vertex uv must stay
    white (without the gutter fill, bilinear lookups at island borders turn grey)."""
    from diffav.avatar.assemble import layout_mask

    layout = layout_mask(body, R)
    c = completion(0.0)
    c.texture[:, torch.from_numpy(layout.copy())] = 1.0
    a = assemble_avatar(body, c, texture_size=256)
    used = np.unique(a.uv_faces)  # Anny's uv array has entries no face uses
    assert bilinear(a.texture, a.uv[used]).min() > 0.97


def test_offsets_are_the_decoded_displacement(body):
    """1 cm along the normal in the map is 1 cm along each rest vertex normal, added in the rest
    pose: the clothed rest body minus the bare one is exactly the offsets."""
    from diffav.uv import vertex_normals

    shape = np.array([0.2, 0.5, 0.7, 0.8, 0.3, 0.5], np.float32)
    a = assemble_avatar(body, completion(displacement=(0.0, 0.0, 0.01)), shape=shape, texture_size=64)
    with torch.no_grad():
        out = body(shape=torch.from_numpy(shape)[None])
    bare_rest = out.rest_vertices[0].numpy()
    normals = vertex_normals(bare_rest.astype(np.float64), body.faces.numpy())
    np.testing.assert_allclose(a.offsets, 0.01 * normals, atol=1e-5)
    np.testing.assert_allclose(a.rest_vertices - bare_rest, a.offsets, atol=1e-6)
    # Posed in the rest pose, the offsets move the surface by about 1 cm (skinning bends them a
    # little where bones overlap).
    moved = np.linalg.norm(a.vertices - out.vertices[0].numpy(), axis=1)
    assert np.median(np.abs(moved - 0.01)) < 5e-4
    np.testing.assert_allclose(a.shape, shape)


def test_assembly_rejects_mismatched_maps(body):
    c = completion()
    c.segmentation = torch.zeros(32, 32, dtype=torch.int64)
    with pytest.raises(InputError, match="differ in size"):
        assemble_avatar(body, c)


# ---------------------------------------------------------------------------------------------
# Export


@pytest.fixture(scope="module")
def avatar(body):
    rng = np.random.default_rng(0)
    c = completion(displacement=(0.0, 0.0, 0.005))
    c.texture = torch.from_numpy(rng.uniform(0, 1, (3, R, R)).astype(np.float32))
    return assemble_avatar(body, c, texture_size=256)


def test_glb_reloads_with_the_same_vertices_and_texture(avatar, tmp_path):
    import trimesh

    from diffav.io.mesh import load_meshes

    path = export_glb(avatar, tmp_path / "avatar.glb")
    mesh, split = avatar_render_mesh(avatar)
    assert len(mesh.vertices) == len(split.vertex_index) > avatar.vertices.shape[0]  # seams split
    for process in (False, True):  # trimesh's merging must find nothing to merge
        scene = trimesh.load(path, process=process)
        (geom,) = scene.geometry.values()
        assert len(geom.vertices) == len(mesh.vertices) and len(geom.faces) == len(avatar.faces)
        assert geom.visual.material.baseColorTexture.size == (256, 256)
    geom = next(iter(trimesh.load(path, process=False).geometry.values()))
    # trimesh ignores the skin: it sees the bind mesh, the clothed rest pose (tests/test_export_gltf.py
    # checks the skinned pose).
    np.testing.assert_allclose(geom.vertices, avatar.rest_vertices[split.vertex_index], atol=1e-6)
    np.testing.assert_allclose(geom.visual.uv, mesh.uv, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(geom.visual.material.baseColorTexture.convert("RGB")), avatar.texture8)
    (loaded,) = load_meshes(path)
    assert len(loaded.vertices) == len(mesh.vertices) and loaded.texture.shape == (256, 256, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["avatar.glb"]  # no temporary left


def test_obj_export_writes_three_files_that_reload(avatar, tmp_path):
    from diffav.io.images import read_image
    from diffav.io.mesh import load_meshes

    paths = export_obj(avatar, tmp_path / "avatar.obj")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["avatar.mtl", "avatar.obj", "avatar.png"]
    assert {k: p.name for k, p in paths.items()} == {"obj": "avatar.obj", "mtl": "avatar.mtl", "png": "avatar.png"}
    assert "map_Kd avatar.png" in paths["mtl"].read_text()
    np.testing.assert_array_equal((read_image(paths["png"]) * 255 + 0.5).astype(np.uint8), avatar.texture8)
    (m,) = load_meshes(paths["obj"])
    assert len(m.faces) == len(avatar.faces) and m.texture.shape == (256, 256, 3)
    # The same surface: every reloaded vertex is an avatar vertex (6 decimals in the file).
    from scipy.spatial import cKDTree

    d, _ = cKDTree(avatar.vertices).query(m.vertices)
    assert d.max() < 2e-6


def test_obj_export_is_all_or_nothing(avatar, tmp_path, monkeypatch):
    from diffav.io import mesh

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mesh, "write_png", fail)  # the OBJ writer's texture write
    with pytest.raises(OSError):
        export_obj(avatar, tmp_path / "avatar.obj")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# Metrics


@pytest.fixture
def images():
    rng = np.random.default_rng(1)
    ref = rng.uniform(0.2, 0.8, (48, 64, 3))
    mask = np.zeros((48, 64), bool)
    mask[8:40, 16:48] = True
    return ref, mask


def test_identical_images_are_perfect(images):
    ref, mask = images
    assert masked_psnr(ref, ref.copy(), mask) == PSNR_CAP_DB  # capped, so JSON and means keep a number
    assert masked_ssim(ref, ref.copy(), mask) == pytest.approx(1.0, abs=1e-9)


def test_metrics_match_naive_references_and_ignore_the_background(images):
    ref, mask = images
    shifted = ref + 0.1 * mask[..., None]  # MSE 0.01 inside the mask: exactly 20 dB
    assert masked_psnr(shifted, ref, mask) == pytest.approx(20.0, abs=1e-9)
    noisy = ref + np.random.default_rng(2).normal(0, 0.05, ref.shape)
    m = compare_images(noisy, ref, mask)
    mse = np.mean((noisy - ref)[mask] ** 2)
    assert m["psnr"] == pytest.approx(10 * np.log10(1 / mse)) and m["psnr"] < 30
    assert m["ssim"] < 0.99 and m["pixels"] == mask.sum()
    outside = ref.copy()
    outside[~mask] = 0.0  # anything may happen outside the person
    assert compare_images(outside, ref, mask)["psnr"] == PSNR_CAP_DB
    assert math.isnan(masked_psnr(ref, ref, np.zeros_like(mask)))
    with pytest.raises(InputError):
        masked_psnr(ref, ref[:10], mask)


def test_error_heatmap(images):
    import cv2

    ref, mask = images
    worse = ref + 0.3 * mask[..., None]
    heat = error_heatmap(worse, ref, mask)
    assert heat.shape == ref.shape and heat.dtype == np.uint8
    top = cv2.applyColorMap(np.array([[255]], np.uint8), cv2.COLORMAP_INFERNO)[0, 0, ::-1]
    zero = cv2.applyColorMap(np.array([[0]], np.uint8), cv2.COLORMAP_INFERNO)[0, 0, ::-1]
    assert (heat[mask] == top).all()  # 0.3 is past the scale's end
    assert (error_heatmap(ref, ref, mask)[mask] == zero).all()


# ---------------------------------------------------------------------------------------------
# Re-render: the ground-truth maps must reproduce their photo


def test_ground_truth_maps_reproduce_the_photo(body, backend):
    """With the subject's own maps (as a perfect completion would give them), the re-render
    matches the photo; without the displacement it is clearly worse. Catches any misalignment
    of pose, shape, offsets, texture orientation or colour space between photo and avatar."""
    import cv2

    from diffav.avatar.rerender import rerender_check
    from diffav.demo import DemoSettings, render_photo, synthetic_subject

    cfg = DemoSettings(seed=0, index=0, res=128, spp=4, gt_uv_res=128, scan_texture_res=256)  # the subject its bounds were set on
    subj, scan = synthetic_subject(body, cfg)
    photo = render_photo(scan, cfg)
    r = 128
    tex = cv2.resize(subj.gt_texture, (r, r), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    gt = Completion(torch.from_numpy(tex).permute(2, 0, 1), torch.from_numpy(subj.segmentation.astype(np.int64)),
                    torch.zeros(3, r, r), torch.from_numpy(subj.displacement).permute(2, 0, 1))
    scores = {}
    for name, c in (("gt", gt), ("bare", Completion(gt.texture, gt.segmentation, gt.segmentation_colors, 0 * gt.displacement))):
        a = assemble_avatar(body, c, shape=subj.shape, pose=subj.pose, texture_size=256)
        mesh, _ = avatar_render_mesh(a)
        scores[name] = rerender_check(mesh, photo.camera, photo.srgb8, photo.surface.mask, photo.appearance, spp=4)["metrics"]
        if name == "gt":
            assert np.abs(a.vertices - subj.vertices).mean() < 5e-4  # metres
    assert scores["gt"]["psnr"] > 26 and scores["gt"]["ssim"] > 0.85, scores
    assert scores["gt"]["psnr"] > scores["bare"]["psnr"] + 4, scores


# ---------------------------------------------------------------------------------------------
# The demo


def test_turned_cameras_orbit_and_ignore_the_depth_size_ambiguity():
    """turned_camera about the rig's target and the vertical is orbit_camera at the added yaw
    (same sense, same framing); and a scene scaled about the photo camera's centre, seen from a
    camera turned about the scaled pivot, projects exactly as the original does: what lets the
    demo compare an avatar at the wrong depth with the truth from the side."""
    from diffav.demo import turned_camera
    from diffav.render.camera import RigConfig, orbit_camera

    rig = RigConfig(target=(0.1, 0.9, -0.05), subject_height=1.7, elevation=0.1, fov_x_deg=40.0)
    photo = orbit_camera(math.radians(10.0), 96, 96, rig)
    pivot = photo.R @ np.asarray(rig.target) + photo.t
    up = photo.R @ np.array([0.0, 1.0, 0.0])
    for dy in (90.0, 180.0, 270.0, -35.0):
        got, want = turned_camera(photo, pivot, up, dy), orbit_camera(math.radians(10.0 + dy), 96, 96, rig)
        np.testing.assert_allclose(got.R, want.R, atol=1e-9)
        np.testing.assert_allclose(got.t, want.t, atol=1e-9)
    pts = np.random.default_rng(0).uniform(-0.4, 0.4, (50, 3)) + np.asarray(rig.target)
    c, s = photo.center, 1.3
    big = c + s * (pts - c)  # 30 % larger and 30 % farther: the same photo
    np.testing.assert_allclose(photo.project(big)[0], photo.project(pts)[0], atol=1e-9)
    for dy in (90.0, 180.0):
        a = turned_camera(photo, pivot, up, dy).project(pts)[0]
        b = turned_camera(photo, s * pivot, up, dy).project(big)[0]
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_oracle_keypoints_read_back_as_a_users_would(tmp_path):
    """The oracle's keypoint file is an OpenPose BODY_25 person: the photo job's reader gets all
    23 keypoints back, feet included."""
    from diffav.demo import body25_json
    from diffav.photo.inputs import Photo, load_keypoints

    kp = np.concatenate([np.random.default_rng(3).uniform(5, 180, (23, 2)), np.ones((23, 1))], 1)
    path = tmp_path / "k.json"
    path.write_text(json.dumps(body25_json(kp)))
    got, warnings = load_keypoints(path, Photo(np.zeros((192, 192, 3), np.float32), None, "p.png", (192, 192)))
    assert warnings == []
    np.testing.assert_allclose(got, kp, atol=1e-3)


# The demo's tests run the whole job at a size MediaPipe still finds the person in (the photo
# job wants a person 96 pixels tall), with few fit iterations and tiny untrained models.
FAST_DEMO = {"res": 192, "views": 2, "spp": 2, "turntable_res": 64, "texture_size": 64, "gt_uv_res": 64, "scan_texture_res": 128,
             "novel_yaws": (90.0, 180.0), "keypoint_iters": 60, "silhouette_iters": 6, "silhouette_res": 96, "progress": False}
JOB_FILES = {"avatar.glb", "avatar.obj", "avatar.mtl", "avatar.png", "texture.png", "segmentation.png", "displacement.exr",
             "partial_texture.png", "partial_segmentation.png", "visibility.png", "fit.json", "turntable.gif", "photo.png", "report.json", "report.png"}


# The demo tests' subject. Subject 1 (used until 2026-12-22) sat on a knife-edge of MediaPipe's
# pose model at this size: on an AVX2 EPYC its photo came out as a person facing away (left and
# right swapped, the fit turned 128 degrees), while the same photo with 2 grey levels of noise
# came out facing the camera. Another CPU's kernels move MediaPipe's numbers by about that much,
# so the end-to-end bounds below held on one CPU only. Subject 5's detection is stable under such
# perturbations (test_demo_test_photo_is_detected_stably checks it).
DEMO_TEST_INDEX = 5


def _detection_spread(srgb8: np.ndarray, trials: int = 4) -> tuple[list[bool], float]:
    """MediaPipe's keypoints on a photo and on ``trials`` perturbed copies (2 grey levels of
    noise, 1-2 pixel shifts: about what another CPU's kernels change): whether each copy's
    shoulders face the camera, and the largest keypoint move (pixels, the shift taken out)."""
    from diffav.photo.detect import detect_person
    from diffav.photo.inputs import KEYPOINT_NAMES

    ls, rs = KEYPOINT_NAMES.index("left_shoulder"), KEYPOINT_NAMES.index("right_shoulder")
    base = detect_person(srgb8).keypoints
    rng = np.random.default_rng(0)
    facing, spread = [bool(base[ls, 0] >= base[rs, 0])], 0.0
    for t in range(trials):
        shift = t // 2
        img = np.roll(srgb8.astype(np.int16) + rng.integers(-2, 3, srgb8.shape), shift, axis=1)
        kp = detect_person(np.clip(img, 0, 255).astype(np.uint8)).keypoints
        facing.append(bool(kp[ls, 0] >= kp[rs, 0]))
        spread = max(spread, float(np.abs(kp[:17, :2] - base[:17, :2] - (shift, 0)).max()))
    return facing, spread


def test_demo_test_photo_is_detected_stably(backend, body):
    """The end-to-end demo test's bounds assume MediaPipe reads its photo the same way on any
    CPU: its keypoints move by a few pixels at most when the photo changes by rounding-sized
    amounts, and the person faces the camera in every copy (subject 1 failed this: one copy in
    six faced away, keypoints 74 pixels apart)."""
    pytest.importorskip("mediapipe")
    from diffav.demo import DemoSettings, render_photo, synthetic_subject

    cfg = DemoSettings(out="unused", seed=0, index=DEMO_TEST_INDEX, **FAST_DEMO)
    _, mesh = synthetic_subject(body, cfg)
    facing, spread = _detection_spread(render_photo(mesh, cfg).srgb8)
    assert all(facing) and spread < 6.0, (facing, spread)


@pytest.mark.usefixtures("one_torch_thread")
def test_demo_runs_as_a_user_with_no_ground_truth_input(tiny_models, tmp_path, backend):
    """By default the photo goes through the photo job with nothing but photo.png: MediaPipe's
    mask and keypoints, the shipped garment parser, the default focal length; the truth only
    grades the result."""
    import trimesh

    from diffav.demo import STAGES, DemoSettings, format_summary, run_demo
    from diffav.io.images import read_image
    from diffav.nn.parser import shipped_parser_path

    out = tmp_path / "demo"
    report = run_demo(DemoSettings(out=str(out), models=str(tiny_models), seed=0, index=DEMO_TEST_INDEX, **FAST_DEMO))
    assert {p.name for p in out.iterdir()} == JOB_FILES
    assert json.loads((out / "report.json").read_text()) == report
    assert report["mode"] == "as a user" and report["ground_truth_inputs"] == []
    labels = f"parser ({shipped_parser_path().name})" if shipped_parser_path().is_file() else "body-part prior (no garment parser found)"
    assert report["inputs"] == {"mask": "mediapipe", "keypoints": "mediapipe", "labels": labels,
                                "focal": "default 35 mm-equivalent 42 mm"}
    job = report["avatar_job"]
    assert job["photo"] == str(out / "photo.png") and job["settings"]["mask"] is None and job["settings"]["focal_px"] is None
    assert set(report["timings_s"]) >= {"load", *STAGES[:-1], "total"}
    pv, tr = report["metrics"]["photo_view"], report["metrics"]["truth"]
    # A body facing the camera sees about a quarter of the UV layout; a fit turned away (MediaPipe
    # taking the person's left for the right) sees far less: 0.16 on subject 1, which failed here.
    assert "optimise" in pv["what"] and 12 < pv["rerender"]["psnr"] < 18 and 0.2 < pv["uv_coverage"] < 0.33
    # MediaPipe's mask, 60 + 6 fit iterations: IoU 0.91 on an AVX2 EPYC (a fit turned away: 0.48).
    assert pv["fit_silhouette_iou"] > 0.75, pv
    assert [v["camera"] for v in tr["novel_views"]] == ["yaw_90", "yaw_180"]
    # The unseen views with this short fit: 0.54 (yaw 90) on an AVX2 EPYC; a fit turned away: 0.44.
    assert all(v["pixels"] > 0 and 0.4 < v["silhouette_iou"] <= 1 for v in tr["novel_views"]), tr["novel_views"]
    # The default's focal length, not the truth's (which it nearly equals since issue 23: 42 mm is a 40 degree photo's).
    assert tr["alignment"]["focal_px"]["used"] == pytest.approx(42 * math.hypot(192, 192) / math.hypot(36, 24), rel=1e-6)
    assert set(tr["uv"]) >= {"texture_psnr", "segmentation_accuracy", "displacement_mae_mm", "avatar_texture_psnr"}
    assert read_image(out / "photo.png").shape == (192, 192, 3)
    assert read_image(out / "report.png").shape[1] == 4 * 224  # two truth-avatar pairs: the widest row
    (geom,) = trimesh.load(out / "avatar.glb").geometry.values()
    assert geom.visual.material.baseColorTexture.size == (64, 64)
    text = format_summary(report, out)
    assert "demo (as a user)" in text and "what the fit and --refine optimise" in text and "ORACLE" not in text


@pytest.mark.usefixtures("one_torch_thread")
def test_oracle_demo_is_labelled_and_goes_through_the_photo_job(tiny_models, tmp_path, backend):
    """--oracle gives the same job the truth as a user's annotation files, and says so."""
    from diffav.demo import DemoSettings, format_summary, run_demo
    from diffav.io.images import read_label_map

    out = tmp_path / "oracle"
    report = run_demo(DemoSettings(out=str(out), models=str(tiny_models), oracle=True, seed=0, index=1, **FAST_DEMO))
    assert {p.name for p in out.iterdir()} == JOB_FILES | {"oracle_mask.png", "oracle_keypoints.json", "oracle_labels.png"}
    assert report["mode"] == "oracle" and report["ground_truth_inputs"] == ["mask", "keypoints", "labels", "focal"]
    assert report["inputs"] == {"mask": "user", "keypoints": "user", "labels": "user", "focal": "user (--focal-px)"}
    tr = report["metrics"]["truth"]
    assert tr["alignment"]["focal_px"]["used"] == pytest.approx(tr["alignment"]["focal_px"]["true"], rel=1e-6)
    assert set(np.unique(read_label_map(out / "oracle_labels.png"))) <= set(range(7))
    # The true mask, keypoints and focal length: the fit holds (IoU 0.89 when measured) and the
    # depth comes out near the truth's (0.88 of it after this short fit, where the default focal
    # length leaves it free to be 20 % off).
    assert report["metrics"]["photo_view"]["fit_silhouette_iou"] > 0.82, report["metrics"]["photo_view"]
    assert abs(tr["alignment"]["depth_ratio"] - 1) < 0.2, tr["alignment"]
    assert "demo (ORACLE" in format_summary(report, out)


def test_demo_rejects_a_missing_model_folder_on_one_line(tmp_path, capsys):
    from diffav.cli.main import main

    missing = tmp_path / "no_models"
    rc = main(["demo", "--models", str(missing), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"diffav: error: {missing}: model folder not found"]
    assert not (tmp_path / "o").exists()


def test_demo_without_mediapipe_says_so_on_one_line_before_writing(tmp_path, capsys, monkeypatch):
    """As a user the demo needs MediaPipe; without it, one line naming the extra and --oracle."""
    from diffav.cli.main import main
    from diffav.photo import detect

    monkeypatch.setattr(detect, "mediapipe_available", lambda: False)
    rc = main(["demo", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "diffav[photo]" in err[0] and "--oracle" in err[0], err
    assert not (tmp_path / "o").exists()


def test_demo_settings_are_checked():
    from diffav.demo import DemoSettings, run_demo

    for bad in ({"res": 0}, {"res": 128}, {"spp": -1}, {"seed": -1}, {"turntable_res": 1.5}, {"keypoint_iters": -1}):
        with pytest.raises(InputError):
            run_demo(DemoSettings(out="/nonexistent/never", **bad))
    with pytest.raises(InputError, match="cannot be written"):
        run_demo(DemoSettings(out=str(Path(__file__))))
