"""Layout transfer (``diffav export --layout``): an avatar's texture baked into another UV layout
of the same surface comes back, through that layout, as it was; a texel of the target is the
colour of its own 3D point; texels off the avatar are reported, not filled; bad input is one
line, exit 2, nothing written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from diffav.errors import InputError
from diffav.registration.bake import texel_surface
from diffav.registration.layout import MAX_DISTANCE, transfer_maps

T = 256


def _pattern(p: np.ndarray) -> np.ndarray:
    """(N, 3) a smooth colour of 3D position (metres): a few centimetres per period."""
    return (0.5 + 0.4 * np.stack([np.sin(23 * p[:, 0] + 3 * p[:, 1]), np.sin(19 * p[:, 1] - 5 * p[:, 2]),
                                  np.sin(29 * p[:, 2] + 7 * p[:, 0])], 1)).astype(np.float32)


def _rotated(uv: np.ndarray, degrees: float = 30.0, scale: float = 0.68) -> np.ndarray:
    """Another layout of the same surface: every island turned and shrunk about the centre, so
    that no texel centre of one layout falls on one of the other."""
    a = np.radians(degrees)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return 0.5 + ((uv - 0.5) @ R.T) * scale


@pytest.fixture(scope="module")
def anny(body):
    import torch

    with torch.no_grad():
        v = body().vertices[0].double().numpy()
    return v, body.faces.numpy(), body.uv.double().numpy(), body.uv_faces.numpy()


@pytest.fixture(scope="module")
def texture(anny):
    """(T, T, 3) the pattern baked into Anny's layout, gutters filled."""
    from diffav.uv import dilate_map

    raster, pts, _ = texel_surface(*anny, T)
    tex = np.zeros((T, T, 3), np.float32)
    tex[raster.mask] = _pattern(pts)
    return np.asarray(dilate_map(tex, raster.mask, 4), np.float32), np.array(raster.mask)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(-10 * np.log10(np.mean((a.astype(np.float64) - b) ** 2)))


def test_round_trip_through_another_layout(anny, texture):
    v, f, uv, uvf = anny
    tex, layout = texture
    labels = np.zeros((64, 64), np.int32)
    labels[:, 32:] = 4
    other = _rotated(uv)
    fwd = transfer_maps(v, f, uv, uvf, tex, labels, v, f, other, uvf, T)
    assert fwd.coverage == 1.0 and fwd.summary()["uncovered_texels"] == 0
    # Each target texel holds the colour of its own surface point (bilinear error of a smooth map).
    raster, pts, _ = texel_surface(v, f, other, uvf, T)
    assert _psnr(fwd.texture[raster.mask], _pattern(pts)) > 40  # measured 53.3 dB
    assert set(np.unique(fwd.labels[fwd.covered])) <= {0, 4} and (fwd.labels[fwd.covered] == 4).mean() > 0.2
    back = transfer_maps(v, f, other, uvf, fwd.texture, None, v, f, uv, uvf, T)
    keep = back.covered & layout
    assert keep.sum() > 0.99 * layout.sum()
    assert _psnr(back.texture[keep], tex[keep]) >= 35  # the target; measured 46.7 dB at 256²


def test_uncovered_texels_are_reported_not_filled(anny, texture):
    v, f, uv, uvf = anny
    tex, _ = texture
    # The target: the body plus a far copy of its head's faces (a part the avatar does not cover).
    head = np.flatnonzero(v[f].mean(1)[:, 1] > v[:, 1].max() - 0.15)
    v2 = np.concatenate([v, v + (0.0, 0.0, 0.5)])
    f2 = np.concatenate([f, f[head] + len(v)])
    uv2 = np.concatenate([_rotated(uv, 0.0, 0.5) * 0.5, 0.5 + _rotated(uv, 0.0, 0.5) * 0.5])
    uvf2 = np.concatenate([uvf, uvf[head] + len(uv)])
    got = transfer_maps(v, f, uv, uvf, tex, None, v2, f2, uv2, uvf2, T)
    empty = got.layout & ~got.covered
    assert got.summary()["uncovered_texels"] == empty.sum() > 100 and 0.5 < got.coverage < 1.0
    assert (got.texture[empty] == 0).all()  # left empty, not invented
    assert (got.distance[empty] >= MAX_DISTANCE).all() and (got.distance[got.covered] < MAX_DISTANCE).all()


