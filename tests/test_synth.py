"""Synthetic clothed scans (``diffav synth scans``): determinism, resume, the folder contract and
its ground truth (scan close to the registration, labels, displacement, textures)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from diffav.core.labels import GARMENT_LABELS
from diffav.data.synth.writer import FILES

UV, TEX, SEED = 128, 256, 7
COMPARED = ("scan.obj", "scan.png", "scan_face_labels.npy", "gt_texture.png", "gt_segmentation.png", "registration.npz")


def _run(out, n, **kw):
    from diffav.cli.synth_cmd import SynthScansConfig, run_synth_scans

    cfg = SynthScansConfig(n=n, seed=SEED, out=str(out), uv_res=UV, texture_res=TEX, progress=False, preview=False)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return run_synth_scans(cfg)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A: n=2, then n=3 again into the same folder (resume). B: n=3 at once, with previews."""
    root = tmp_path_factory.mktemp("synth")
    a, b = root / "a", root / "b"
    first = _run(a, 2)
    mtimes = {f: os.stat(a / "subject_00000" / f).st_mtime_ns for f in FILES + ("params.json",)}
    resumed = _run(a, 3)
    full = _run(b, 3, preview=True)
    return {"a": a, "b": b, "first": first, "resumed": resumed, "full": full, "mtimes": mtimes}


