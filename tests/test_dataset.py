"""`diffav dataset build` on two tiny subjects written here to the scan-folder contract (the
default body in a body-UV texture; one subdivided), at 48-64 px, 4 spp and a few views.

The reference build (module fixture) is what determinism, resume, executors and shards must
reproduce byte for byte."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from diffav.cli.dataset_cmd import DatasetBuildConfig, main, run_dataset_build
from diffav.errors import InputError
from diffav.io.images import read_exr, read_image, read_label_map

FAST = dict(res=48, uv_res=64, spp=4, frontal=2, orbit=1, seg_views=1, corrupt=True, progress=False)
SUBJECTS = ("a_smooth", "b_sub")

# ---------------------------------------------------------------------------------------------
# Scan folders


def smooth_texture(res: int) -> np.ndarray:
    """(res, res, 3) uint8 sRGB that varies smoothly with (u, v): a flipped or shifted lookup
    lands on clearly different colours."""
    from diffav.uv import texel_centers

    c = texel_centers(res)
    u, v = c[..., 0], c[..., 1]
    srgb = np.stack([0.15 + 0.7 * u, 0.15 + 0.7 * v, 0.5 + 0.3 * np.sin(2 * np.pi * (u + v))], -1)
    return (np.clip(srgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def write_subject(folder: Path, body, *, uv_res=64, seed=0, smooth=False, subdivide=False, gt=True) -> Path:
    """A subject folder: scan.obj/.mtl/.png in body UV, face labels, gt maps, params.json last."""
    from PIL import Image

    from diffav.core.mesh import split_uv_seams
    from diffav.io.images import linear_to_srgb8, write_exr
    from diffav.uv.textures import garment_face_labels, procedural_body_texture

    folder.mkdir(parents=True, exist_ok=True)
    tex_lin, labels = procedural_body_texture(body, uv_res, seed=seed)
    tex = smooth_texture(uv_res) if smooth else linear_to_srgb8(tex_lin)
    split = split_uv_seams(body.faces.numpy(), body.uv_faces.numpy())
    V = body().vertices[0].detach().numpy().astype(np.float64)[split.vertex_index]
    UV, F = body.uv.numpy()[split.uv_index].astype(np.float64), split.faces
    if subdivide:  # a "scan" with another face count than the body: the shirt subdivided
        import trimesh

        upper = np.flatnonzero(garment_face_labels(body) == 4)
        V, F, attr = trimesh.remesh.subdivide(V, F, face_index=upper, vertex_attributes={"uv": UV})
        UV = attr["uv"]
    lines = ["mtllib scan.mtl", "usemtl m"] + ["v %.6f %.6f %.6f" % tuple(p) for p in V]
    lines += ["vt %.6f %.6f" % tuple(t) for t in UV]
    lines += ["f %d/%d %d/%d %d/%d" % (a + 1, a + 1, b + 1, b + 1, c + 1, c + 1) for a, b, c in F]
    (folder / "scan.obj").write_text("\n".join(lines) + "\n")
    (folder / "scan.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd scan.png\n")
    Image.fromarray(tex).save(folder / "scan.png")
    cuv = UV[F].mean(1)  # face labels from the label map at each face's centroid
    col = np.clip((cuv[:, 0] * uv_res).astype(int), 0, uv_res - 1)
    row = np.clip(((1 - cuv[:, 1]) * uv_res).astype(int), 0, uv_res - 1)
    np.save(folder / "scan_face_labels.npy", labels[row, col].astype(np.uint8))
    if gt:
        Image.fromarray(tex).save(folder / "gt_texture.png")
        Image.fromarray(labels.astype(np.uint8)).save(folder / "gt_segmentation.png")
        z = np.zeros((uv_res, uv_res), np.float32)
        write_exr(folder / "gt_displacement.exr", {"disp.T": z, "disp.B": z + 0.002, "disp.N": z + 0.01})
        np.savez(folder / "registration.npz", pose=np.zeros((1, 3)), shape=np.zeros(6))
    (folder / "params.json").write_text(json.dumps({"seed": seed}))
    return folder


@pytest.fixture(scope="module")
def scans(tmp_path_factory, body) -> Path:
    root = tmp_path_factory.mktemp("scans")
    write_subject(root / "a_smooth", body, seed=1, smooth=True)
    write_subject(root / "b_sub", body, seed=2, subdivide=True)
    return root


def subset(scans: Path, dest: Path, *names: str) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copytree(scans / n, dest / n)
    return dest


def cfg(scans, out, **kw) -> DatasetBuildConfig:
    return DatasetBuildConfig(scans=str(scans), out=str(out), **{**FAST, **kw})


def file_hashes(out: Path) -> dict[str, str]:
    """Digest of every file of a build but build.json (which holds timings)."""
    return {
        p.relative_to(out).as_posix(): hashlib.md5(p.read_bytes()).hexdigest()
        for p in sorted(out.rglob("*"))
        if p.is_file() and p.name != "build.json"
    }


@pytest.fixture(scope="module")
def reference(scans, tmp_path_factory, backend):
    out = tmp_path_factory.mktemp("reference")
    return run_dataset_build(cfg(scans, out)), out


# ---------------------------------------------------------------------------------------------
# Partial maps from exact IUV


def test_round_trip_albedo_partial_texture_equals_gt(scans, tmp_path, backend):
    """Rendered albedo (no shading) of the body with its GT texture, pixels splatted to texels by
    the exact IUV: every visible texel holds the GT colour (bilinear filtering and the pixel
    footprint blur it a little; seams of this uv-coloured texture a little more)."""
    src = subset(scans, tmp_path / "scans", "a_smooth")
    out = tmp_path / "out"
    s = run_dataset_build(cfg(src, out, res=64, frontal=2, orbit=0, seg_views=0, corrupt=False), shading="albedo")
    assert s["samples"] == 2 and s["subjects"]["done"] == 1
    gt = read_image(src / "a_smooth" / "gt_texture.png")
    gt_seg = read_label_map(src / "a_smooth" / "gt_segmentation.png")
    for line in (out / "manifest.jsonl").read_text().splitlines():
        d = json.loads(line)
        vis = read_image(out / d["files"]["visibility"])[..., 0] > 0.5
        tex = read_image(out / d["files"]["partial_texture"])
        seg = read_label_map(out / d["files"]["partial_segmentation"])
        assert vis.sum() > 30 and d["texels"] == vis.sum()
        err = np.abs(tex - gt)[vis].max(-1)
        assert err.mean() < 0.015 and np.quantile(err, 0.9) < 0.03, (err.mean(), np.quantile(err, 0.9))
        # the same check against a vertically flipped GT (row 0 must be v = 1) fails clearly
        assert np.abs(tex - gt[::-1])[vis].max(-1).mean() > 0.1
        assert (tex[~vis] == 0).all() and (seg[~vis] == 0).all()
        assert (seg[vis] == gt_seg[vis]).mean() > 0.97


def test_partial_maps_average_and_vote():
    from diffav.data.dataset.partial import partial_maps, splat_mask

    mask = np.zeros((6, 6), bool)
    mask[1:5, 1:5] = True
    keep = splat_mask(mask, None, erode=1)
    assert keep.sum() == 4 and keep[2:4, 2:4].all()  # the 1-px rim is dropped
    uv = np.full((6, 6, 2), 0.3, np.float32)  # every pixel lands on one texel of a 4x4 map
    rgb = np.zeros((6, 6, 3), np.float32)
    rgb[2, 2], rgb[2, 3], rgb[3, 2], rgb[3, 3] = 0.2, 0.4, 0.6, 0.8
    labels = np.array([[0] * 6, [0] * 6, [0, 0, 3, 5, 0, 0], [0, 0, 5, 5, 0, 0], [0] * 6, [0] * 6])
    pm = partial_maps(rgb, uv, keep, labels, 4)
    r, c = int((1 - 0.3) * 4), int(0.3 * 4)
    assert pm.visibility.sum() == 1 and pm.visibility[r, c] and pm.pixels[r, c] == 4
    assert np.allclose(pm.texture[r, c], 0.5) and pm.segmentation[r, c] == 5


def test_corruption_is_deterministic_and_bounded():
    from diffav.data.dataset.corrupt import IUV, corrupt_iuv

    h = w = 64
    yy, xx = np.mgrid[0:h, 0:w]
    mask = (np.abs(xx - 32) < 16) & (np.abs(yy - 32) < 24)
    uv = np.stack([xx / w, 1 - yy / h], -1).astype(np.float32) * mask[..., None]
    part = np.where(mask, 1 + (yy > 32), 0).astype(np.int32)
    iuv = IUV(mask, uv, part, part.copy(), mask.astype(np.float32) * 3)
    a, info = corrupt_iuv(iuv, 7)
    b, info_b = corrupt_iuv(iuv, 7)
    c, _ = corrupt_iuv(iuv, 8)
    assert info == info_b and all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("mask", "uv", "part", "labels"))
    assert not np.array_equal(a.uv, c.uv)
    assert not np.array_equal(a.uv, iuv.uv) and a.uv.min() >= 0 and a.uv.max() <= 1
    assert (a.uv[~a.mask] == 0).all() and set(np.unique(a.part[a.mask])) <= {1, 2}
    assert abs(int(a.mask.sum()) - int(mask.sum())) < 0.2 * mask.sum()


# ---------------------------------------------------------------------------------------------
# The reference build


def test_build_writes_every_file(reference):
    s, out = reference
    assert s["samples"] == 4 and s["subjects"]["done"] == 2 and not s["failures"]
    text = (out / "manifest.jsonl").read_text()
    lines = [json.loads(x) for x in text.splitlines()]
    assert [(d["subject"], d["view"]) for d in lines] == [(a, v) for a in SUBJECTS for v in range(2)]
    assert str(out) not in text and '"/' not in text, "paths in the manifest must be relative"
    for d in lines:
        assert d["corrupt"] and d["corruption"]["warp_px"] > 0 and -np.pi / 2 <= d["yaw"] <= np.pi / 2
        for rel in [*d["files"].values(), *d["gt"].values()]:
            assert (out / rel).is_file(), rel
        e = read_exr(out / d["files"]["iuv"])
        assert {"uv.U", "uv.V", "uv.I", "mask", "segmentation", "Z"} <= set(e)
        m = read_image(out / d["files"]["mask"])[..., 0] > 0.5
        assert (m == (e["mask"] > 0.5)).all() and 0.02 < m.mean() < 0.9
        assert e["uv.I"][m].min() >= 1 and e["uv.I"][m].max() <= 14, "I is a body part"
        assert read_image(out / d["files"]["rgb"]).shape == (48, 48, 3)
        cam = json.loads((out / d["files"]["camera"]).read_text())
        assert cam["K"] == d["camera"]["K"] and cam["width"] == 48
        assert read_image(out / d["files"]["partial_texture"]).shape == (64, 64, 3)
    views = json.loads((out / "subjects" / "a_smooth" / "views.json").read_text())
    assert [v["kind"] for v in views] == ["frontal", "frontal", "orbit", "seg"]
    for v in views:
        for rel in v["files"].values():
            assert (out / rel).is_file(), rel
    for a in SUBJECTS:
        assert read_image(out / "contact" / f"{a}.png").shape[0] >= 128
    assert not list(out.rglob("*.tmp*")), "temporary files left behind"
    assert s["seconds"] > 0 and s["coverage"]["mean"] > 0


def test_labels_from_face_labels_match_gt_segmentation(reference):
    """Subject b is subdivided: its segmentation view (labels through the gt UV map) and face
    labels (scan_face_labels.npy through the face index) must mostly agree."""
    s, out = reference
    d = json.loads((out / "samples" / "b_sub.jsonl").read_text().splitlines()[0])
    e = read_exr(out / d["files"]["iuv"])
    m = e["mask"] > 0.5
    seg = read_label_map(out / d["files"]["segmentation"])
    assert (seg[m] > 0).mean() > 0.95 and (seg[~m] == 0).all()
    assert len(np.unique(seg[m])) >= 3


def test_same_seed_same_bytes(scans, reference, tmp_path):
    s, ref = reference
    run_dataset_build(cfg(scans, tmp_path / "again"))
    assert (tmp_path / "again" / "manifest.jsonl").read_bytes() == (ref / "manifest.jsonl").read_bytes()
    assert file_hashes(tmp_path / "again") == file_hashes(ref)  # every rgb.png, exr, map, sheet


def test_other_seed_other_views():
    from diffav.data.dataset.config import BuildConfig
    from diffav.data.dataset.views import framing, view_plans

    rig = framing(np.array([-0.3, -0.9, -0.2]), np.array([0.3, 0.9, 0.2]), 40.0)
    a = view_plans(BuildConfig(frontal=3, seed=0), "s", rig)
    b = view_plans(BuildConfig(frontal=3, seed=0), "s", rig)
    c = view_plans(BuildConfig(frontal=3, seed=1), "s", rig)
    assert [p.yaw for p in a] == [p.yaw for p in b] and [p.yaw for p in a[:3]] != [p.yaw for p in c[:3]]
    assert len(a) == 3 + 8 + 20 and all(abs(p.yaw) <= np.pi / 2 for p in a[:3])


def test_ground_truth_of_another_resolution_is_resampled(body, tmp_path, backend):
    """The generator's uv_res (512 by default) need not be the dataset's."""
    from diffav.completion.dataset import CompletionDataset

    write_subject(tmp_path / "scans" / "big_gt", body, uv_res=128, seed=3)
    out = tmp_path / "out"
    run_dataset_build(cfg(tmp_path / "scans", out, res=32, frontal=1, orbit=0, seg_views=0))
    item = CompletionDataset(out / "manifest.jsonl")[0]
    assert item["gt_texture"].shape == (3, 64, 64) and item["gt_segmentation"].shape == (64, 64)
    assert item["gt_displacement"].shape == (3, 64, 64) and abs(float(item["gt_displacement"][2].mean()) - 0.01) < 1e-6
    src = read_label_map(tmp_path / "scans" / "big_gt" / "gt_segmentation.png")
    assert (item["gt_segmentation"].numpy() == src[::2, ::2]).mean() > 0.95  # nearest, not blended
    # Reading only some items gives exactly those, equal to the full read's.
    import torch

    part = CompletionDataset(out / "manifest.jsonl", keys={"gt_segmentation", "visibility"})[0]
    assert set(part) == {"gt_segmentation", "visibility"}
    assert torch.equal(part["gt_segmentation"], item["gt_segmentation"]) and torch.equal(part["visibility"], item["visibility"])


# ---------------------------------------------------------------------------------------------
# Resume, executors, shards


def test_killed_build_resumes_to_the_same_manifest(scans, reference, tmp_path):
    _, ref = reference
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "diffav.cli.dataset_cmd", "--scans", str(scans), "--out", str(out), "--res", "48",
            "--uv-res", "64", "--spp", "4", "--frontal", "2", "--orbit", "1", "--seg-views", "1", "--corrupt",
            "--no-progress"]
    proc = subprocess.Popen(args, cwd=Path(__file__).parents[1], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300  # generous: CI machines can be slow
    try:
        while not list((out / "samples").glob("[!.]*.jsonl")):  # not the temporary file being written
            assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
            assert time.monotonic() < deadline, "no subject finished within 300 s"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.communicate()
    done = sorted(p.stem for p in (out / "samples").glob("[!.]*.jsonl"))
    assert done == ["a_smooth"], f"the kill came too late to test a resume: {done}"
    assert not (out / "manifest.jsonl").exists()
    s = run_dataset_build(cfg(scans, out))
    assert (s["subjects"]["skipped"], s["subjects"]["done"]) == (1, 1)
    assert (out / "manifest.jsonl").read_bytes() == (ref / "manifest.jsonl").read_bytes()
    assert file_hashes(out) == file_hashes(ref), "stale or half-written files survived the kill"


def test_rebuild_removes_a_killed_write_s_temporary_file(scans, tmp_path):
    """A samples file whose write was killed leaves ``.<subject>.<random>.tmp.jsonl``; building
    that subject again removes it (and leaves other subjects' files alone)."""
    src = subset(scans, tmp_path / "scans", "a_smooth")
    out = tmp_path / "out"
    (out / "samples").mkdir(parents=True)
    stale = out / "samples" / ".a_smooth.k3x9ab_c.tmp.jsonl"
    other = out / "samples" / ".b_other.k3x9ab_c.tmp.jsonl"
    stale.write_text('{"half": ')
    other.write_text('{"half": ')
    run_dataset_build(cfg(src, out, frontal=1, orbit=0, seg_views=0))
    assert not stale.exists() and other.exists()
    assert (out / "samples" / "a_smooth.jsonl").is_file()


def test_resume_redoes_a_subject_whose_scan_changed(scans, reference, tmp_path):
    src = subset(scans, tmp_path / "scans", "a_smooth")
    out = tmp_path / "out"
    run_dataset_build(cfg(src, out, frontal=1, orbit=0, seg_views=0))
    assert run_dataset_build(cfg(src, out, frontal=1, orbit=0, seg_views=0))["subjects"]["skipped"] == 1
    (src / "a_smooth" / "params.json").write_text('{"seed": 99}')
    assert run_dataset_build(cfg(src, out, frontal=1, orbit=0, seg_views=0))["subjects"]["done"] == 1
    s = run_dataset_build(cfg(src, out, frontal=1, orbit=0, seg_views=0, spp=1))  # another config
    assert s["subjects"]["done"] == 1 and s["samples"] == 1


def test_ray_and_process_pool_give_the_same_samples(scans, reference, tmp_path):
    pytest.importorskip("ray")
    _, ref = reference
    want = file_hashes(ref)
    for name, kw in (("ray", dict(executor="ray", workers=2)), ("pool", dict(workers=2))):
        out = tmp_path / name
        s = run_dataset_build(cfg(scans, out, **kw))
        assert s["subjects"]["done"] == 2, s["failures"]
        assert (out / "manifest.jsonl").read_bytes() == (ref / "manifest.jsonl").read_bytes(), name
        assert file_hashes(out) == want, name


def test_shards_together_make_the_full_build(scans, reference, tmp_path):
    _, ref = reference
    out = tmp_path / "sharded"
    first = run_dataset_build(cfg(scans, out, shard="0/2"))
    assert first["subjects"]["shard"] == 1 and first["missing"] == ["b_sub"]
    ref_lines = (ref / "manifest.jsonl").read_text().splitlines()
    assert (out / "manifest.jsonl").read_text().splitlines() == [x for x in ref_lines if '"subject":"a_smooth"' in x]
    second = run_dataset_build(cfg(scans, out, shard="1/2"))
    assert second["subjects"]["done"] == 1 and second["samples"] == 4 and not second["missing"]
    assert (out / "manifest.jsonl").read_bytes() == (ref / "manifest.jsonl").read_bytes()


# ---------------------------------------------------------------------------------------------
# The torch dataset


def test_completion_dataset_items(reference):
    import torch

    from diffav.completion.dataset import CompletionDataset

    _, out = reference
    ds = CompletionDataset(out / "manifest.jsonl")
    assert len(ds) == 4
    item = ds[1]
    assert item["partial_texture"].shape == (3, 64, 64) and item["partial_texture"].dtype == torch.float32
    assert item["visibility"].shape == (1, 64, 64) and set(item["visibility"].unique().tolist()) <= {0.0, 1.0}
    assert item["partial_segmentation"].shape == (64, 64) and item["partial_segmentation"].dtype == torch.int64
    assert item["gt_texture"].shape == (3, 64, 64) and item["gt_segmentation"].dtype == torch.int64
    assert torch.allclose(item["gt_displacement"][2], torch.tensor(0.01)) and item["gt_displacement"].shape == (3, 64, 64)
    assert (item["partial_segmentation"][item["visibility"][0] == 0] == 0).all()
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    assert batch["partial_texture"].shape == (2, 3, 64, 64)


def test_completion_dataset_corrupt_line_names_file_and_line(reference, tmp_path):
    from diffav.completion.dataset import CompletionDataset

    _, out = reference
    lines = (out / "manifest.jsonl").read_text().splitlines()
    bad = tmp_path / "manifest.jsonl"
    bad.write_text("\n".join(lines[:2] + ['{"subject": "x", "view": 0'] + lines[3:]) + "\n")
    with pytest.raises(InputError, match=rf"{bad}:3: not a JSON line"):
        CompletionDataset(bad)
    bad.write_text("\n".join(lines[:1] + ['{"subject": "x"}']) + "\n")
    with pytest.raises(InputError, match=rf"{bad}:2: sample lacks view"):
        CompletionDataset(bad)
    with pytest.raises(InputError, match="manifest not found"):
        CompletionDataset(tmp_path / "nope.jsonl")


# ---------------------------------------------------------------------------------------------
# Bad input


def test_bad_subjects_fail_alone(scans, tmp_path):
    """A scan without a texture, an unreadable scan, a folder without params.json (incomplete),
    and a scan without ground truth, next to a good subject."""
    src = subset(scans, tmp_path / "scans", "a_smooth")
    shutil.copytree(scans / "a_smooth", src / "c_notex")
    (src / "c_notex" / "scan.mtl").unlink()
    (src / "c_notex" / "scan.png").unlink()
    shutil.copytree(scans / "a_smooth", src / "d_garbage")
    (src / "d_garbage" / "scan.obj").write_bytes(os.urandom(2000))
    shutil.copytree(scans / "a_smooth", src / "e_nogt")
    for f in (src / "e_nogt").glob("gt_*"):
        f.unlink()
    shutil.copytree(scans / "a_smooth", src / "f_unfinished")
    (src / "f_unfinished" / "params.json").unlink()
    out = tmp_path / "out"
    s = run_dataset_build(cfg(src, out, res=32, frontal=1, orbit=0, seg_views=0))
    assert (s["subjects"]["done"], s["subjects"]["failed"]) == (2, 2)
    assert s["subjects"]["incomplete"] == ["f_unfinished"]
    f1, f2 = s["failures"]
    assert f1.startswith("c_notex: ") and "material library 'scan.mtl' is missing" in f1 and "c_notex/scan.obj" in f1
    assert f2.startswith("d_garbage: ") and "d_garbage/scan.obj" in f2 and "no triangle mesh" in f2
    lines = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()]
    assert [d["subject"] for d in lines] == ["a_smooth", "e_nogt"]
    assert lines[1]["gt"] is None and lines[1]["label_source"] == "face_labels"
    assert (out / lines[1]["params"]).is_file() and (out / lines[1]["registration"]).is_file()
    assert not (out / "subjects" / "c_notex" / "views.json").exists()


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(shard="2/2"), "--shard"),
        (dict(shard="x"), "--shard"),
        (dict(workers=0), "--workers"),
        (dict(address="ray://h:1"), "--address"),
        (dict(res=0), "--res"),
    ],
)
def test_bad_options_fail_before_any_work(scans, tmp_path, kw, needle):
    with pytest.raises(InputError, match=needle):
        run_dataset_build(cfg(scans, tmp_path / "out", **kw))
    assert not (tmp_path / "out").exists()


def test_empty_or_missing_scan_folder(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=rf"{tmp_path / 'empty'}: no subject folders"):
        run_dataset_build(cfg(tmp_path / "empty", tmp_path / "out"))
    (tmp_path / "empty" / "s1").mkdir()  # a folder, but not a finished subject
    with pytest.raises(InputError, match="none of its 1 subject folder"):
        run_dataset_build(cfg(tmp_path / "empty", tmp_path / "out"))
    rc = main(["--scans", str(tmp_path / "missing"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "missing: scan folder not found" in err and "Traceback" not in err
