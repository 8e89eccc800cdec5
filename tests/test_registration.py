"""Scan registration (``diffav register``): the scan's units and axes, the closest-point and
graph-cut kernels, the pipeline on a generated subject at low resolution (recovers the true body,
bakes the true texture, stitches a segmentation from the garment parser on its renders, or from
the true labels when asked, writes a folder ``dataset build`` reads),
and one clear message per kind of bad input.

MediaPipe is an optional extra, so the pipeline tests give the 2D joints through the documented
``--keypoints`` JSON: the true body's COCO joints projected into the views, with pixel noise and
the left/right swap that detectors make on back views. A separate test runs MediaPipe itself on
the renders when it is installed.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from diffav.errors import InputError

UV, TEX = 64, 128
# Stated tolerances for the low-resolution, few-iteration run below (the benchmark measures the
# default settings): mean vertex-to-vertex error against the true clothed body, scan-to-
# registration distance, texture PSNR against gt_texture. Measured on 2026-12-16 (subject seed
# 3): 7.9 mm, 0.88 mm, 18.5 dB; the bounds leave a margin for other CPUs' float order.
V2V_MM, SCAN_MM, PSNR_DB = 11.0, 1.4, 17.5
# Segmentation mIoU against gt_segmentation (UV) and, per scan face, against
# scan_face_labels.npy: with the garment parser's labels (the default; measured 0.800 and 0.730)
# and with the true per-face labels given as --scan-labels (measured 0.921, no refinement).
PARSER_MIOU, PARSER_FACE_MIOU, SCAN_LABELS_MIOU = 0.75, 0.68, 0.88


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def subject(tmp_path_factory):
    from diffav.cli.synth_cmd import SynthScansConfig, run_synth_scans

    out = tmp_path_factory.mktemp("reg_synth")
    s = run_synth_scans(SynthScansConfig(n=1, seed=3, out=str(out), uv_res=UV, texture_res=TEX, progress=False, preview=False))
    assert s["generated"] == 1
    return out / "subject_00000"


def _obj(path):
    v, f = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                f.append([int(c.split("/")[0]) - 1 for c in line.split()[1:4]])
    return np.asarray(v), np.asarray(f)


def true_keypoints(subject_dir, body, cameras, to_world, noise_px=1.5, seed=0):
    """The keypoint JSON a good detector would give: the true COCO joints, projected, noisy,
    left/right swapped in the views that see the back."""
    from diffav.registration.keypoints import COCO_FLIP, keypoints_json

    reg = np.load(subject_dir / "registration.npz")
    with torch.no_grad():
        j = body(pose=torch.from_numpy(reg["pose"])[None], shape=torch.from_numpy(reg["shape"])[None]).joints[0, :17].double().numpy()
    j = j @ to_world[:3, :3].T + to_world[:3, 3]
    rng = np.random.default_rng(seed)
    kps = []
    for cam in cameras:
        px, _ = cam.project(j)
        k = np.concatenate([px + rng.normal(0, noise_px, px.shape), np.full((17, 1), 0.9)], 1)
        back = cam.R[2] @ np.array([0.0, 0.0, 1.0]) > 0.3  # looking along +Z: sees the back
        kps.append(k[list(COCO_FLIP)] if back else k)
    return keypoints_json(np.stack(kps), cameras)


def small_config(scan, out, **kw):
    from diffav.registration.fit import ScanFitConfig
    from diffav.registration.pipeline import RegisterConfig
    from diffav.registration.refine import ScanRefineConfig

    cfg = RegisterConfig(
        scan=str(scan), out=str(out), uv_res=UV, texture_res=TEX, views=4, view_res=160, seg_views=8, seg_res=128,
        fit=ScanFitConfig(yaw_starts=2, yaw_iters=15, init_iters=60, body_iters=50, free_iters=40, samples=4000),
        refinement=ScanRefineConfig(iters=2, views=2, views_per_step=1, res=64, texture_res=64), progress=False,
    )
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


@pytest.fixture(scope="module")
def registered(subject, body, tmp_path_factory):
    from diffav.registration.pipeline import register_scan
    from diffav.registration.scan import load_scan
    from diffav.registration.views import orbit_cameras

    tmp = tmp_path_factory.mktemp("reg_out")
    scan = load_scan(subject / "scan.obj")
    cams = orbit_cameras(scan.vertices, 6, 160)
    kp = tmp / "keypoints.json"
    kp.write_text(json.dumps(true_keypoints(subject, body, cams, scan.to_world)))
    out = tmp / "scans" / "subject_reg"
    result = register_scan(small_config(subject / "scan.obj", out, keypoints=str(kp)))
    return out, result


# ------------------------------------------------------------------------------ scan input


def test_units_and_up_axis_are_detected_and_normalised(subject, tmp_path):
    """The same scan in cm with Y up (OBJ) and in m with Z up (PLY, vertex colours) loads the same."""
    import trimesh

    from diffav.registration.scan import Z_UP_TO_Y_UP, load_scan

    ref = load_scan(subject / "scan.obj")
    assert (ref.units, ref.up) == ("m", "y") and ref.has_color
    v, f = _obj(subject / "scan.obj")  # positions only (trimesh splits the textured one at seams)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "m_y.obj")
    trimesh.Trimesh(v * 100, f, process=False).export(tmp_path / "cm_y.obj")
    cols = np.random.default_rng(0).integers(0, 256, (len(v), 3)).astype(np.uint8)
    zup = v @ Z_UP_TO_Y_UP  # inverse rotation: Y up -> Z up (person facing -Y)
    trimesh.Trimesh(zup, f, vertex_colors=cols, process=False).export(tmp_path / "m_z.ply")
    my = load_scan(tmp_path / "m_y.obj")
    cm = load_scan(tmp_path / "cm_y.obj")
    mz = load_scan(tmp_path / "m_z.ply")
    assert (cm.units, cm.up) == ("cm", "y") and (mz.units, mz.up) == ("m", "z")
    np.testing.assert_allclose(cm.vertices, my.vertices, atol=1e-5)
    np.testing.assert_allclose(mz.vertices, my.vertices, atol=1e-5)
    np.testing.assert_allclose([ref.vertices.min(0), ref.vertices.max(0)], [my.vertices.min(0), my.vertices.max(0)], atol=1e-6)
    assert mz.has_color and not cm.has_color
    # A textured GLB reads as the OBJ it came from, colours included.
    trimesh.load(subject / "scan.obj", process=False).export(tmp_path / "scan.glb")
    glb = load_scan(tmp_path / "scan.glb")
    np.testing.assert_allclose(glb.vertices, ref.vertices, atol=1e-6)
    f100, third = np.arange(100), np.full((100, 3), 1 / 3)
    np.testing.assert_allclose(glb.face_colors_at(f100, third), ref.face_colors_at(f100, third), atol=1e-4)
    # Given explicitly, the same; units that make no person fail.
    np.testing.assert_allclose(load_scan(tmp_path / "m_z.ply", units="m", up="z").vertices, my.vertices, atol=1e-5)
    with pytest.raises(InputError, match="absurd scale"):
        load_scan(tmp_path / "cm_y.obj", units="m")


def test_bad_scans_get_one_clear_message(tmp_path):
    import trimesh

    from diffav.registration.scan import load_scan

    (tmp_path / "empty.obj").write_text("# nothing here\n")
    with pytest.raises(InputError, match="empty"):
        load_scan(tmp_path / "empty.obj")
    trimesh.PointCloud(np.random.default_rng(0).random((500, 3))).export(tmp_path / "cloud.ply")
    with pytest.raises(InputError, match="point cloud without faces"):
        load_scan(tmp_path / "cloud.ply")
    tiny = trimesh.creation.icosphere(3, radius=0.1)  # 0.2 units tall: a person in no unit
    tiny.export(tmp_path / "ball.obj")
    with pytest.raises(InputError, match="absurd scale"):
        load_scan(tmp_path / "ball.obj")
    big = trimesh.creation.icosphere(3)
    big.vertices[:, 1] *= 4000.0  # 8000 units tall: no person in m, cm or mm
    big.export(tmp_path / "tower.obj")
    with pytest.raises(InputError, match="absurd scale"):
        load_scan(tmp_path / "tower.obj")
    with pytest.raises(InputError, match="not found"):
        load_scan(tmp_path / "missing.obj")


# --------------------------------------------------------------------------- kernels


def test_closest_points_match_brute_force():
    import trimesh

    from diffav.registration.closest import MeshQuery, closest_on_triangles

    m = trimesh.creation.icosphere(2)
    p = np.random.default_rng(1).normal(size=(300, 3)) * 0.7
    got = MeshQuery(m.vertices, m.faces, k=20).query(p)
    best = np.full(len(p), np.inf)
    for f in m.faces:
        a, b, c = (np.repeat(m.vertices[i][None], len(p), 0) for i in f)
        w = closest_on_triangles(p, a, b, c)
        best = np.minimum(best, np.linalg.norm(w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c - p, axis=1))
    np.testing.assert_allclose(got.distance, best, atol=1e-12)
    np.testing.assert_allclose(got.barycentric.sum(1), 1.0)


def test_graph_cut_cleans_noisy_votes():
    from diffav.registration.segment import graph_cut, mean_iou

    rng = np.random.default_rng(0)
    truth = np.zeros((40, 40), np.int64)
    truth[5:35, 5:20] = 1
    truth[5:35, 20:35] = 2
    layout = truth > 0
    votes = np.zeros((40, 40, 3), np.float32)
    noisy = np.where(rng.random(truth.shape) < 0.3, 3 - truth, truth)  # 30 % wrong votes
    for lbl in (1, 2):
        votes[..., lbl] = (noisy == lbl) & layout
    votes[10:15, 8:12] = 0  # unseen texels: filled by their neighbours
    assert mean_iou(np.where(layout, votes.argmax(-1), 0), truth) < 0.7
    labels = graph_cut(votes, layout)
    assert (labels[~layout] == 0).all()
    assert mean_iou(labels, truth) > 0.95


def test_user_label_images_are_stitched_in_uv(subject, body, tmp_path):
    """--views-labels: per-view label PNGs (here drawn from the true face labels) go into UV."""
    from diffav.io.images import read_label_map, write_png
    from diffav.registration.bake import texel_surface
    from diffav.registration.scan import load_scan
    from diffav.registration.segment import face_label_images, mean_iou, read_label_images, segment_uv
    from diffav.registration.views import render_views, seg_cameras

    scan = load_scan(subject / "scan.obj")
    views = render_views(scan, seg_cameras(scan.vertices, 6, 128), rgb=False)
    for i, im in enumerate(face_label_images(views, np.load(subject / "scan_face_labels.npy"))):
        write_png(tmp_path / f"seg_{i:03d}.png", im.astype(np.uint8))
    images = read_label_images(tmp_path, views)
    M = scan.to_world
    verts = np.load(subject / "registration.npz")["vertices"].astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    raster, pts, nrm = texel_surface(verts, body.faces.numpy(), body.uv.numpy().astype(np.float64), body.uv_faces.numpy(), UV)
    seg = segment_uv(views, images, raster, pts, nrm, 7, "user", [str(i) for i in range(7)])
    assert seg.source == "user" and seg.seen[raster.mask].mean() > 0.8
    assert mean_iou(seg.labels.astype(np.int64), read_label_map(subject / "gt_segmentation.png").astype(np.int64)) > 0.85
    write_png(tmp_path / "seg_002.png", np.zeros((64, 64), np.uint8))
    with pytest.raises(InputError, match="label image is 64x64"):
        read_label_images(tmp_path, views)
    (tmp_path / "seg_002.png").unlink()
    with pytest.raises(InputError, match="label image missing"):
        read_label_images(tmp_path, views)


def test_pose_prior_holds_generated_poses_and_rejects_broken_knees(subject, body):
    from diffav.fit.prior import PoseSpace
    from diffav.registration.fit import rest_keypoints

    space = PoseSpace(body, rest_keypoints(body))
    reg = np.load(subject / "registration.npz")
    pose = torch.from_numpy(reg["pose"])[None]
    free = space.free_from_pose(pose)
    np.testing.assert_allclose(space.full_pose(free, pose[0, 0]).numpy(), pose.numpy(), atol=1e-6)
    good = space.prior(free, torch.from_numpy(reg["shape"]))
    assert float(good.limits) == 0.0
    bad = free.clone()
    bad[space.names.index("lowerleg01.L"), 0] = -0.8  # the knee bent forwards
    assert float(space.prior(bad, torch.from_numpy(reg["shape"])).limits) > 100 * float(good.total)


# --------------------------------------------------------------------------- pipeline


def test_registration_recovers_the_generated_body(registered):
    _, result = registered
    m = result.report["metrics"]
    gt = m["ground_truth"]
    assert gt["vertex_to_vertex"]["mean_mm"] < V2V_MM, gt
    assert m["scan_to_registration"]["mean_mm"] < SCAN_MM, m["scan_to_registration"]
    assert gt["texture_psnr_db"] > PSNR_DB, gt
    # Refinement was run through the bridge and measured before and after.
    ref = m["refinement"]
    assert {"before", "after", "kept"} <= set(ref) and 0 < ref["after"]["silhouette_iou"] <= 1
    assert set(result.report["seconds"]) >= {"load", "views", "keypoints", "init", "nonrigid", "refine", "bake", "segment", "write"}


def test_segmentation_comes_from_the_garment_parser_by_default(registered, subject):
    """No ground truth goes into the default registration: the views are labelled by the shipped
    parser, and the true labels beside the scan only score the result."""
    out, result = registered
    inp = result.report["input"]
    assert inp["segmentation_source"] == "parser" and inp["scan_labels"] is None, inp
    assert "garment parser" in inp["segmentation_labels"] and "parser.safetensors" in inp["segmentation_labels"]
    gt = result.report["metrics"]["ground_truth"]
    assert gt["segmentation_miou"] > PARSER_MIOU, gt
    assert gt["scan_face_label_miou"] > PARSER_FACE_MIOU, gt
    # The written per-face labels are read back from the stitched map, not copied from the truth.
    written, truth = np.load(out / "scan_face_labels.npy"), np.load(subject / "scan_face_labels.npy")
    assert written.shape == truth.shape and not np.array_equal(written, truth)
    assert json.loads((out / "register.json").read_text())["input"]["segmentation_source"] == "parser"


def test_scan_labels_option_stitches_the_given_file(subject, body, tmp_path):
    from diffav.cli.register_cmd import format_summary
    from diffav.registration.pipeline import register_scan
    from diffav.registration.scan import load_scan
    from diffav.registration.views import orbit_cameras

    scan = load_scan(subject / "scan.obj")
    cams = orbit_cameras(scan.vertices, 6, 160)  # as the registered fixture's
    (tmp_path / "kp.json").write_text(json.dumps(true_keypoints(subject, body, cams, scan.to_world)))
    labels = subject / "scan_face_labels.npy"
    out = tmp_path / "out"
    result = register_scan(small_config(subject / "scan.obj", out, keypoints=str(tmp_path / "kp.json"), scan_labels=str(labels),
                                        refine=False, contact_sheet=False))
    inp = result.report["input"]
    assert inp["segmentation_source"] == "scan_labels" and inp["scan_labels"] == str(labels), inp
    gt = result.report["metrics"]["ground_truth"]
    assert gt["segmentation_miou"] > SCAN_LABELS_MIOU, gt
    assert "scan_face_label_miou" not in gt  # the written labels are the given ones: nothing to score
    np.testing.assert_array_equal(np.load(out / "scan_face_labels.npy"), np.load(labels))
    assert "segmentation labels: scan_labels" in format_summary(result)


def test_registered_folder_is_a_subject_dataset_build_reads(registered, body):
    from diffav.data.dataset.inputs import check_gt, discover_subjects, load_scan
    from diffav.io.images import read_exr, read_image, read_label_map
    from diffav.uv import DisplacementCodec

    out, _ = registered
    for name in ("scan.obj", "scan.mtl", "scan.png", "scan_face_labels.npy", "gt_texture.png", "gt_segmentation.png",
                 "gt_displacement.exr", "registration.npz", "params.json", "contact_sheet.png", "register.json"):
        assert (out / name).is_file(), name
    complete, _ = discover_subjects(out.parent)
    assert complete == [out.name]
    scan = load_scan(out)
    check_gt(scan.gt)
    assert set(scan.gt) == {"texture", "segmentation", "displacement"}
    assert scan.meshes[0].texture.shape[:2] == (TEX, TEX) and scan.label_map.shape == (UV, UV)
    assert read_image(out / "gt_texture.png").shape == (UV, UV, 3)
    assert read_label_map(out / "gt_segmentation.png").max() < 7
    p = json.loads((out / "params.json").read_text())
    assert p["body"] == "anny" and p["uv_res"] == UV and p["texture_res"] == TEX and p["source"] == "registered"
    assert p["scan"]["faces"] == len(scan.meshes[0].faces)
    assert "metrics" in p["registration"]
    # registration.npz is exact: the body with its offsets gives the registered vertices, and
    # the displacement map decodes back to the offsets.
    reg = np.load(out / "registration.npz")
    assert reg["pose"].shape == (104, 3) and reg["offsets"].shape == reg["vertices"].shape == (13718, 3)
    with torch.no_grad():
        v = body(pose=torch.from_numpy(reg["pose"])[None], shape=torch.from_numpy(reg["shape"])[None],
                 offsets=torch.from_numpy(reg["offsets"])[None]).vertices[0].numpy()
        rest = body(shape=torch.from_numpy(reg["shape"])[None]).rest_vertices[0].double().numpy()
    assert np.abs(v - reg["vertices"]).max() < 1e-4
    exr = read_exr(out / "gt_displacement.exr")
    disp = np.stack([exr["disp.T"], exr["disp.B"], exr["disp.N"]], -1).astype(np.float64)
    codec = DisplacementCodec(body.faces.numpy(), body.uv.numpy(), body.uv_faces.numpy(), UV)
    err = np.linalg.norm(codec.decode(disp, rest) - reg["offsets"], axis=1)
    assert np.median(err) < 2e-3
    # The written scan is in the body's frame (Y up, metres, the body's root at the origin),
    # on the registered vertices, its UVs inside the layout.
    from diffav.registration.closest import MeshQuery

    v, _ = _obj(out / "scan.obj")
    assert 1.3 < np.ptp(v[:, 1]) < 2.1
    d = MeshQuery(reg["vertices"], body.faces.numpy()).query(v[::10]).distance
    assert np.median(d) < 0.003
    assert (scan.meshes[0].uv >= 0).all() and (scan.meshes[0].uv <= 1).all()


def test_dataset_build_takes_the_registered_folder(registered, tmp_path):
    from diffav.cli.dataset_cmd import main as dataset_main

    out, _ = registered
    args = ["--scans", str(out.parent), "--out", str(tmp_path / "ds"), "--res", "48", "--uv-res", str(UV), "--spp", "1",
            "--frontal", "1", "--orbit", "1", "--seg-views", "1", "--no-progress", "--no-contact-sheets"]
    assert dataset_main(args) == 0
    lines = (tmp_path / "ds" / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["subject"] == out.name


def test_body_faces_plus_z_after_registration(registered):
    _, result = registered
    # A generated body faces +Z already: the turn is (close to) none, and the nose is in front.
    M = np.asarray(result.report["input"]["to_world"])
    assert abs(math.atan2(M[0, 2], M[0, 0])) < 0.15


def test_scan_without_colour_registers_and_says_why_baking_was_skipped(subject, body, tmp_path):
    import trimesh

    from diffav.registration.fit import ScanFitConfig
    from diffav.registration.pipeline import register_scan
    from diffav.registration.scan import load_scan
    from diffav.registration.views import orbit_cameras

    v, f = _obj(subject / "scan.obj")
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "plain.ply")
    scan = load_scan(tmp_path / "plain.ply")
    assert not scan.has_color
    cams = orbit_cameras(scan.vertices, 4, 128)
    (tmp_path / "kp.json").write_text(json.dumps(true_keypoints(subject, body, cams, scan.to_world)))
    out = tmp_path / "out"
    cfg = small_config(tmp_path / "plain.ply", out, keypoints=str(tmp_path / "kp.json"), refine=False, contact_sheet=False,
                       views=2, view_res=96, seg_views=1, seg_res=64,
                       fit=ScanFitConfig(yaw_starts=1, yaw_iters=3, init_iters=10, body_iters=5, free_iters=5, samples=2000))
    result = register_scan(cfg)
    assert "no colour" in result.report["skipped"]["texture"]
    assert "no labels" in result.report["skipped"]["segmentation"]
    assert (out / "registration.npz").is_file() and (out / "params.json").is_file()
    assert not (out / "scan.png").exists() and not (out / "gt_texture.png").exists()
    assert "mtllib" not in (out / "scan.obj").read_text()[:200]


def test_no_person_and_bad_options_fail_in_one_line(subject, tmp_path, capsys):
    from diffav.cli.register_cmd import main

    kp = {"views": [{"name": f"orbit_{i:03d}", "keypoints": [[0, 0, 0]] * 17} for i in range(4)]}
    (tmp_path / "none.json").write_text(json.dumps(kp))
    args = [str(subject / "scan.obj"), "--out", str(tmp_path / "o"), "--views", "4", "--view-res", "96", "--no-contact-sheet", "--no-progress"]
    assert main(args + ["--keypoints", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no person found" in err[0], err
    assert main(args + ["--units", "km"]) == 2
    assert "unknown --units" in capsys.readouterr().err
    assert main([str(tmp_path / "nope.obj"), "--out", str(tmp_path / "o2")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(args + ["--scan-labels", str(tmp_path / "nope.npy")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scan-labels file not found" in err[0], err
    np.save(tmp_path / "short.npy", np.zeros(5, np.uint8))
    assert main(args + ["--scan-labels", str(tmp_path / "short.npy")]) == 2
    assert "one per scan face" in capsys.readouterr().err
    assert main(args + ["--parser", str(tmp_path / "nope.safetensors")]) == 2
    assert "--parser weights not found" in capsys.readouterr().err


def test_mediapipe_finds_the_joints_of_a_rendered_scan(subject, body):
    import mediapipe  # noqa: F401  (installed by make test; a missing one fails here, not skips)
    from diffav.registration.keypoints import COCO_FLIP, detect_keypoints
    from diffav.registration.scan import load_scan
    from diffav.registration.views import orbit_cameras, render_views

    scan = load_scan(subject / "scan.obj")
    cams = orbit_cameras(scan.vertices, 4, 256)
    kp = detect_keypoints([v.rgb for v in render_views(scan, cams, spp=8)])
    truth = true_keypoints(subject, body, cams, scan.to_world, noise_px=0.0)
    found = 0
    for k, t, cam in zip(kp, truth["views"], cams):
        t = np.asarray(t["keypoints"])
        if (k[:, 2] > 0.5).sum() < 10:
            continue
        found += 1
        # Median error of the confident body joints (either left/right assignment), under 4 %
        # of the image.
        ok = k[:, 2] > 0.5
        err = min(np.median(np.linalg.norm(k[ok, :2] - t[ok, :2], axis=1)),
                  np.median(np.linalg.norm(k[ok, :2] - t[list(COCO_FLIP)][ok, :2], axis=1)))
        assert err < 0.04 * cam.width, (cam.name, err)
    assert found >= 3
