"""The photo -> avatar job: input files and their errors, the body and camera fit on synthetic
photos with known body and camera, partial maps, the garment parser, refinement and the whole
``diffav avatar`` command (tiny untrained completion models: the pipeline, not its quality)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from diffav.errors import InputError, MissingDependencyError

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
FAST_FIT = dict(camera_iters=40, keypoint_iters=120, silhouette_iters=20, silhouette_res=128)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def synth(backend, body, tmp_path_factory):
    """A synthetic photo (seed 1, subject 3, 192 pixels) and its files."""
    from diffav.photo.synthetic import synthetic_photo

    sp = synthetic_photo(body, seed=1, index=3, res=192, spp=8)
    return sp, sp.write(tmp_path_factory.mktemp("synth_photo"))


@pytest.fixture(scope="module")
def fitted(synth, body):
    from diffav.photo.fit import FitConfig, fit_body

    sp, _ = synth
    return fit_body(body, sp.keypoints, sp.camera.K, 192, 192, sp.mask, [], FitConfig(**FAST_FIT))


def _photo(tmp_path, img, name="p.png"):
    from PIL import Image

    path = tmp_path / name
    Image.fromarray(img).save(path)
    return path


# ------------------------------------------------------------------------------ inputs


def test_keypoint_layouts(tmp_path):
    from diffav.photo.inputs import KEYPOINT_NAMES, Photo, load_keypoints

    photo = Photo(np.zeros((100, 80, 3), np.float32), None, "p.png", (80, 100))
    body25 = np.zeros((25, 3))
    body25[:, 0] = np.arange(25)
    body25[:, 1] = 50
    body25[:, 2] = 0.9
    (tmp_path / "op.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": body25.ravel().tolist()}]}))
    kp, warn = load_keypoints(tmp_path / "op.json", photo)
    assert kp.shape == (len(KEYPOINT_NAMES), 3) and not warn
    # BODY_25: 5 is the left shoulder, 2 the right one, 21 the left heel.
    assert kp[KEYPOINT_NAMES.index("left_shoulder"), 0] == 5 and kp[KEYPOINT_NAMES.index("right_shoulder"), 0] == 2
    assert kp[KEYPOINT_NAMES.index("left_heel"), 0] == 21
    # COCO-17 with visibility flags (0 unlabelled -> confidence 0, 2 -> 1).
    coco = [[10 + i, 20, 2 if i != 3 else 0] for i in range(17)]
    (tmp_path / "coco.json").write_text(json.dumps({"annotations": [{"keypoints": sum(coco, [])}]}))
    kp, _ = load_keypoints(tmp_path / "coco.json", photo)
    assert kp[3, 2] == 0 and kp[4, 2] == 1 and kp[17:, 2].max() == 0
    # OpenPose COCO-18: the neck (1) is dropped, the left eye is 15.
    c18 = np.tile([[30.0, 40.0, 1.0]], (18, 1))
    c18[15, 0] = 77
    (tmp_path / "c18.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": c18.ravel().tolist()}]}))
    kp, _ = load_keypoints(tmp_path / "c18.json", photo)
    assert kp[KEYPOINT_NAMES.index("left_eye"), 0] == 77


def test_several_people_in_keypoints_takes_the_largest(tmp_path):
    from diffav.photo.inputs import Photo, load_keypoints

    photo = Photo(np.zeros((300, 300, 3), np.float32), None, "p.png", (300, 300))
    small = [[10 + i, 10 + i, 1] for i in range(17)]
    big = [[100 + 5 * i, 50 + 10 * i, 1] for i in range(17)]
    (tmp_path / "k.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": sum(small, [])}, {"pose_keypoints_2d": sum(big, [])}]}))
    kp, warn = load_keypoints(tmp_path / "k.json", photo)
    assert kp[0, 0] == 100 and len(warn) == 1 and "2 people" in warn[0] and "[10, 10, 26, 26]" in warn[0]


def test_several_people_in_the_mask_warns_with_boxes():
    from diffav.photo.inputs import largest_person

    mask = np.zeros((200, 200), bool)
    mask[20:180, 20:60] = True  # the person
    mask[50:150, 120:150] = True  # somebody else
    keep, warn = largest_person(mask, None)
    assert keep[100, 40] and not keep[100, 130]
    assert len(warn) == 1 and "[120, 50, 149, 149]" in warn[0]


@pytest.mark.parametrize("case", ["not_image", "too_small", "mask_size", "corrupt_json", "no_person", "folder"])
def test_bad_inputs_one_line(tmp_path, case):
    from diffav.photo.inputs import load_keypoints, load_mask, load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    img = np.full((128, 96, 3), 90, np.uint8)
    path = _photo(tmp_path, img)
    with pytest.raises(InputError) as exc:
        if case == "not_image":
            (tmp_path / "x.jpg").write_bytes(b"this is no jpeg")
            load_photo(tmp_path / "x.jpg")
        elif case == "too_small":
            load_photo(_photo(tmp_path, np.zeros((40, 30, 3), np.uint8), "small.png"))
        elif case == "folder":
            load_photo(tmp_path)
        elif case == "mask_size":
            load_mask(_photo(tmp_path, np.zeros((64, 64), np.uint8), "m.png"), load_photo(path))
        elif case == "corrupt_json":
            (tmp_path / "k.json").write_text('{"people": [ {"pose_keypoints_2d": [1, 2,')
            load_keypoints(tmp_path / "k.json", load_photo(path))
        elif case == "no_person":
            mask = _photo(tmp_path, np.zeros((128, 96), np.uint8), "m.png")
            (tmp_path / "k.json").write_text(json.dumps({"keypoints": [[40, 10 + 5 * i, 1] for i in range(17)]}))
            gather_evidence(load_photo(path), PhotoAvatarConfig(photo=str(path), mask=str(mask), keypoints=str(tmp_path / "k.json")))
    msg = str(exc.value)
    assert "\n" not in msg and str(tmp_path) in msg
    expect = {"not_image": "not an image", "too_small": "too small", "mask_size": "64x64 but the photo is 96x128",
              "corrupt_json": "not a readable keypoint JSON", "no_person": "no person found", "folder": "is a folder"}[case]
    assert expect in msg


def test_missing_mediapipe_names_the_extra(tmp_path, monkeypatch):
    from diffav.photo import detect
    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    monkeypatch.setattr(detect, "mediapipe_available", lambda: False)
    path = _photo(tmp_path, np.full((128, 96, 3), 90, np.uint8))
    with pytest.raises(MissingDependencyError, match=r"diffav\[photo\]"):
        gather_evidence(load_photo(path), PhotoAvatarConfig(photo=str(path)))


def test_cut_off_person_warns_and_goes_on(synth, tmp_path):
    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, gather_evidence

    sp, _ = synth
    ys = np.nonzero(sp.mask.any(1))[0]
    cut = (ys.min() + ys.max()) // 2 + 30  # through the thighs
    path = _photo(tmp_path, np.ascontiguousarray(sp.srgb8[:cut]))
    mask = _photo(tmp_path, (sp.mask[:cut] * 255).astype(np.uint8), "m.png")
    kp = [[float(x), float(y), 1.0 if y < cut else 0.0] for x, y, _ in sp.keypoints[:17]]
    (tmp_path / "k.json").write_text(json.dumps({"keypoints": kp}))
    ev = gather_evidence(load_photo(path), PhotoAvatarConfig(photo=str(path), mask=str(mask), keypoints=str(tmp_path / "k.json")))
    assert ev.cut_off == ["bottom"] and any("cut off by the frame" in w for w in ev.warnings)


def test_exif_focal_and_large_photos(tmp_path):
    """A JPEG's EXIF 35 mm-equivalent focal length sets the intrinsics; a large photo is worked
    on scaled down, and fit.json's camera is in the original's pixels."""
    from PIL import Image

    from diffav.photo.inputs import load_photo
    from diffav.photo.pipeline import PhotoAvatarConfig, intrinsics_for

    ex = Image.Exif()
    ex.get_ifd(0x8769)[0xA405] = 28
    Image.fromarray(np.full((1500, 2000, 3), 90, np.uint8)).save(tmp_path / "f.jpg", exif=ex)
    p = load_photo(tmp_path / "f.jpg", max_side=1000)
    assert p.focal_35mm == 28 and (p.width, p.height) == (1000, 750) and p.scale == 0.5
    K, focal = intrinsics_for(p, PhotoAvatarConfig(photo="f.jpg"))
    assert "EXIF" in focal["source"] and math.isclose(focal["focal_px"], 28 * 2500 / math.hypot(36, 24), rel_tol=1e-6)
    assert math.isclose(K[0, 0], focal["focal_px"] / 2)


def test_rgba_cut_out_serves_as_mask(tmp_path):
    from diffav.photo.inputs import load_photo

    img = np.zeros((128, 128, 4), np.uint8)
    img[..., :3] = 120
    img[20:110, 40:90, 3] = 255
    p = load_photo(_photo(tmp_path, img))
    assert p.alpha is not None and (p.alpha > 0.5).sum() == 90 * 50


# ------------------------------------------------------------------------------ fit


@pytest.mark.float_sensitive
def test_fit_recovers_synthetic_body_and_camera(synth, fitted, body):
    """Tolerances: keypoints within 2 px (192-px photo); silhouette IoU >= 0.9 after the
    silhouette stage and better than before it; the body's orientation relative to the camera
    within 8 degrees; its depth within 10 %; joints within 6 cm after aligning the hips."""
    import roma

    sp, _ = synth
    m = fitted.metrics
    assert m["keypoint_error_px"]["silhouette"] < 2.0
    assert m["silhouette_iou"]["silhouette"] >= 0.9 > m["silhouette_iou"]["keypoints"]
    with torch.no_grad():
        gt = body(pose=torch.from_numpy(sp.pose)[None], shape=torch.from_numpy(sp.shape)[None]).joints[0].numpy()
    jg = gt @ sp.camera.R.T + sp.camera.t
    jf = fitted.joints @ fitted.camera.R.T + fitted.camera.t
    hips_g, hips_f = jg[11:13].mean(0), jf[11:13].mean(0)
    assert abs(hips_f[2] / hips_g[2] - 1) < 0.10
    assert np.linalg.norm((jg - hips_g) - (jf - hips_f), axis=1).mean() < 0.06

    def cam_from_body(cam, pose):
        return cam.R @ roma.rotvec_to_rotmat(torch.as_tensor(pose[0], dtype=torch.float64)).numpy()

    d = cam_from_body(sp.camera, sp.pose).T @ cam_from_body(fitted.camera, fitted.pose)
    assert math.degrees(math.acos(np.clip((np.trace(d) - 1) / 2, -1, 1))) < 8.0


def _summation_bound(n: int, magnitude: float, dtype: torch.dtype) -> float:
    """Higham's worst-case bound on the rounding error of a sum of ``n`` terms whose absolute
    values add up to ``magnitude``: gamma_n = n u / (1 - n u), u the unit roundoff of ``dtype``.
    It holds whatever order a CPU's kernels add the terms in (AVX2, AVX-512, scalar)."""
    u = torch.finfo(dtype).eps / 2
    return n * u / (1 - n * u) * magnitude


