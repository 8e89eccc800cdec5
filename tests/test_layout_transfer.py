"""Textures in other UV layouts (issue 24, item 4): ``diffav export --layout`` and ``diffav
import-texture`` on a generated subject's avatar folder and an xatlas re-UV of its own mesh.

- Anny -> the xatlas layout -> Anny gives the texture back at >= 35 dB over the covered texels;
- a texture made in the xatlas layout, imported, renders as the xatlas mesh wearing it does
  (median ΔE00 <= 1);
- texels the other mesh does not reach are counted and marked, never filled in;
- bad input (no UVs, a mesh off the body, a texture of the wrong size, a folder with missing
  files) is one line naming the file, exit 2, nothing written.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

# Subjects of a synth seed that the shipped completion networks were not trained on.
SEED = 29
T = 256  # the avatar's export texture (avatar.png), upsampled from the networks' R = 128
S = 1024  # the xatlas layout's maps: 4x T's side (see test_round_trip_through_an_xatlas_layout)


def _pattern(p: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB colours of 3D points (metres), smooth over tens of centimetres."""
    return (0.5 + 0.35 * np.stack([np.sin(9 * p[:, 0] + 2 * p[:, 1]), np.sin(7 * p[:, 1] - 3 * p[:, 2]),
                                   np.sin(11 * p[:, 2] + 4 * p[:, 0])], 1)).astype(np.float32)


@pytest.fixture(scope="module")
def avatar(tmp_path_factory, body):
    """An avatar folder (what `diffav avatar` writes) of a generated subject, clothed, rest pose."""
    from diffav.completion.model import Completer
    from diffav.edit.synthetic import write_synthetic_avatar

    root = tmp_path_factory.mktemp("layout")
    return write_synthetic_avatar(root / "avatar", body, Completer.load(), SEED, 0, texture_size=T).folder


