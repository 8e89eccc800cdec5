"""The avatar library and the demo job: assembly on the body, GLB/OBJ export and reload,
re-render metrics against naive references, the ground-truth maps reproducing their photo, and
the whole demo on untrained tiny models."""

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
    np.testing.assert_allclose(geom.vertices, mesh.vertices, atol=1e-6)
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
    from diffav.io import images

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(images, "write_png", fail)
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
    assert masked_psnr(ref, ref.copy(), mask) == math.inf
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
    assert compare_images(outside, ref, mask)["psnr"] == math.inf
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

    from diffav.avatar.demo import DemoSettings, render_photo, synthetic_subject
    from diffav.avatar.rerender import rerender_check

    cfg = DemoSettings(res=128, spp=4, gt_uv_res=128, scan_texture_res=256)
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


def test_demo_end_to_end_with_tiny_models(tiny_models, tmp_path, backend):
    import imageio.v3 as iio
    import trimesh

    from diffav.avatar.demo import STAGES, DemoSettings, format_summary, run_demo
    from diffav.io.images import read_exr, read_image, read_label_map

    out = tmp_path / "demo"
    cfg = DemoSettings(out=str(out), models=str(tiny_models), res=64, views=3, spp=1, turntable_res=48,
                       texture_size=64, gt_uv_res=64, scan_texture_res=128, novel_yaws=(90.0, 180.0), progress=False)
    report = run_demo(cfg)
    names = {"avatar.glb", "avatar.obj", "avatar.mtl", "avatar.png", "texture.png", "segmentation.png",
             "displacement.exr", "photo.png", "partial_texture.png", "turntable.gif", "report.json", "report.png"}
    assert {p.name for p in out.iterdir()} == names
    assert json.loads((out / "report.json").read_text()) == report
    assert set(report["timings_s"]) >= {"load", *STAGES[:-1], "total"}
    assert report["input"]["uv_res"] == R and 0 < report["input"]["uv_coverage"] < 0.7
    assert report["input"]["corruption"] is not None
    assert set(report["models"]) == {"texture", "segmentation", "displacement"}
    assert report["models"]["texture"]["meta"] == {"note": "untrained test model"}
    m = report["metrics"]
    assert 0 < m["rerender"]["psnr"] < 60 and -1 <= m["rerender"]["ssim"] <= 1
    assert [v["camera"] for v in m["novel_views"]] == ["yaw_90", "yaw_180"]
    assert all(v["pixels"] > 0 for v in m["novel_views"])
    assert read_image(out / "texture.png").shape == (R, R, 3)
    assert read_label_map(out / "segmentation.png").shape == (R, R)
    assert set(read_exr(out / "displacement.exr")) == {"disp.T", "disp.B", "disp.N"}
    assert read_image(out / "photo.png").shape == (64, 64, 3)
    assert iio.imread(out / "turntable.gif").shape[0] == 3
    assert read_image(out / "report.png").shape[1] == 6 * 192
    (geom,) = trimesh.load(out / "avatar.glb").geometry.values()
    assert geom.visual.material.baseColorTexture.size == (64, 64)
    assert "re-render vs photo" in format_summary(report, out)


def test_demo_rejects_a_missing_model_folder_on_one_line(tmp_path, capsys):
    from diffav.cli.main import main

    missing = tmp_path / "no_models"
    rc = main(["demo", "--models", str(missing), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"diffav: error: {missing}: model folder not found"]
    assert not (tmp_path / "o").exists()


def test_demo_settings_are_checked():
    from diffav.avatar.demo import DemoSettings, run_demo

    for bad in ({"res": 0}, {"res": 16}, {"spp": -1}, {"seed": -1}, {"turntable_res": 1.5}):
        with pytest.raises(InputError):
            run_demo(DemoSettings(out="/nonexistent/never", **bad))
    with pytest.raises(InputError, match="cannot be written"):
        run_demo(DemoSettings(out=str(Path(__file__))))