@pytest.mark.float_sensitive
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_closed_form_body_terms_match_the_full_forward(body, body64, dtype):
    """The fit's keypoint model and the surface phase's offset directions
    (:mod:`diffav.fit.skinning`) give what ``AnnyBody.forward`` gives, to float rounding, with
    the gradients the fit follows (a random pose and body: a wrong bone, weight or frame would be
    off by centimetres).

    The two paths add the same terms in different orders, so they agree to rounding only. The
    bound is the worst-case rounding error of the longer sum, not a value one CPU printed: a joint
    is a convex blend (the regressor's weights add up to 1) of up to ``nnz`` skinned vertices, each
    a blend of 4 bone transforms of a rest position made of 1 + C blend shapes, every term at most
    about the body's extent (~1 m) in size. In float64 that bound is ~1e-12 m, so the identity
    itself is checked; in float32 it is ~3e-4 m (the AVX2 EPYC differed by 1.48e-5, the AVX-512
    machine by under 2e-6), still 30 times under the centimetre a wrong bone would cost.
    """
    from diffav.fit.skinning import KeypointModel, offset_directions, posed_vertices
    from diffav.photo.prior import PhotoSpace

    body = body64 if dtype == torch.float64 else body
    regressor = body._keypoints.regression_weights
    nnz = int((regressor != 0).sum(1).max())
    blend = 1 + body._anny.blendshapes.shape[0]
    g = torch.Generator().manual_seed(4)
    pose = (torch.randn(1, body.num_joints, 3, generator=g) * 0.3).to(dtype).requires_grad_(True)
    shape = torch.rand(1, body.shape_dim, generator=g).to(dtype).requires_grad_(True)
    full = body(pose=pose, shape=shape).joints
    extent = float(body(pose=pose, shape=shape).vertices.detach().abs().max())
    # The longest sum: the regressor's vertices, each through 4 bones (a 4-term product each) and C blend shapes.
    joint_bound = _summation_bound(nnz + 4 * 4 + blend + body.num_joints, extent, dtype)
    vertex_bound = _summation_bound(4 * 4 + blend, extent, dtype)
    assert joint_bound < 1e-3  # still far below the centimetres of a real break
    mine = KeypointModel(body)(pose, shape)
    assert float((full - mine).detach().abs().max()) < joint_bound
    w = torch.randn(full.shape, generator=g).to(dtype)
    gp_full, gs_full = torch.autograd.grad((full * w).sum(), (pose, shape))
    gp, gs = torch.autograd.grad((mine * w).sum(), (pose, shape))

    def close(a, b, n):  # componentwise, against the largest component (the sums mix signs)
        return float((a - b).abs().max()) <= _summation_bound(n, float(b.abs().max()) * max(1.0, float(w.abs().max())), dtype)

    # Gradients: each back through the same sums, and the chain of up to num_joints bone transforms.
    n_grad = nnz + blend + 4 * body.num_joints
    assert close(gp, gp_full, n_grad) and close(gs, gs_full, n_grad)

    # One skinning for the silhouette loops: the clothed vertices exactly, the keypoints from
    # the same bone transforms, and the gradients of both.
    off = (torch.randn(1, body.num_vertices, 3, generator=g) * 0.01).to(dtype).requires_grad_(True)
    ref = body(pose=pose, shape=shape, offsets=off)
    v, j = KeypointModel(body).with_vertices(pose, shape, off)
    assert float((ref.vertices - v).detach().abs().max()) < vertex_bound and float((ref.joints - j).detach().abs().max()) < joint_bound
    assert float((posed_vertices(body, pose, shape, off) - v).detach().abs().max()) == 0
    wv = torch.randn(v.shape, generator=g).to(dtype)
    want = torch.autograd.grad((ref.vertices * wv).sum() + (ref.joints * w).sum(), (pose, shape, off))
    got = torch.autograd.grad((v * wv).sum() + (j * w).sum(), (pose, shape, off))
    for a, b in zip(got, want):
        # The vertex gradients of pose and shape add up over every vertex.
        assert close(a, b, body.num_vertices + n_grad)

    normals = PhotoSpace(body).rest_normals
    off0 = (torch.randn(1, body.num_vertices, 3, generator=g) * 0.01).to(dtype)
    d = (torch.randn(body.num_vertices, generator=g) * 0.02).to(dtype)
    with torch.no_grad():
        p, s = pose.detach(), shape.detach()
        want = body(pose=p, shape=s, offsets=off0 + (d[:, None] * normals)[None]).vertices[0]
        got = body(pose=p, shape=s, offsets=off0).vertices[0] + d[:, None] * offset_directions(body, p, s, normals)
    # Two skinnings of the rest position and one of the offset, added: three vertex sums.
    assert float((want - got).abs().max()) < 3 * vertex_bound