@pytest.fixture(scope="module")
def xatlas_obj(avatar, tmp_path_factory):
    """The avatar's own mesh (avatar.obj) with a new UV layout made by xatlas."""
    xatlas = pytest.importorskip("xatlas")
    from diffav.edit.layout import read_layout_mesh
    from diffav.io.mesh import obj_bytes

    m = read_layout_mesh(avatar / "avatar.obj")
    atlas = xatlas.Atlas()
    atlas.add_mesh(m.vertices.astype(np.float32), m.faces.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding = S, 2
    atlas.generate(xatlas.ChartOptions(), pack)
    vmap, idx, uv = atlas[0]
    path = tmp_path_factory.mktemp("xatlas") / "xatlas.obj"
    path.write_bytes(obj_bytes(m.vertices[vmap], idx, uv, idx, comment="diffav avatar", mtl="none.mtl", material="xatlas"))
    return path


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(-10 * np.log10(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def test_round_trip_through_an_xatlas_layout(avatar, xatlas_obj, tmp_path):
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import export_layout, import_texture, write_layout_export
    from diffav.io.images import read_image, read_label_map

    ex = export_layout(avatar, xatlas_obj, size=S)
    rep = ex.report
    assert rep["texels"]["too_far"] == 0 and rep["covered_fraction"] == 1.0
    assert rep["distance_mm"]["median"] < 0.01  # the same surface: every texel finds itself
    paths = write_layout_export(tmp_path / "exported", ex)
    on_disk = json.loads(Path(paths["report"]).read_text())
    assert on_disk["texels"] == rep["texels"] and on_disk["files"]["texture"] == "texture.png"
    # The labels went over whole: every garment the avatar wears is in the other layout.
    own = read_avatar(avatar)
    seg = read_label_map(paths["segmentation"])
    assert set(np.unique(seg[ex.baked])) == set(np.unique(own.segmentation[own.segmentation > 0]))

    back = import_texture(paths["texture"], xatlas_obj, avatar)
    assert back.report["texels"]["kept"] == 0
    covered = back.imported
    # The target, over the covered texels: measured 38.6 dB (bilinear twice; 34.7 dB
    # with the other layout at 2x instead of 4x the avatar texture's side).
    psnr = _psnr(back.maps.export_texture[covered], own.export_texture[covered])
    print(f"round trip: {psnr:.2f} dB over {covered.sum()} texels")
    assert psnr >= 35.0
    assert read_image(paths["texture"]).shape == (S, S, 3)


def test_imported_texture_renders_as_its_own_mesh_does(avatar, xatlas_obj, tmp_path, backend, body):
    """A texture made in the xatlas layout (a pattern of 3D position), imported onto the avatar:
    the avatar's render matches the xatlas mesh's render with it, median ΔE00 <= 1 (measured
    0.43 front, 0.30 back at 160², 32 spp; the pattern baked straight into Anny's layout at the
    same size gave the same, so that is the renders' noise and the texture's size, not the import)."""
    import torch

    from diffav.avatar.assemble import avatar_render_mesh
    from diffav.avatar.rerender import lit_scene, render_view
    from diffav.core.colour import delta_e_ciede2000, srgb_to_lab
    from diffav.core.mesh import body_render_mesh
    from diffav.edit.layout import import_texture, read_layout_mesh
    from diffav.edit.writer import build_avatar
    from diffav.io.images import srgb_to_linear, to_uint8, write_png
    from diffav.registration.bake import texel_surface
    from diffav.render.camera import orbit_camera
    from diffav.render.framing import framing
    from diffav.uv import dilate_map

    src = read_layout_mesh(xatlas_obj)
    raster, pts, _ = texel_surface(src.vertices, src.faces, src.uv, src.uv_faces, S)
    tex = np.zeros((S, S, 3), np.float32)
    tex[raster.mask] = _pattern(pts)
    tex = np.asarray(dilate_map(tex, raster.mask, 4), np.float32)
    write_png(tmp_path / "pattern.png", to_uint8(tex))

    res = import_texture(tmp_path / "pattern.png", xatlas_obj, avatar, body=body)
    # Texel by texel, against the pattern at each avatar texel's own point: measured 0.12 median.
    surf = read_layout_mesh(avatar / "avatar.obj")
    own_raster, own_pts, _ = texel_surface(surf.vertices, surf.faces, surf.uv, surf.uv_faces, T)
    texel_de = delta_e_ciede2000(srgb_to_lab(torch.from_numpy(res.maps.export_texture[own_raster.mask].astype(np.float64))),
                                 srgb_to_lab(torch.from_numpy(_pattern(own_pts).astype(np.float64))))
    assert float(texel_de.median()) < 0.5
    # The avatar as its folder would hold it (test_texels_off_the_other_mesh... writes one).
    av = build_avatar(body, res.maps)
    mine, _ = avatar_render_mesh(av, "imported")
    theirs, _ = body_render_mesh(src.vertices, src.faces, src.uv, src.uv_faces,
                                 texture=srgb_to_linear(to_uint8(tex).astype(np.float32) / 255), name="xatlas")
    rig = framing(av.vertices.min(0) - 0.03, av.vertices.max(0) + 0.03, fov=40.0)
    med = []
    for yaw in (0.0, np.pi):
        cam = orbit_camera(yaw, 160, 160, rig, "view")
        # 32 spp: at 4 the path tracer's noise alone is ~1 dE00 (the pattern baked straight
        # into Anny's layout measured 0.996 at the front, as the import did).
        a = render_view(lit_scene([mine], cam, spp=32), cam, 32)
        b = render_view(lit_scene([theirs], cam, spp=32), cam, 32)
        m = a.mask & b.mask
        assert m.sum() > 0.9 * b.mask.sum() > 1000
        de = delta_e_ciede2000(srgb_to_lab(torch.from_numpy(a.srgb[m].astype(np.float64))),
                               srgb_to_lab(torch.from_numpy(b.srgb[m].astype(np.float64))))
        med.append(float(de.median()))
    print(f"median dE00 front, back: {med}")
    assert max(med) <= 1.0, med


def test_texels_off_the_other_mesh_are_reported_not_filled(avatar, xatlas_obj, tmp_path):
    """Export into a layout whose mesh is half off the body; import from a mesh of half the body."""
    from diffav.cli.layout_cmd import import_main
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import export_layout, import_texture, read_layout_mesh
    from diffav.io.images import read_label_map, write_png
    from diffav.io.mesh import obj_bytes

    src = read_layout_mesh(xatlas_obj)
    v = src.vertices.copy()
    upper = v[:, 1] > np.median(v[:, 1])
    v[upper] += (0.0, 0.0, 0.2)  # the top half 20 cm in front of the body (its faces torn at the cut)
    off = tmp_path / "half_off.obj"
    off.write_bytes(obj_bytes(v, src.faces, src.uv, src.uv_faces, comment="diffav avatar", mtl="none.mtl", material="half"))
    ex = export_layout(avatar, off, size=256, min_coverage=0.2)
    t = ex.report["texels"]
    far = ex.layout & ~ex.baked
    assert t["too_far"] == far.sum() > 0.2 * t["layout"] and t["baked"] + t["too_far"] == t["layout"]
    assert (ex.texture[far] == 0).all() and (ex.segmentation[far] == 0).all()  # left empty
    assert ex.report["distance_mm"]["max"] > 150

    # Import from the lower half of the body only: the upper half keeps the avatar's texture.
    keep = ~upper[src.faces].any(1)
    lower = tmp_path / "lower.obj"
    lower.write_bytes(obj_bytes(src.vertices, src.faces[keep], src.uv, src.uv_faces[keep], comment="diffav avatar", mtl="none.mtl",
                                     material="lower"))
    tex = np.full((64, 64, 3), 0.8, np.float32)
    write_png(tmp_path / "grey.png", (tex * 255).astype(np.uint8))
    own = read_avatar(avatar)
    res = import_texture(tmp_path / "grey.png", lower, avatar, min_coverage=0.2)
    kept = res.layout & ~res.imported
    assert res.report["texels"]["kept"] == kept.sum() > 0.2 * res.layout.sum()
    assert np.array_equal(res.maps.export_texture[kept], own.export_texture[kept])
    assert np.abs(res.maps.export_texture[res.imported] - 204 / 255).max() < 1e-6
    # The same through the command: a new avatar folder, its coverage marked, edit can read it.
    out = tmp_path / "imported"
    assert import_main([str(tmp_path / "grey.png"), "--layout", str(lower), str(avatar), "--out", str(out),
                        "--min-coverage", "0.2"]) == 0
    again = read_avatar(out)
    rec = json.loads((out / "import.json").read_text())
    cov = read_label_map(out / "coverage.png")
    assert rec["texels"]["kept"] == (cov == 128).sum() and rec["texels"]["imported"] == (cov == 255).sum()
    assert np.array_equal(again.export_texture, res.maps.export_texture)
    assert np.array_equal(again.segmentation, own.segmentation)


def test_texture_coordinates_outside_the_map_are_reported(avatar, xatlas_obj, tmp_path):
    """A layout half outside [0, 1] (its u shifted by 0.5): on export, its faces there get no
    texel and are counted; on import, the avatar texels that land there keep their own texture."""
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import export_layout, import_texture, read_layout_mesh
    from diffav.io.images import write_png
    from diffav.io.mesh import obj_bytes

    src = read_layout_mesh(xatlas_obj)
    shifted = tmp_path / "shifted.obj"
    shifted.write_bytes(obj_bytes(src.vertices, src.faces, src.uv + (0.5, 0.0), src.uv_faces, comment="diffav avatar", mtl="none.mtl",
                                       material="shifted"))
    ex = export_layout(avatar, shifted, size=128, min_coverage=0.0)
    faces = ex.report["target_faces"]
    assert faces["uv_outside_unit_square"] > 0.2 * faces["total"] and faces["without_texels"] >= faces["uv_outside_unit_square"]
    write_png(tmp_path / "grey.png", np.full((64, 64, 3), 204, np.uint8))
    res = import_texture(tmp_path / "grey.png", shifted, avatar, min_coverage=0.2)
    t = res.report["texels"]
    kept = res.layout & ~res.imported
    assert t["too_far"] == 0 and t["kept"] == t["outside_source_map"] == kept.sum() > 0.2 * t["layout"]
    assert np.array_equal(res.maps.export_texture[kept], read_avatar(avatar).export_texture[kept])


def _incomplete(avatar, tmp_path):
    folder = tmp_path / "incomplete"
    shutil.copytree(avatar, folder)
    (folder / "fit.json").unlink()
    return folder


@pytest.mark.parametrize("case, expect", [
    ("no_uv", "nouv.obj: has no texture coordinates"),
    ("off_body", "off.obj: does not lie on the avatar's surface"),
    ("missing", "incomplete: not a complete avatar folder, missing fit.json"),
    ("bad_size", "--size must be 16..8192"),
])
def test_export_bad_input_is_one_line_exit_2_nothing_written(case, expect, avatar, xatlas_obj, tmp_path, capsys):
    from diffav.cli.main import main

    folder, target, extra = avatar, xatlas_obj, []
    if case == "no_uv":
        target = tmp_path / "nouv.obj"
        target.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    elif case == "off_body":
        target = tmp_path / "off.obj"
        target.write_text("".join(s if not s.startswith("v ") else _shifted(s) for s in xatlas_obj.read_text().splitlines(True)))
    elif case == "missing":
        folder = _incomplete(avatar, tmp_path)
    else:
        extra = ["--size", "100000"]
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["export", str(folder), "--layout", str(target), "--out", str(out), "--size", "64", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1, err
    if case == "off_body":  # the distance is reported: the mesh is 1 m to the side
        assert float(err.split("median distance ")[1].split(" mm")[0]) > 500
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def _shifted(line: str) -> str:
    x, y, z = (float(t) for t in line.split()[1:4])
    return f"v {x + 1.0:.6f} {y:.6f} {z:.6f}\n"


@pytest.mark.parametrize("case, expect", [
    ("not_square", "wide.png: texture is 64x32"),
    ("no_uv", "nouv.obj: has no texture coordinates"),
    ("missing", "incomplete: not a complete avatar folder, missing fit.json"),
])
def test_import_bad_input_is_one_line_exit_2_nothing_written(case, expect, avatar, xatlas_obj, tmp_path, capsys):
    from diffav.cli.main import main
    from diffav.io.images import write_png

    texture, folder, source = tmp_path / "tex.png", avatar, xatlas_obj
    write_png(texture, np.full((32, 32, 3), 100, np.uint8))
    if case == "not_square":
        texture = tmp_path / "wide.png"
        write_png(texture, np.zeros((32, 64, 3), np.uint8))
    elif case == "no_uv":
        source = tmp_path / "nouv.obj"
        source.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    else:
        folder = _incomplete(avatar, tmp_path)
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["import-texture", str(texture), "--layout", str(source), str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1, err
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_rest_pose_surface(avatar, body, tmp_path):
    """--pose rest: a mesh that lies on the clothed avatar in Anny's rest pose (the GLB's bind
    pose; the avatar's own mesh there, its layout turned and shrunk) is found on it; --pose
    fitted (the generated subject's A-pose) finds much of it off the body."""
    from diffav.edit.folder import read_avatar
    from diffav.edit.layout import export_layout
    from diffav.edit.writer import build_avatar
    from diffav.io.mesh import obj_bytes

    av = build_avatar(body, read_avatar(avatar))
    a = np.radians(30.0)
    uv = 0.5 + ((av.uv - 0.5) @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])) * 0.68
    target = tmp_path / "rest.obj"
    target.write_bytes(obj_bytes(av.rest_vertices, av.faces, uv, av.uv_faces, comment="diffav avatar", mtl="none.mtl", material="rest"))
    rest = export_layout(avatar, target, size=128, pose="rest")
    assert rest.report["covered_fraction"] == 1.0 and rest.report["distance_mm"]["median"] < 0.1
    fitted = export_layout(avatar, target, size=128, pose="fitted", min_coverage=0.0)
    assert fitted.report["covered_fraction"] < 0.9 and fitted.report["distance_mm"]["max"] > 50


def test_obj_reader_reads_polygons_and_relative_indices(tmp_path):
    """The slow path (quads, negative indices, v/vt/vn) reads what the fast path would."""
    from diffav.edit.layout import read_layout_mesh

    p = tmp_path / "quad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
                 "f -4/-4/1 -3/-3/1 -2/-2/1 -1/-1/1\n")
    m = read_layout_mesh(p)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]] and m.uv_faces.tolist() == m.faces.tolist()
    assert m.uv.shape == (4, 2)


def test_other_formats_through_trimesh(tmp_path):
    """A GLB with texture coordinates reads (one uv per vertex); one without is refused, naming the file."""
    import trimesh
    from PIL import Image

    from diffav.edit.layout import read_layout_mesh
    from diffav.errors import InputError

    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64) * 0.5 + 0.25
    vis = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (4, 4)))
    trimesh.Trimesh(v, f, visual=vis, process=False).export(tmp_path / "quad.glb")
    m = read_layout_mesh(tmp_path / "quad.glb")
    assert m.faces.shape == (2, 3) and np.allclose(np.sort(m.uv, 0), np.sort(uv, 0), atol=1e-6)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "bare.glb")
    with pytest.raises(InputError, match="bare.glb: has no texture coordinates"):
        read_layout_mesh(tmp_path / "bare.glb")