def test_mesh_off_the_body_names_the_distance(anny, texture):
    v, f, uv, uvf = anny
    with pytest.raises(InputError, match=r"far.obj: does not lie on the avatar's surface \(median distance 1\d\d\.\d cm"):
        transfer_maps(v, f, uv, uvf, texture[0], None, v + (2.0, 0.0, 0.0), f, uv, uvf, 64, what="far.obj")


def _avatar_folder(tmp_path, body, anny, texture):
    """An avatar folder as ``diffav avatar`` writes it (the maps and fit.json read back), rest pose."""
    from diffav.io.images import write_exr, write_png

    folder = tmp_path / "avatar"
    folder.mkdir()
    tex, layout = texture
    small = tex[::4, ::4]
    labels = np.where(layout[::4, ::4], 4, 0).astype(np.uint8)
    for name in ("texture.png", "partial_texture.png"):
        write_png(folder / name, small)
    write_png(folder / "avatar.png", tex)
    write_png(folder / "segmentation.png", labels)
    write_png(folder / "partial_segmentation.png", labels)
    write_png(folder / "visibility.png", labels * 0)
    z = np.zeros(small.shape[:2], np.float32)
    write_exr(folder / "displacement.exr", {"disp.T": z, "disp.B": z, "disp.N": z})
    (folder / "fit.json").write_text(json.dumps({"pose": np.zeros((body.num_joints, 3)).tolist(), "shape": [0.5] * 6}))
    return folder


def _obj(path, v, f, uv):
    lines = [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v] + [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_writes_the_maps(tmp_path, body, anny, texture, capsys):
    from diffav.cli.export_cmd import main
    from diffav.core.mesh import split_uv_seams
    from diffav.io.images import read_image, read_label_map

    v, f, uv, uvf = anny
    folder = _avatar_folder(tmp_path, body, anny, texture)
    split = split_uv_seams(f, uvf)  # an OBJ that trimesh reads back with one uv per vertex
    target = _obj(tmp_path / "target.obj", v[split.vertex_index], split.faces, _rotated(uv)[split.uv_index])
    out = tmp_path / "out"
    assert main([str(folder), "--layout", str(target), "--out", str(out), "--size", "128"]) == 0
    assert "covers 100.00 %" in capsys.readouterr().out
    assert read_image(out / "texture.png").shape == (128, 128, 3)
    rec = json.loads((out / "layout.json").read_text())
    assert rec["coverage"] == 1.0 and rec["uncovered_texels"] == 0 and rec["distance_m"]["median"] < 1e-4
    seg = read_label_map(out / "segmentation.png")
    cov = read_label_map(out / "covered.png") > 0
    assert cov.sum() == rec["layout_texels"] and set(np.unique(seg[cov])) == {4}


@pytest.mark.parametrize("case, message", [
    ("no_folder", "avatar folder not found"),
    ("no_uv", "has no texture coordinates"),
    ("missing_layout", "--layout mesh not found"),
    ("far", "does not lie on the avatar's surface (median distance"),
])
def test_cli_bad_input_is_one_line(tmp_path, body, anny, texture, capsys, case, message):
    from diffav.cli.export_cmd import main

    v, f, uv, uvf = anny
    folder = tmp_path / "nowhere" if case == "no_folder" else _avatar_folder(tmp_path, body, anny, texture)
    target = tmp_path / "target.obj"
    if case == "no_uv":
        target.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v[:3]) + "f 1 2 3\n")
    elif case == "far":
        from diffav.core.mesh import split_uv_seams

        split = split_uv_seams(f, uvf)
        _obj(target, v[split.vertex_index] + (0.0, 0.0, 0.3), split.faces, uv[split.uv_index])
    elif case != "missing_layout":
        _obj(target, v, f, np.zeros((len(v), 2)))
    out = tmp_path / "out"
    assert main([str(folder), "--layout", str(target), "--out", str(out), "--size", "64"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()