def test_partial_maps_never_take_background(synth, fitted, body):
    from diffav.photo.partial import photo_partial_maps

    sp, _ = synth
    img = sp.srgb8.astype(np.float32) / 255.0
    img[~sp.mask] = (1.0, 0.0, 1.0)  # magenta background
    pm = photo_partial_maps(img, sp.mask, body, fitted.clothed_vertices, fitted.camera, 64, sp.labels)
    assert pm.coverage > 0.15
    tex = pm.texture[pm.visibility]
    magenta = (tex[:, 0] > 0.6) & (tex[:, 1] < 0.25) & (tex[:, 2] > 0.6)
    assert magenta.mean() < 0.002
    seen = pm.segmentation[pm.visibility]
    assert seen.max() <= 6 and (seen > 0).mean() > 0.95 and pm.segmentation[~pm.visibility].max() == 0
    assert pm.confidence[~pm.visibility].max() == 0 and pm.confidence[pm.visibility].min() > 0.2


# ------------------------------------------------------------------------------ refinement


@pytest.fixture(scope="module")
def pre_refine(synth, fitted, body, tiny_models):
    """The avatar the job would refine: the fitted body, the (untrained) completion, the
    photo's own colours on the texels it sees."""
    from diffav.avatar.assemble import assemble_avatar
    from diffav.completion.model import Completer
    from diffav.photo.inputs import load_photo
    from diffav.photo.partial import photo_partial_maps
    from diffav.photo.pipeline import complete_maps, photo_texture

    sp, files = synth
    photo = load_photo(str(files["photo"]), 1024)
    completer = Completer.load(tiny_models)
    partial = photo_partial_maps(photo.srgb, sp.mask, body, fitted.clothed_vertices, fitted.camera, completer.uv_res, sp.labels)
    avatar = assemble_avatar(body, complete_maps(completer, partial), shape=fitted.shape, pose=fitted.pose, texture_size=256)
    return photo_texture(avatar, photo, sp.mask, body, fitted), partial, photo