def _read_obj(path):
    v, vt, f = [], [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append(line.split()[1:])
            elif line.startswith("vt "):
                vt.append(line.split()[1:])
            elif line.startswith("f "):
                f.append([c.split("/") for c in line.split()[1:]])
    f = np.asarray(f, np.int64) - 1
    return np.asarray(v, np.float64), np.asarray(vt, np.float64), f[..., 0], f[..., 1]


def test_folder_contract(runs):
    s = runs["b"] / "subject_00001"
    for name in FILES + ("params.json", "preview.png"):
        assert (s / name).is_file(), name
    p = json.loads((s / "params.json").read_text())
    assert (p["id"], p["seed"], p["index"], p["body"]) == ("subject_00001", SEED, 1, "anny")
    assert p["labels"] == list(GARMENT_LABELS) and (p["uv_res"], p["texture_res"]) == (UV, TEX)
    assert set(p["phenotype"]) == {"gender", "age", "muscle", "weight", "height", "proportions"}
    assert {"upper", "lower", "shoes", "hair", "skin"} <= set(p["outfit"])
    assert "map_Kd scan.png" in (s / "scan.mtl").read_text()
    v, vt, fv, _ = _read_obj(s / "scan.obj")
    assert p["scan"] == {"vertices": len(v), "faces": len(fv), "texcoords": len(vt)}
    assert "mtllib scan.mtl" in (s / "scan.obj").read_text()[:200]
    reg = np.load(s / "registration.npz")
    assert reg["pose"].shape == (104, 3) and reg["shape"].shape == (6,)
    assert reg["offsets"].shape == reg["vertices"].shape == (13718, 3)
    assert all(reg[k].dtype == np.float32 for k in reg.files)
    from diffav.io.images import read_exr, read_image, read_label_map

    assert read_image(s / "scan.png").shape == (TEX, TEX, 3)
    assert read_image(s / "gt_texture.png").shape == (UV, UV, 3)
    assert read_label_map(s / "gt_segmentation.png").shape == (UV, UV)
    exr = read_exr(s / "gt_displacement.exr")
    assert set(exr) == {"disp.T", "disp.B", "disp.N"} and exr["disp.N"].shape == (UV, UV)
    labels = np.load(s / "scan_face_labels.npy")
    assert labels.dtype == np.uint8 and labels.shape == (len(fv),)
    prev = read_image(s / "preview.png")
    assert prev.shape[1] == 4 * prev.shape[0]


def test_deterministic_and_independent_of_n(runs):
    # A's subjects 0, 1 came from an n=2 run and subject 2 from a resumed n=3 run; B made all
    # three at once (with previews): every file must match byte for byte.
    for i in range(3):
        for name in COMPARED:
            a = (runs["a"] / f"subject_{i:05d}" / name).read_bytes()
            b = (runs["b"] / f"subject_{i:05d}" / name).read_bytes()
            assert a == b, f"subject {i}: {name} differs"
    # ... and subjects differ from each other.
    assert (runs["b"] / "subject_00000/scan.png").read_bytes() != (runs["b"] / "subject_00001/scan.png").read_bytes()


def test_resume_generates_only_missing(runs):
    assert runs["first"]["generated"] == 2 and not runs["first"]["failed"]
    r = runs["resumed"]
    assert (r["generated"], r["skipped"], r["failed"]) == (1, 2, [])
    for f, t in runs["mtimes"].items():
        assert os.stat(runs["a"] / "subject_00000" / f).st_mtime_ns == t, f"{f} was rewritten"


def test_regenerating_a_subject_removes_a_killed_write(tmp_path):
    """A subject folder holding a killed run's temporary file and write_obj's temporary folder
    (no params.json: not done) is generated again, and both go."""
    folder = tmp_path / "c" / "subject_00000"
    folder.mkdir(parents=True)
    (folder / ".scan.k3x9ab_c.tmp.obj").write_text("v 0 0")
    (folder / ".scan.obj.q1w2e3r4").mkdir()  # write_obj's folder for scan.obj/.mtl/.png
    (folder / ".scan.obj.q1w2e3r4" / "scan.png").write_text("x")
    r = _run(tmp_path / "c", 1)
    assert r["generated"] == 1
    assert (folder / "params.json").is_file() and not list(folder.glob(".*"))


def test_a_failing_subject_is_reported_and_the_run_goes_on(runs, monkeypatch, capsys):
    import diffav.data.synth.generate as gen

    def boom(*a, **k):
        raise RuntimeError("synthetic failure")

    monkeypatch.setattr(gen, "generate_subject", boom)
    r = _run(runs["a"], 5)  # 0-2 are done; 3 and 4 fail
    assert (r["generated"], r["skipped"], r["failed"]) == (0, 3, ["subject_00003", "subject_00004"])
    err = capsys.readouterr().err
    assert "subject_00003 failed: RuntimeError: synthetic failure" in err
    assert not (runs["a"] / "subject_00003" / "params.json").exists()


def test_scan_is_not_the_body_mesh_but_lies_on_the_registration(runs, body):
    import trimesh
    from scipy.spatial import cKDTree

    s = runs["b"] / "subject_00000"
    v, _, fv, _ = _read_obj(s / "scan.obj")
    reg = np.load(s / "registration.npz")
    faces = body.faces.numpy()
    assert len(v) != body.num_vertices and len(fv) != len(faces)
    # Distance to the registration's surface, sampled densely (two midpoint subdivisions: about
    # 4 mm between samples, which bounds the error of this estimate).
    rv, rf = trimesh.remesh.subdivide(reg["vertices"], faces)
    rv, _ = trimesh.remesh.subdivide(rv, rf)
    dist, _ = cKDTree(rv).query(v)
    assert np.percentile(dist, 99) < 0.006 and dist.max() < 0.02, (np.percentile(dist, 99), dist.max())
    # Not the body's vertices: most scan vertices are new (midpoints) or moved (jitter).
    near, _ = cKDTree(reg["vertices"]).query(v)
    assert (near > 1e-3).mean() > 0.3
    # Conforming and welded: no T-junctions or seam cracks, so the scan's open edges are exactly
    # those of the body less its head interior (mouth, eye sockets), which a scan never sees.
    from diffav.data.synth.garments import (
        _INTERIOR_REGIONS,
        _REGION_NAMES,
        anny_face_regions,
    )

    inner = np.isin(anny_face_regions(body.uv.double().numpy(), body.uv_faces.numpy()), [_REGION_NAMES.index(r) for r in _INTERIOR_REGIONS])

    def open_edges(verts, f):
        """(total length of edges used by one face, most faces on any edge)."""
        e = np.sort(np.stack([f, np.roll(f, -1, axis=1)], 2).reshape(-1, 2), axis=1)
        uniq, count = np.unique(e, axis=0, return_counts=True)
        edge = uniq[count == 1]
        return float(np.linalg.norm(verts[edge[:, 0]] - verts[edge[:, 1]], axis=1).sum()), int(count.max())

    scan_open, scan_max = open_edges(v, fv)
    body_open, _ = open_edges(reg["vertices"], faces[~inner])
    # Split open edges keep their length and jitter zig-zags them by ~10 %; an unwelded seam or a
    # T-junction would add metres.
    assert scan_max <= 2 and abs(scan_open - body_open) < 0.25 * body_open, (scan_open, body_open)
    # The registration is clothed: garments stand off the skin by millimetres to centimetres.
    off = np.linalg.norm(reg["offsets"], axis=1)
    assert 0.005 < off.max() < 0.08 and np.median(off[off > 0]) > 0.002


def test_labels(runs):
    from diffav.io.images import read_label_map
    from diffav.uv import dilate_map

    for i in range(3):
        s = runs["b"] / f"subject_{i:05d}"
        seg = read_label_map(s / "gt_segmentation.png")
        present = {GARMENT_LABELS[k] for k in np.unique(seg)}
        assert {"skin", "face", "hair", "upper", "lower", "shoes"} <= present, present
        _, vt, _, ft = _read_obj(s / "scan.obj")
        labels = np.load(s / "scan_face_labels.npy")
        # Face centroids near UV island borders can fall in the gutter: read the nearest label.
        full = dilate_map(seg, seg > 0, None)
        c = vt[ft].mean(1)
        row = np.clip(((1 - c[:, 1]) * UV).astype(int), 0, UV - 1)
        col = np.clip((c[:, 0] * UV).astype(int), 0, UV - 1)
        agree = float((full[row, col] == labels).mean())
        assert agree > 0.95, agree


def test_displacement_round_trip(runs, body):
    from diffav.io.images import read_exr
    from diffav.uv import DisplacementCodec

    s = runs["b"] / "subject_00002"
    reg = np.load(s / "registration.npz")
    exr = read_exr(s / "gt_displacement.exr")
    disp = np.stack([exr["disp.T"], exr["disp.B"], exr["disp.N"]], -1).astype(np.float64)
    with torch.no_grad():
        rest = body(shape=torch.from_numpy(reg["shape"])[None]).rest_vertices[0].double().numpy()
    codec = DisplacementCodec(body.faces.numpy(), body.uv.numpy(), body.uv_faces.numpy(), UV)
    err = np.linalg.norm(codec.decode(disp, rest) - reg["offsets"], axis=1)
    assert np.median(err) < 1e-3 and np.percentile(err, 90) < 3e-3, (np.median(err), np.percentile(err, 90))
    # Clothing stands off along the normal: the local offsets are mostly normal.
    moved = np.abs(disp[..., 2]) > 1e-4
    assert np.median(np.abs(disp[moved, 2])) > 3 * np.median(np.abs(disp[moved, :2]))


def test_scan_texture_matches_gt_texture(runs):
    import cv2

    from diffav.io.images import read_image

    s = runs["b"] / "subject_00001"
    tex = read_image(s / "scan.png")
    gt = read_image(s / "gt_texture.png")
    small = cv2.resize(tex, (UV, UV), interpolation=cv2.INTER_AREA)
    assert np.abs(small - gt).mean() < 2 / 255
    assert tex.std() > 0.05  # painted, not blank


def test_outfit_variety():
    from diffav.data.synth.config import (
        HAIR_LENGTHS,
        LOWER_TYPES,
        UPPER_TYPES,
        get_preset,
    )
    from diffav.data.synth.generate import subject_rngs
    from diffav.data.synth.outfit import sample_outfit

    cfg = get_preset("default")
    outfits = [sample_outfit(subject_rngs(0, i)["outfit"], cfg) for i in range(40)]
    assert {o["upper"]["type"] for o in outfits} == set(UPPER_TYPES)
    assert {o["lower"]["type"] for o in outfits} == set(LOWER_TYPES)
    assert {o["hair"]["length"] for o in outfits} == set(HAIR_LENGTHS)
    assert len({o["upper"]["texture"]["kind"] for o in outfits}) >= 5
    assert any(o["upper"]["chest_print"] for o in outfits)
    assert all((o["jacket"] is not None) == (o["upper"]["type"] == "jacket") for o in outfits)
    tones = [o["skin"]["tone"][0] for o in outfits]
    assert max(tones) - min(tones) > 0.4  # light to deep skin
    json.dumps(outfits)  # params.json takes them as they are


def test_poses_are_varied_and_the_hard_preset_is_harder(body):
    from diffav.data.synth.config import get_preset
    from diffav.data.synth.garments import rest_geometry
    from diffav.data.synth.generate import subject_rngs
    from diffav.data.synth.subject import HARD_KINDS, sample_pose

    joints = rest_geometry(body, body.default_shape()).joints
    kinds = {}
    for preset in ("default", "hard"):
        cfg = get_preset(preset)
        kinds[preset] = [sample_pose(subject_rngs(3, i)["pose"], cfg, body.bone_names, joints)[1] for i in range(60)]
    share = {k: np.mean([x != "standing" for x in v]) for k, v in kinds.items()}
    assert 0.08 < share["default"] < 0.35 and share["hard"] > share["default"] + 0.15, share
    assert set(kinds["hard"]) == {"standing", *HARD_KINDS}
    # Arms stay clear of the torso: wrists well out from the hips in a standing pose.
    pose, _ = sample_pose(subject_rngs(3, 0)["pose"], get_preset("default"), body.bone_names, joints)
    with torch.no_grad():
        j = body(pose=torch.from_numpy(pose)[None]).joints[0].numpy()
    names = body.joint_names
    for side in ("left", "right"):
        assert abs(j[names.index(f"{side}_wrist"), 0]) > abs(j[names.index(f"{side}_hip"), 0]) + 0.15


def test_cli_rejects_bad_options(tmp_path, capsys):
    from diffav.cli.synth_cmd import main

    assert main(["--n", "1", "--out", str(tmp_path / "o"), "--preset", "nope"]) == 2
    assert "unknown --preset 'nope'" in capsys.readouterr().err
    assert main(["--n", "1", "--out", str(tmp_path / "o"), "--uv-res", "0"]) == 2
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["--n", "1", "--out", str(blocker / "sub")]) == 2
    assert not (tmp_path / "o").exists()
