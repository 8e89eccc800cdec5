"""`diffav edit`: texture, swap and length edits of avatar folders, on generated subjects whose
ground truth is known (issue 14)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from diffav.core.labels import GARMENT_LABELS

UPPER, LOWER = GARMENT_LABELS.index("upper"), GARMENT_LABELS.index("lower")
# Subjects of a synth seed that neither the completion networks (seed 0) nor the length network
# (seed 14) were trained on.
SEED = 29


@pytest.fixture(scope="module")
def completer():
    from diffav.completion.model import Completer

    return Completer.load()


@pytest.fixture(scope="module")
def length_model():
    from diffav.edit.ops import load_length_model

    return load_length_model()


@pytest.fixture(scope="module")
def folders(tmp_path_factory, body, completer):
    """Two avatar folders of generated subjects (the ground truth as their completed maps; what
    a frontal camera sees as their partial maps): subject 0 wears a long-sleeved jacket and
    shorts (sleeve 1.01, legs 0.29), subject 3 short sleeves and shorts (0.36, 0.38)."""
    from diffav.edit.synthetic import write_synthetic_avatar

    root = tmp_path_factory.mktemp("edit")
    return [write_synthetic_avatar(root / f"av{i}", body, completer, SEED, i, texture_size=128) for i in (0, 3)]


def _read(folder):
    from diffav.edit.folder import read_avatar

    return read_avatar(folder)


def _texture8(folder, name="texture.png"):
    import cv2

    return cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED)


def test_avatar_folders_keep_what_an_edit_needs(folders):
    """The folder that `diffav avatar` writes holds the partial labels and visibility; reading
    it back gives the maps bit for bit."""
    a = folders[0]
    back = _read(a.folder)
    assert np.array_equal(back.segmentation, a.maps.segmentation)
    assert np.array_equal(back.partial_segmentation, a.maps.partial_segmentation)
    assert np.array_equal(back.visibility, a.maps.visibility) and 0.2 < back.visibility.mean() < 0.6
    assert np.array_equal(back.texture, a.maps.texture) and np.array_equal(back.export_texture, a.maps.export_texture)


def test_texture_edit_leaves_every_texel_outside_the_garment_unchanged(folders, body, completer):
    from diffav.edit.ops import texture_edit

    av = _read(folders[0].folder)
    # A red and blue checker: texels of the new garment are far from the old one's grey.
    sample = np.zeros((32, 32, 3), np.float32)
    sample[:16, :16] = sample[16:, 16:] = (0.9, 0.1, 0.1)
    sample[:16, 16:] = sample[16:, :16] = (0.1, 0.1, 0.8)
    res = texture_edit(av, "upper", sample, 0.12, completer, body)
    inside = av.segmentation == UPPER
    assert np.array_equal(res.changed, inside)
    assert np.array_equal(res.maps.texture[~inside], av.texture[~inside])  # bit-identical
    assert np.array_equal(res.maps.segmentation, av.segmentation)
    # In the export texture too: every T-block of an untouched texel is the input's.
    from diffav.edit.ops import upsampled_mask

    big = upsampled_mask(inside, av.export_texture.shape[0])
    assert np.array_equal(res.maps.export_texture[~big], av.export_texture[~big])
    # The garment took the sample's pattern: red where the tiling is red, blue where it is blue.
    from diffav.edit.ops import tile_sample
    from diffav.edit.texels import texel_surface

    tiled = tile_sample(sample, texel_surface(body, av.uv_res, av.shape_vector()), "upper", 0.12)[inside]
    new = res.maps.texture[inside]
    assert np.corrcoef(new[:, 0] - new[:, 2], tiled[:, 0] - tiled[:, 2])[0, 1] > 0.6
    assert np.corrcoef(av.texture[inside][:, 0] - av.texture[inside][:, 2], tiled[:, 0] - tiled[:, 2])[0, 1] < 0.2


def test_swap_keeps_a_s_untouched_garments_bit_identical(folders, body, completer):
    from diffav.edit.ops import swap_edit

    a, b = _read(folders[0].folder), _read(folders[1].folder)
    res = swap_edit(a, b, "upper", completer)
    m = res.maps
    untouched = (a.segmentation != UPPER) & (m.segmentation != UPPER)
    assert np.array_equal(m.texture[untouched], a.texture[untouched])
    assert np.array_equal(m.segmentation[untouched], a.segmentation[untouched])
    # Untouched is most of A: its trousers, shoes, face and hair (not the whole map repainted).
    for g in ("lower", "shoes", "face"):
        lab = a.segmentation == GARMENT_LABELS.index(g)
        assert (untouched & ~res.changed)[lab].mean() > 0.9, g
    # B's seen garment texels are in A's partial texture now, as they were in B's.
    seen_b = b.visibility & (b.partial_segmentation == UPPER)
    assert np.array_equal(m.partial_texture[seen_b], b.partial_texture[seen_b])
    # Its unseen texels (the back) are B's completed garment, not the network's new guess.
    from_b = (m.segmentation == UPPER) & (b.segmentation == UPPER) & ~seen_b
    assert from_b.sum() > 0.8 * ((b.segmentation == UPPER) & ~seen_b).sum() and res.info["completed_texels_from_b"] == from_b.sum()
    assert np.array_equal(m.texture[from_b], b.texture[from_b])
    # B's cut: A's long sleeves became B's short ones.
    from diffav.edit.length import limb_texels

    arms = limb_texels(body, a.uv_res).arm_zone
    before, after, of_b = ((x.segmentation[arms] == UPPER).mean() for x in (a, m, b))
    assert before > 0.9 and abs(after - of_b) < 0.1, (before, after, of_b)


def test_length_edit_to_another_subject_s_lengths_matches_its_truth(folders, body, completer, length_model):
    """A edited to B's sleeve and trouser length: the arms' and legs' labels against B's ground
    truth (the issue's target: IoU >= 0.85)."""
    from diffav.edit.evaluate import length_pair_scores

    a, b = folders
    for x, y in ((a, b), (b, a)):
        s = length_pair_scores(body, completer, length_model, x, y)
        assert s["vs_b"]["arms"] >= 0.85 and s["vs_b"]["legs"] >= 0.85, s


def test_length_edit_repaints_only_the_changed_limbs(folders, body, completer, length_model):
    from diffav.edit.ops import length_edit

    av = _read(folders[1].folder)
    res = length_edit(av, 1.0, 1.0, completer, length_model, body)
    keep = ~res.changed
    assert 0 < res.changed.sum() < 0.25 * av.segmentation.size
    assert np.array_equal(res.maps.texture[keep], av.texture[keep])
    from diffav.edit.length import limb_texels

    limbs = limb_texels(body, av.uv_res)
    assert (res.maps.segmentation[limbs.arm_zone] == UPPER).mean() > 0.9  # long sleeves now
    assert not np.array_equal(res.maps.displacement, av.displacement)  # a new displacement


def test_edit_command_writes_an_avatar_folder_that_can_be_edited_again(folders, tmp_path, capsys):
    from diffav.cli.main import main

    out = tmp_path / "swapped"
    rc = main(["edit", "swap", str(folders[0].folder), str(folders[1].folder), "--garment", "upper", "--out", str(out),
               "--views", "2", "--res", "64", "--spp", "1"])
    assert rc == 0, capsys.readouterr().err
    names = {p.name for p in out.iterdir()}
    assert {"avatar.glb", "avatar.obj", "avatar.png", "texture.png", "segmentation.png", "displacement.exr", "partial_texture.png",
            "partial_segmentation.png", "visibility.png", "fit.json", "turntable.gif", "report.png", "edit.json"} <= names
    again = _read(out)
    assert again.uv_res == 128
    untouched = (_read(folders[0].folder).segmentation != UPPER) & (again.segmentation != UPPER)
    assert np.array_equal(_texture8(out)[untouched], _texture8(folders[0].folder)[untouched])


def _fails(argv, capsys, out):
    from diffav.cli.main import main

    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("diffav: error: "), (rc, err)
    assert not out.exists()
    return err[0]


def test_bad_input_is_one_line_exit_2_and_nothing_written(folders, tmp_path, capsys):
    a, b = (str(f.folder) for f in folders)
    out = tmp_path / "o"
    # An avatar folder with a missing file.
    broken = tmp_path / "broken"
    shutil.copytree(a, broken)
    (broken / "visibility.png").unlink()
    assert "missing visibility.png" in _fails(["edit", "length", str(broken), "--sleeve", "0.5", "--out", str(out)], capsys, out)
    # Two avatars of different UV resolutions.
    small = tmp_path / "small"
    shutil.copytree(b, small)
    _shrink(small, 64)
    assert "64" in _fails(["edit", "swap", a, str(small), "--out", str(out)], capsys, out)
    # An unknown garment.
    assert "unknown garment 'hat'" in _fails(["edit", "swap", a, b, "--garment", "hat", "--out", str(out)], capsys, out)
    sample = tmp_path / "sample.png"
    sample.write_text("not an image")
    assert "hat" in _fails(["edit", "texture", a, "--garment", "hat", "--sample", str(sample), "--out", str(out)], capsys, out)
    # An unreadable sample image.
    assert str(sample) in _fails(["edit", "texture", a, "--sample", str(sample), "--out", str(out)], capsys, out)
    # A length outside [0, 1].
    for flag, v in (("--sleeve", "1.5"), ("--legs", "-0.1"), ("--legs", "nan")):
        assert "outside [0, 1]" in _fails(["edit", "length", a, flag, v, "--out", str(out)], capsys, out)


def _shrink(folder, r):
    """Rewrite an avatar folder's UV maps at r x r (what models of another resolution write)."""
    import cv2

    from diffav.io.images import read_exr, write_exr

    for name in ("texture.png", "segmentation.png", "partial_texture.png", "partial_segmentation.png", "visibility.png"):
        img = cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(folder / name), cv2.resize(img, (r, r), interpolation=cv2.INTER_NEAREST))
    ch = read_exr(folder / "displacement.exr")
    write_exr(folder / "displacement.exr", {k: cv2.resize(v, (r, r)) for k, v in ch.items()})