def test_person_window_and_texel_footprint():
    from diffav.photo.inputs import person_window
    from diffav.photo.refine import texel_footprint

    m = np.zeros((40, 60), bool)
    m[10:20, 30:35] = True
    assert person_window(m, 3) == (27, 7, 38, 23)
    assert person_window(m, 50) == (0, 0, 60, 40)
    assert person_window(np.zeros((5, 7), bool), 2) == (0, 0, 7, 5)
    # A sample on a texel centre puts its whole weight there; one between four texels splits it.
    uv = np.array([[2.5 / 8, 1 - 3.5 / 8], [3.0 / 8, 1 - 5.0 / 8]])
    seen = texel_footprint(uv, np.array([1.0, 2.0]), 8)
    assert seen.sum() == pytest.approx(3.0)
    assert seen[3, 2] == pytest.approx(1.0)
    np.testing.assert_allclose(seen[4:6, 2:4], 0.5)


def test_refinement_gives_each_garment_the_photos_exposure():
    """exposure_gains: per label, the median ratio of photo to prediction over its samples (a few
    outliers do not move it), clipped; label 0, and labels with too few samples, keep 1."""
    from diffav.photo.refine import exposure_gains

    rng = np.random.default_rng(0)
    labels = np.repeat([0, 2, 3, 4], [300, 300, 300, 10])
    ratio = np.ones((len(labels), 3)) + rng.normal(0, 0.01, (len(labels), 3))
    ratio[labels == 0] = 3.0
    ratio[labels == 2] *= 0.6
    ratio[labels == 3] *= np.array([1.5, 1.4, 5.0])  # blue beyond the limit
    ratio[labels == 3][:20] = 50.0  # outliers
    ratio[labels == 4] = 1.8
    g = exposure_gains(ratio, labels, 6, min_samples=100)
    np.testing.assert_allclose(g[2], 0.6, atol=0.01)
    np.testing.assert_allclose(g[3], [1.5, 1.4, 2.0], atol=0.02)
    np.testing.assert_array_equal(g[[0, 1, 4, 5]], 1.0)


def test_refinement_carries_the_exposure_to_the_texels_of_the_label_it_was_measured_on():
    """_carry_exposure, on samples of one texel of label 2 (top-left of the label map, v near 1)
    whose pixels the photo shows at half the predicted brightness: every texel of label 2 halves
    (the label's unseen ones too), label 3's stay. Fails if the samples' texel lookup is flipped
    (v up against row 0) or the gain is not applied."""
    from diffav.photo.refine import _carry_exposure

    R, T, n = 8, 32, 300
    labels = np.full((R, R), 3, np.int64)
    labels[:2, :2] = 2  # rows 0-1: v in (0.75, 1]
    tex0 = torch.full((1, 3, T, T), 0.4)
    uv = torch.tensor([[0.1, 0.9]]).repeat(n, 1)
    grid = torch.stack([uv[:, 0] * 2 - 1, (1 - uv[:, 1]) * 2 - 1], -1)[None, None]
    owner = torch.arange(n)
    S = torch.ones(n, 3)
    target = torch.full((n, 3), 0.2)
    out, gains = _carry_exposure(tex0, grid, owner, S, target, np.ones(n), labels, n)
    np.testing.assert_allclose(gains[2], 0.5, atol=1e-6)
    np.testing.assert_array_equal(gains[3], 1.0)
    big = np.kron(labels, np.ones((T // R, T // R), np.int64))
    img = out[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(img[big == 2], 0.2, atol=1e-6)
    np.testing.assert_allclose(img[big == 3], 0.4, atol=1e-6)


def test_surface_phase_tightens_the_outline(synth, fitted, body, pre_refine):
    """Per-vertex offsets moved by the differentiable silhouette raise the outline's IoU with
    the mask; most vertices stay put (median change under 3 mm) and none moves far."""
    from diffav.photo.refine import RefineConfig, refine_surface

    sp, _ = synth
    avatar = pre_refine[0]
    _, offsets, _, info = refine_surface(avatar, sp.mask, fitted.camera, body, RefineConfig(surface_iters=25, lr_surface=0.002))
    # From the untrained test models' clothing (IoU about 0.86) to about 0.95 here.
    assert info["surface_iou_last"] > info["surface_iou_first"] + 0.05, info
    assert info["surface_iou_last"] > 0.93, info
    change = np.linalg.norm(offsets - avatar.offsets, axis=1)
    assert 0.002 < change.max() < 0.06 and np.median(change) < 0.003, (change.max(), np.median(change))


def test_surface_phase_goes_coarse_then_fine(synth, fitted, body, pre_refine):
    """The first steps render at the coarse size (at most three quarters of them), and the state
    kept is one a full-resolution step saw: the offsets differ from the start and the loss is
    finite (the coarse steps are ranked out with an infinite value)."""
    from diffav.photo.refine import RefineConfig, refine_surface

    sp, _ = synth
    avatar = pre_refine[0]
    _, offsets, _, info = refine_surface(avatar, sp.mask, fitted.camera, body,
                                         RefineConfig(surface_iters=8, surface_coarse_iters=30, surface_coarse_res=96))
    assert info["surface_coarse_iters"] == 6
    assert max(info["surface_coarse_window"]) < max(info["surface_window"])
    assert np.isfinite(info["surface_loss_best"]) and np.isfinite(info["surface_loss_first"])
    assert info["surface_best_iter"] is not None and info["surface_best_iter"] >= 6
    assert np.abs(offsets - avatar.offsets).max() > 0


def test_refinement_is_deterministic_and_lowers_the_error(synth, fitted, body, pre_refine):
    """The same input gives the same refined avatar (Dr.Jit's backward on one thread), and the
    re-render error falls."""
    import drjit as dr

    from diffav.avatar.assemble import avatar_render_mesh
    from diffav.photo.flat import rerender_flat
    from diffav.photo.refine import RefineConfig, refine_avatar

    sp, _ = synth
    avatar, partial, photo = pre_refine
    cfg = RefineConfig(iters=6, surface_iters=6, texture_iters=30, shading_spp=8)
    threads = dr.thread_count()
    dr.set_thread_count(max(2, threads))  # several threads, as on any real machine
    try:
        a = refine_avatar(avatar, partial, photo, sp.mask, fitted, body, cfg, check_spp=8)
        b = refine_avatar(avatar, partial, photo, sp.mask, fitted, body, cfg, check_spp=8)
    finally:
        dr.set_thread_count(threads)
    np.testing.assert_array_equal(a.avatar.vertices, b.avatar.vertices)
    np.testing.assert_array_equal(a.avatar.texture, b.avatar.texture)
    before = rerender_flat(avatar_render_mesh(avatar)[0], fitted.camera, photo.srgb, sp.mask, 8)["metrics"]
    assert a.rerender["metrics"]["psnr"] > before["psnr"] + 2.0, (before, a.rerender["metrics"])


# ------------------------------------------------------------------------------ the command


def test_avatar_command_end_to_end_with_refinement(synth, tiny_models, tmp_path):
    from diffav.cli.avatar_cmd import main

    sp, files = synth
    out = tmp_path / "out"
    rc = main([str(files["photo"]), "--out", str(out), "--mask", str(files["mask"]), "--keypoints", str(files["keypoints"]),
               "--labels", str(files["labels"]), "--models", str(tiny_models), "--focal-px", str(sp.camera.K[0, 0]),
               "--keypoint-iters", "80", "--silhouette-iters", "8", "--silhouette-res", "96", "--refine", "--refine-iters", "12", "--refine-surface-iters", "10",
               "--views", "3", "--turntable-res", "64", "--spp", "4", "--texture-size", "128", "--repose", "walk",
               "--reshape", "weight=0.9", "--no-progress"])
    assert rc == 0
    for name in ("avatar.glb", "avatar.obj", "avatar.mtl", "avatar.png", "texture.png", "segmentation.png", "displacement.exr",
                 "fit.json", "report.json", "report.png", "turntable.gif", "repose.gif", "reshape.gif", "partial_texture.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    fit = json.loads((out / "fit.json").read_text())
    assert fit["camera"]["width"] == 192 and len(fit["pose"]) == 104 and set(fit["shape"]) >= {"height", "weight"}
    assert np.allclose(fit["camera"]["K"][0][0], sp.camera.K[0, 0])
    rep = json.loads((out / "report.json").read_text())
    m = rep["metrics"]
    assert m["refined"]["mae"] < m["rerender"]["mae"] and m["refined"]["psnr"] > m["rerender"]["psnr"]
    assert set(rep["timings_s"]) >= {"fit", "partial maps", "completion", "export", "animations", "total"}


@pytest.mark.parametrize("method", ["model", "guided", "mirror", "telea", "mean-part", "prior"])
def test_every_completion_option_completes_the_photo_partial(synth, fitted, body, tiny_models, method):
    """--completion on the fitted photo's partial maps: every texel of the layout is filled, a
    baseline keeps the photo's seen texels as they are, and the displacement comes from the
    network on the segmentation chosen."""
    from diffav.completion.guided import apply_gain
    from diffav.completion.model import Completer
    from diffav.photo.partial import photo_partial_maps
    from diffav.photo.pipeline import complete_maps

    sp, _ = synth
    completer = Completer.load(tiny_models)
    ctx = completer.ctx
    partial = photo_partial_maps(sp.srgb8 / 255.0, sp.mask, body, fitted.clothed_vertices, fitted.camera, completer.uv_res, sp.labels)
    c = complete_maps(completer, partial, method)
    r = completer.uv_res
    assert c.texture.shape == (3, r, r) and c.segmentation.shape == (r, r) and c.displacement.shape == (3, r, r)
    seg = c.segmentation.numpy()
    assert seg[ctx.layout].min() >= 1  # no background on the body
    tex = c.texture.numpy()
    assert np.isfinite(tex).all() and 0 <= tex.min() and tex.max() <= 1
    if method != "model":
        seen = partial.visibility & ctx.layout
        photo = partial.texture if c.photo_gain is None else apply_gain(partial.texture, c.photo_gain[seg])  # guided: the exposure corrected
        assert np.abs(tex[:, seen] - photo[seen].T).max() < 1e-5
        # Unseen texels are filled by the baseline, not left at the partial map's zeros.
        unseen = ctx.layout & ~partial.visibility
        assert (tex[:, unseen].sum(0) > 0.05).mean() > 0.95
    if method == "prior":  # built on the networks' segmentation
        assert torch.equal(c.segmentation, complete_maps(completer, partial, "model").segmentation)


def test_avatar_command_with_a_baseline_completion(synth, tiny_models, tmp_path):
    """diffav avatar --completion mirror, end to end: the report names the method and carries the
    garment-consistency score; --glb-pose rest stands the GLB's scene in Anny's rest pose."""
    from diffav.avatar.gltf import read_glb
    from diffav.cli.avatar_cmd import main

    _, files = synth
    out = tmp_path / "out"
    rc = main([str(files["photo"]), "--out", str(out), "--mask", str(files["mask"]), "--keypoints", str(files["keypoints"]),
               "--labels", str(files["labels"]), "--models", str(tiny_models), "--completion", "mirror",
               "--keypoint-iters", "60", "--silhouette-iters", "4", "--silhouette-res", "96", "--views", "0",
               "--turntable-res", "64", "--spp", "4", "--texture-size", "128", "--glb-pose", "rest", "--no-progress"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["input"]["completion"] == "mirror"
    assert read_glb((out / "avatar.glb").read_bytes())[0]["asset"]["extras"]["pose"] == "rest"
    gc = rep["metrics"]["garment_consistency"]
    assert gc is not None and set(gc) >= {"labels", "worst_delta_e"}
    assert set(rep["metrics"]["garment_consistency_natural_range"]) == {"skin", "hair", "upper", "lower"}


def test_unknown_completion_is_one_line_and_writes_nothing(tmp_path, capsys):
    from diffav.cli.avatar_cmd import main

    img = np.full((64, 64, 3), 128, np.uint8)
    from PIL import Image

    Image.fromarray(img).save(tmp_path / "p.png")
    assert main([str(tmp_path / "p.png"), "--out", str(tmp_path / "o"), "--completion", "magic", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "magic" in err[0] and "prior" in err[0]
    assert not (tmp_path / "o").exists()


def test_avatar_command_bad_input_exit_2(tmp_path, capsys):
    from diffav.cli.avatar_cmd import main

    (tmp_path / "x.png").write_text("no image")
    assert main([str(tmp_path / "x.png"), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an image" in err[0]


def test_pose_and_reshape_options_checked_first(tmp_path, body):
    from diffav.photo.animate import load_pose_frames, parse_reshape

    with pytest.raises(InputError, match="unknown phenotype"):
        parse_reshape("fatness=0.3")
    with pytest.raises(InputError, match=r"in \[0, 1\]"):
        parse_reshape("weight=3")
    (tmp_path / "p.json").write_text(json.dumps({"pose": [[0, 0, 0]] * 5}))
    with pytest.raises(InputError, match="104"):
        load_pose_frames(tmp_path / "p.json", body)
    with pytest.raises(InputError, match="not found"):
        load_pose_frames(tmp_path / "nope.json", None)


def test_the_job_runs_torch_on_the_threads_it_is_given(tmp_path):
    """Stages hold torch to the configured threads inside each stage and restore them after;
    --torch-threads 0 is bad input."""
    from diffav.photo.pipeline import PhotoAvatarConfig, Stages

    before = torch.get_num_threads()
    st = Stages(False, 2, torch_threads=1)
    assert st.run("a", torch.get_num_threads) == 1
    assert torch.get_num_threads() == before
    assert Stages(False, 1).run("b", torch.get_num_threads) == before
    with pytest.raises(InputError, match="--torch-threads"):
        PhotoAvatarConfig(photo=str(tmp_path / "x.png"), torch_threads=0).validate()


def test_anny_shipped_t_pose_raises_the_arms(body):
    from diffav.anim.pose import load_pose_frames, shipped_poses

    assert "t-pose" in shipped_poses()
    pose = load_pose_frames("t-pose", body)[0]
    with torch.no_grad():
        j = body(pose=torch.from_numpy(pose)[None]).joints[0].numpy()
    names = body.joint_names
    for side in ("left", "right"):  # arms horizontal: the wrist at shoulder height
        assert abs(j[names.index(f"{side}_wrist"), 1] - j[names.index(f"{side}_shoulder"), 1]) < 0.05


# ------------------------------------------------------------------------------ parser


def test_parser_trains_saves_and_parses(synth, tmp_path):
    from diffav.nn.parser import GarmentParser

    sys.path.insert(0, str(ROOT / "train"))
    import train_parser

    sp, _ = synth
    for i in range(2):  # a dataset folder of two views, as 'diffav dataset build' writes them
        v = tmp_path / "ds" / "subjects" / f"s{i}" / "frontal" / "000"
        v.mkdir(parents=True)
        _photo(v, sp.srgb8, "rgb.png")
        _photo(v, (sp.mask * 255).astype(np.uint8), "mask.png")
        _photo(v, sp.labels.astype(np.uint8), "segmentation.png")
    weights = tmp_path / "parser.safetensors"
    summary = train_parser.train(train_parser.parse_args(["--data", str(tmp_path / "ds"), "--test", str(tmp_path / "ds"), "--out", str(weights),
                                                          "--steps", "2", "--batch", "2", "--crop", "64", "--width", "8", "--log-every", "1"]))
    assert summary["steps"] == 2 and 0.0 <= summary["held_out"]["miou"] <= 1.0
    parser = GarmentParser.load(weights)
    lab = parser.parse(sp.srgb8 / 255.0, sp.mask)
    assert lab.shape == sp.mask.shape and lab[~sp.mask].max() == 0 and lab[sp.mask].min() >= 1 and lab.max() <= 6
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(InputError, match="not a readable safetensors"):
        GarmentParser.load(weights)


def test_shipped_parser_labels_synthetic_photo(synth):
    """The shipped parser on a synthetic photo it has not seen: most person pixels right."""
    from diffav.nn.parser import GarmentParser, miou, shipped_parser_path

    # The parser ships in the package: a missing one is a broken install, not a skip.
    assert shipped_parser_path().is_file(), f"no shipped garment parser at {shipped_parser_path()}"
    sp, _ = synth
    lab = GarmentParser.load(shipped_parser_path()).parse(sp.srgb8 / 255.0, sp.mask)
    assert miou(lab, sp.labels, 7)[0] > 0.75  # measured 0.812 on this photo


# ------------------------------------------------------------------------------ MediaPipe and the real photo


def test_mediapipe_finds_synthetic_person(synth):
    from diffav.photo.detect import detect_person, mediapipe_available

    # make test installs MediaPipe into the venv: without it the real photo front end is broken, a failure.
    assert mediapipe_available(), "mediapipe does not import (make test installs mediapipe==0.10.14 into .venv)"
    sp, _ = synth
    det = detect_person(sp.srgb8)
    assert det.found
    iou = (det.mask & sp.mask).sum() / (det.mask | sp.mask).sum()
    assert iou > 0.7
    seen = det.keypoints[:17, 2] > 0.5
    err = np.linalg.norm(det.keypoints[:17, :2] - sp.keypoints[:17, :2], axis=1)[seen]
    assert np.median(err) < 0.05 * 192


def test_real_photo_end_to_end(tmp_path, backend):
    """ryota.png (PIFu's sample, MIT; a copy ships in tests/data) as a user runs it: the photo
    alone (its alpha is opaque, so MediaPipe finds the mask as well as the keypoints), the shipped parser and models, the
    default focal length. report.png is written and the fit holds."""
    from diffav.completion.model import Completer, shipped_models_dir
    from diffav.photo.fit import FitConfig
    from diffav.photo.pipeline import PhotoAvatarConfig, run_photo_avatar

    cfg = PhotoAvatarConfig(photo=str(DATA / "ryota.png"), out=str(tmp_path / "out"), views=2, turntable_res=96, spp=4,
                            texture_size=256, max_side=384, progress=False)
    rep = run_photo_avatar(cfg, FitConfig(camera_iters=40, keypoint_iters=120, silhouette_iters=12, silhouette_res=128))
    assert rep["input"]["sources"] == {"mask": "mediapipe", "keypoints": "mediapipe"}
    assert rep["input"]["labels"].startswith("parser")
    assert rep["metrics"]["partial"]["uv_res"] == Completer.load(shipped_models_dir()).uv_res  # the shipped models
    assert (tmp_path / "out" / "report.png").stat().st_size > 10000
    assert rep["metrics"]["fit"]["silhouette_iou"] > 0.8 and rep["metrics"]["fit"]["keypoint_error_px"] < 8.0


# ------------------------------------------------------------------------------ several photos


def test_batch_configs_check_every_photo_first(tmp_path):
    from diffav.photo.batch import batch_configs
    from diffav.photo.pipeline import PhotoAvatarConfig

    a, b = _photo(tmp_path, np.full((64, 64, 3), 9, np.uint8), "a.png"), _photo(tmp_path, np.full((64, 64, 3), 9, np.uint8), "b.png")
    base = PhotoAvatarConfig(out=str(tmp_path / "out"))
    cfgs = batch_configs(base, [str(a), str(b)])
    assert [c.photo for c in cfgs] == [str(a), str(b)] and [Path(c.out).name for c in cfgs] == ["a", "b"]
    with pytest.raises(InputError, match="nope.png: photo not found"):
        batch_configs(base, [str(a), str(tmp_path / "nope.png")])
    (tmp_path / "sub").mkdir()
    _photo(tmp_path / "sub", np.zeros((64, 64, 3), np.uint8), "a.png")
    with pytest.raises(InputError, match="share the output folder"):
        batch_configs(base, [str(a), str(tmp_path / "sub" / "a.png")])
    with pytest.raises(InputError, match="--mask belong to one photo"):
        batch_configs(PhotoAvatarConfig(out=str(tmp_path / "out"), mask=str(a)), [str(a), str(b)])
    with pytest.raises(InputError, match="--spp"):
        batch_configs(PhotoAvatarConfig(out=str(tmp_path / "out"), spp=0), [str(a), str(b)])
    with pytest.raises(InputError, match="a.png"):  # --out is a file: one error, before any photo
        batch_configs(PhotoAvatarConfig(out=str(a)), [str(a), str(b)])
    assert not (tmp_path / "out").exists()  # nothing written by the checks


def test_finished_needs_the_same_settings_and_a_report_newer_than_the_photo(tmp_path):
    import os
    from dataclasses import asdict, replace

    from diffav.photo.batch import batch_configs, finished
    from diffav.photo.pipeline import PhotoAvatarConfig

    a = _photo(tmp_path, np.full((64, 64, 3), 9, np.uint8), "a.png")
    cfg = batch_configs(PhotoAvatarConfig(out=str(tmp_path / "out")), [str(a)])[0]
    assert not finished(cfg)  # nothing there
    Path(cfg.out).mkdir(parents=True)
    (Path(cfg.out) / "report.json").write_text(json.dumps({"settings": asdict(replace(cfg, progress=not cfg.progress))}))
    assert finished(cfg)  # the progress bar changes no output
    assert not finished(replace(cfg, views=cfg.views + 1))
    (Path(cfg.out) / "report.json").write_text("{ half written")
    assert not finished(cfg)
    (Path(cfg.out) / "report.json").write_text(json.dumps({"settings": asdict(cfg)}))
    t = (Path(cfg.out) / "report.json").stat().st_mtime
    os.utime(a, (t + 10, t + 10))  # the photo changed after the report
    assert not finished(cfg)


def test_avatar_command_on_several_photos_resumes_and_matches_single_runs(tiny_models, tmp_path, capsys, monkeypatch):
    """Two photos in one process give the bits two separate runs give; a second run skips both;
    a bad third photo is one line, exit 2, and the others stay."""
    import shutil

    from diffav.cli.avatar_cmd import main

    pytest.importorskip("mediapipe")
    src = ROOT / "tests" / "data" / "ryota.png"
    for n in ("a", "b"):
        shutil.copy(src, tmp_path / f"{n}.png")
    opts = ["--models", str(tiny_models), "--max-side", "192", "--keypoint-iters", "30", "--silhouette-iters", "2",
            "--silhouette-res", "64", "--views", "2", "--turntable-res", "48", "--spp", "2", "--texture-size", "64", "--no-progress"]
    out = tmp_path / "out"
    assert main([str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--out", str(out), *opts]) == 0
    assert main([str(tmp_path / "b.png"), "--out", str(tmp_path / "single"), *opts]) == 0
    for name in ("fit.json", "texture.png", "segmentation.png", "avatar.obj", "turntable.gif"):
        assert (out / "b" / name).read_bytes() == (tmp_path / "single" / name).read_bytes(), name
    assert (out / "a" / "report.json").is_file()
    rows = json.loads((out / "batch.json").read_text())["photos"]
    assert [(Path(r["photo"]).name, r["status"]) for r in rows] == [("a.png", "done"), ("b.png", "done")]
    assert rows[1]["fit_silhouette_iou"] == json.loads((out / "b" / "report.json").read_text())["metrics"]["fit"]["silhouette_iou"]
    from diffav.io.images import read_image

    assert read_image(out / "contact_sheet.png").shape[:2] == (2 * 160, 5 * 160)  # a row per photo: it and four views
    capsys.readouterr()
    (tmp_path / "c.png").write_text("no image")
    stamp = (out / "a" / "report.json").stat().st_mtime_ns
    assert main([str(tmp_path / "a.png"), str(tmp_path / "b.png"), str(tmp_path / "c.png"), "--out", str(out), *opts]) == 2
    captured = capsys.readouterr()
    assert captured.out.count("skipped") == 2 + 1  # two photos, and the summary's count
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "c.png" in err[0] and "not an image" in err[0]
    assert (out / "a" / "report.json").stat().st_mtime_ns == stamp and not (out / "c").exists()
    rows = json.loads((out / "batch.json").read_text())["photos"]
    assert [r["status"] for r in rows] == ["skipped", "skipped", "failed"] and "not an image" in rows[2]["error"]
    assert rows[0]["rerender_psnr"] is not None  # a skipped photo's figures come from its report
    # Finished photos are answered without starting a process for them.
    import multiprocessing

    from diffav.cli.avatar_cmd import AvatarCommand, job_config
    from diffav.cli.common import parse
    from diffav.photo.batch import batch_configs, run_batch_parallel

    def no_processes(*a, **k):
        raise AssertionError("a process was started for finished photos")

    photos = [str(tmp_path / "a.png"), str(tmp_path / "b.png")]
    cmd = parse(AvatarCommand, [*photos, "--out", str(out), *opts], "diffav avatar")
    with monkeypatch.context() as mp_patch:
        mp_patch.setattr(multiprocessing, "get_context", no_processes)
        items = list(run_batch_parallel(batch_configs(job_config(cmd, photos[0]), photos), 2))
    assert [i.status for i in items] == ["skipped", "skipped"] and all(i.report for i in items)
    # Two processes at once (spawned): the same bits again.
    assert main([str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--out", str(tmp_path / "par"), "--jobs", "2", *opts]) == 0
    for name in ("fit.json", "texture.png", "avatar.obj"):
        for n in ("a", "b"):
            assert (tmp_path / "par" / n / name).read_bytes() == (out / n / name).read_bytes(), (n, name)
    capsys.readouterr()
    assert main([str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--out", str(out), "--jobs", "0", *opts]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--jobs" in err[0]


def test_a_batch_worker_that_hits_an_os_error_sends_one_line(monkeypatch):
    # A full disk in a --jobs process: the parent gets the message the one-process CLI prints
    # (no traceback), not a dead process.
    import queue
    import signal

    from diffav.photo import batch

    def full_disk(cfgs):
        raise OSError(28, "No space left on device", "/out/a/texture.png")
        yield

    monkeypatch.setattr(batch, "run_batch", full_disk)
    tasks, items = queue.Queue(), queue.Queue()
    before = signal.getsignal(signal.SIGINT)
    try:
        batch._worker(tasks, items)
    finally:
        signal.signal(signal.SIGINT, before)
    err = items.get_nowait()
    assert isinstance(err, batch._WorkerError) and err.message == "/out/a/texture.png: No space left on device"