def test_length_rule_cuts_where_the_generator_does(body):
    """The edited segmentation of a subject's own outfit at other lengths is that outfit's truth
    (the rule is the generator's, run on the average body): nearly every arm and leg texel."""
    from diffav.edit.length import edit_segmentation, limb_iou, limb_texels
    from diffav.edit.length_pairs import subject_variants

    vs, _ = subject_variants(body, SEED, 2, 64, [(0.5, 0.3), (1.0, 1.0)])
    limbs = limb_texels(body, 64)
    for (ln, _, seg) in vs[1:]:
        iou = limb_iou(edit_segmentation(vs[0][2], limbs, *ln), seg, limbs)
        assert iou["arms"] > 0.95 and iou["legs"] > 0.95, (ln, iou)
    # 0 leaves no sleeve on the arm zone, and the rule leaves other labels (hands, shoes) alone.
    none = edit_segmentation(vs[0][2], limbs, 0.0, 0.0)
    assert not (none[limbs.arm_zone] == UPPER).any()
    other = ~np.isin(vs[0][2], (GARMENT_LABELS.index("skin"), UPPER, LOWER))
    assert np.array_equal(none[other], vs[0][2][other])


def test_length_training_runs_two_steps(tmp_path, body):
    """The length preset's tiny twin trains on UV-space pairs and exports a loadable model."""
    from diffav.completion.presets import preset
    from diffav.completion.training import train_stage
    from diffav.edit.length_pairs import length_pairs
    from diffav.edit.ops import load_length_model

    pairs = length_pairs(body, SEED, [3], 64, variants=1, pairs=2, progress=False)
    assert pairs["texture"].shape == (2, 3, 64, 64) and pairs["keep"].min() == 0
    summary = train_stage(preset("length-tiny"), "pairs", tmp_path, dataset=pairs, progress=False)
    assert summary["steps"] == 2
    m = load_length_model(tmp_path / "length.safetensors")
    assert m.stage == "length" and m.uv_res == 64
