"""The render job (`diffav render`) end to end on tiny meshes the tests write themselves.

Every render is tiny (24-48 px, 1-4 spp, a few views); the default body is rendered once.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from diffav.errors import InputError, MissingDependencyError
from diffav.io.images import read_exr, read_image, srgb_to_linear
from diffav.render.camera import Camera, RigConfig, orbit_rig
from diffav.render_job import RenderJobConfig, read_summary, run_render

# ---------------------------------------------------------------------------------------------
# Mesh writers

# For each face of the cube: outward normal, then the (u, v) axes of its texture, u x v = normal.
CUBE_FACES = {
    (0, 0, 1): ((1, 0, 0), (0, 1, 0)),
    (0, 0, -1): ((-1, 0, 0), (0, 1, 0)),
    (1, 0, 0): ((0, 0, -1), (0, 1, 0)),
    (-1, 0, 0): ((0, 0, 1), (0, 1, 0)),
    (0, 1, 0): ((1, 0, 0), (0, 0, -1)),
    (0, -1, 0): ((1, 0, 0), (0, 0, 1)),
}


def write_textured_cube(folder: Path, texture: np.ndarray, name: str = "cube", half: float = 0.5) -> Path:
    """An OBJ + MTL + PNG cube centred at the origin; every face maps the whole texture, upright
    (texture row 0 at the top of the side faces, v up as in OBJ)."""
    from PIL import Image

    Image.fromarray(texture).save(folder / f"{name}.png")
    (folder / f"{name}.mtl").write_text(f"newmtl mat\nKd 1 1 1\nmap_Kd {name}.png\n")
    lines = [f"mtllib {name}.mtl", "usemtl mat", "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    faces = []
    for k, (n, (u, v)) in enumerate(CUBE_FACES.items()):
        n, u, v = (np.asarray(a, float) * half for a in (n, u, v))
        for c in (n - u - v, n + u - v, n + u + v, n - u + v):
            lines.append("v {:g} {:g} {:g}".format(*c))
        b = 4 * k + 1
        faces += [f"f {b}/1 {b + 1}/2 {b + 2}/3", f"f {b}/1 {b + 2}/3 {b + 3}/4"]
    path = folder / f"{name}.obj"
    path.write_text("\n".join(lines + faces) + "\n")
    return path


def solid(rgb, size: int = 8) -> np.ndarray:
    return np.broadcast_to(np.asarray(rgb, np.uint8), (size, size, 3)).copy()


def cube_corners(half: float = 0.5) -> np.ndarray:
    return np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])


def exr_rgb(e: dict) -> np.ndarray:
    return np.stack([e["R"], e["G"], e["B"]], -1)


def eroded(mask: np.ndarray, r: int = 2) -> np.ndarray:
    """Pixels whose (2r+1)^2 neighbourhood is all inside ``mask``: away from silhouette edges."""
    import cv2

    return cv2.erode(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0


def job(mesh, out: Path, **kw) -> RenderJobConfig:
    base = dict(mesh=None if mesh is None else str(mesh), out=str(out), rig="orbit", views=2, res=32, spp=2,
                passes="rgb,mask", preset="plain", animation="none", progress=False)
    base.update(kw)
    return RenderJobConfig(**base)


@pytest.fixture(scope="module")
def red_cube(tmp_path_factory) -> Path:
    return write_textured_cube(tmp_path_factory.mktemp("red_cube"), solid((200, 40, 40)))


# ---------------------------------------------------------------------------------------------
# A textured OBJ, every output file


@pytest.fixture(scope="module")
def orbit_job(red_cube, tmp_path_factory):
    out = tmp_path_factory.mktemp("orbit")
    cfg = job(red_cube, out, views=3, res=48, spp=4, passes="rgb,uv,mask,depth,normal", fov=60.0, animation="gif")
    return run_render(cfg), out


def test_orbit_job_writes_every_file(orbit_job):
    summary, out = orbit_job
    assert (summary["views"], summary["rendered"], summary["skipped"]) == (3, 3, 0)
    assert read_summary(out)["rendered"] == 3
    for i in range(3):
        name = f"view_{i:03d}"
        assert (out / "views" / f"{name}.exr").is_file()
        for p in ("rgb", "uv", "mask", "depth", "normal"):
            img = read_image(out / "views" / f"{name}_{p}.png")
            assert img.shape[:2] == (48, 48), p
        cam = json.loads((out / "cameras" / f"{name}.json").read_text())
        assert np.asarray(cam["K"]).shape == (3, 3) and np.asarray(cam["R"]).shape == (3, 3)
        assert len(cam["t"]) == 3 and (cam["width"], cam["height"]) == (48, 48)
        assert cam["name"] == name
    cams = json.loads((out / "cameras.json").read_text())
    assert [c["name"] for c in cams] == ["view_000", "view_001", "view_002"]
    sheet = read_image(out / "contact_sheet.png")
    assert sheet.shape[2] == 3 and sheet.shape[0] >= 48
    import imageio.v3 as iio

    gif = iio.imread(out / "turntable.gif", index=None)
    assert gif.shape[0] == 3 and gif.shape[1:3] == (48, 48)
    assert not list(out.rglob("*.tmp*")), "temporary files left behind"


def test_orbit_job_channels_are_consistent(orbit_job):
    _, out = orbit_job
    for i in range(3):
        e = read_exr(out / "views" / f"view_{i:03d}.exr")
        assert set(e) == {"R", "G", "B", "A", "uv.U", "uv.V", "uv.I", "mask", "Z", "N.X", "N.Y", "N.Z"}
        assert all(ch.shape == (48, 48) for ch in e.values())
        m = e["mask"] > 0.5
        assert 0.05 * m.size < m.sum() < 0.9 * m.size, "the cube must be in view, with background around it"
        # alpha (antialiased coverage) agrees with the exact pixel-centre mask away from edges
        inner, outer = eroded(m), eroded(~m)
        assert e["A"][inner].min() > 0.99 and e["A"][outer].max() < 0.01
        assert (e["Z"][m] > 0).all() and (e["Z"][~m] == 0).all()
        for ch in ("uv.U", "uv.V"):
            assert e[ch][m].min() >= 0.0 and e[ch][m].max() <= 1.0
        assert e["uv.U"][m].max() - e["uv.U"][m].min() > 0.5  # uv varies across the face
        n = np.stack([e["N.X"], e["N.Y"], e["N.Z"]], -1)
        assert np.allclose(np.linalg.norm(n[m], axis=-1), 1.0, atol=1e-3)
        # background is the preset's white
        assert np.allclose(exr_rgb(e)[outer], 1.0, atol=1e-4)


def test_orbit_job_colour_is_the_texture_under_a_white_dome(orbit_job):
    """Diffuse, convex, uniform dome of radiance 1: outgoing radiance = albedo (linear)."""
    _, out = orbit_job
    albedo = srgb_to_linear(np.array([200, 40, 40]) / 255.0)
    for i in range(3):
        e = read_exr(out / "views" / f"view_{i:03d}.exr")
        inner = eroded(e["mask"] > 0.5)
        px = exr_rgb(e)[inner]
        assert np.allclose(px.mean(0), albedo, atol=0.02), (px.mean(0), albedo)
        assert np.allclose(np.median(px, 0), albedo, atol=0.04)
        png = read_image(out / "views" / f"view_{i:03d}_rgb.png")[..., :3] * 255
        assert np.allclose(np.median(png[inner], 0), (200, 40, 40), atol=12)


def test_orbit_job_cameras_project_the_mesh_onto_its_mask(orbit_job):
    """The camera JSON (OpenCV K, R, t) maps the cube's corners onto the rendered silhouette."""
    _, out = orbit_job
    for i in range(3):
        cam = Camera.load(out / "cameras" / f"view_{i:03d}.json")
        px, depth = cam.project(cube_corners())
        assert (depth > 0).all()
        m = read_exr(out / "views" / f"view_{i:03d}.exr")["mask"] > 0.5
        ys, xs = np.nonzero(m)
        assert abs(xs.min() - px[:, 0].min()) <= 1.0 and abs(xs.max() - px[:, 0].max()) <= 1.0
        assert abs(ys.min() - px[:, 1].min()) <= 1.0 and abs(ys.max() - px[:, 1].max()) <= 1.0
        assert np.isclose(np.linalg.det(cam.R), 1.0) and np.allclose(cam.R @ cam.R.T, np.eye(3))
    # Not mirrored: a point on the front face (+Z; u along +x, v along +y) projects to the pixel
    # whose uv pass holds that point's uv. View 0 looks at the front.
    cam = Camera.load(out / "cameras" / "view_000.json")
    e = read_exr(out / "views" / "view_000.exr")
    for x, y in ((0.3, 0.2), (-0.3, 0.25), (0.25, -0.3)):
        pix, _ = cam.project(np.array([[x, y, 0.5]]))
        col, row = (int(round(c)) for c in pix[0])
        assert e["mask"][row, col] == 1
        assert abs(e["uv.U"][row, col] - (x + 0.5)) < 0.05 and abs(e["uv.V"][row, col] - (y + 0.5)) < 0.05


def test_texture_override_is_upright(red_cube, tmp_path):
    """--texture replaces the file's texture; texture row 0 is the top of the front face."""
    from PIL import Image

    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:4] = (220, 30, 30)  # top: red
    tex[4:] = (30, 30, 220)  # bottom: blue
    Image.fromarray(tex).save(tmp_path / "two.png")
    run_render(job(red_cube, tmp_path / "o", views=1, elevation=0.0, fov=60.0, texture=str(tmp_path / "two.png")))
    e = read_exr(tmp_path / "o" / "views" / "view_000.exr")
    rgb, m = exr_rgb(e), eroded(e["mask"] > 0.5)
    rows = np.nonzero(m.any(1))[0]
    mid = (rows.min() + rows.max()) / 2
    yy = np.arange(32)[:, None] * np.ones((1, 32))
    top, bottom = rgb[m & (yy < mid - 1)].mean(0), rgb[m & (yy > mid + 1)].mean(0)
    assert top[0] > 5 * top[2], top
    assert bottom[2] > 5 * bottom[0], bottom


# ---------------------------------------------------------------------------------------------
# Other file formats


def test_ply_with_vertex_colours(tmp_path):
    import trimesh

    box = trimesh.creation.box()
    box.visual.vertex_colors = np.tile([30, 200, 40, 255], (len(box.vertices), 1))
    box.export(tmp_path / "green.ply")
    run_render(job(tmp_path / "green.ply", tmp_path / "o", views=1, fov=60.0))
    e = read_exr(tmp_path / "o" / "views" / "view_000.exr")
    m = eroded(e["mask"] > 0.5)
    assert m.sum() > 20
    g = exr_rgb(e)[m].mean(0)
    assert g[1] > 3 * g[0] and g[1] > 3 * g[2], g
    assert np.allclose(g, srgb_to_linear(np.array([30, 200, 40]) / 255.0), atol=0.03)


def test_glb_with_base_colour(tmp_path):
    import trimesh
    from trimesh.visual.material import PBRMaterial

    box = trimesh.creation.box(extents=(1.0, 0.5, 0.8))
    box.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(baseColorFactor=[40, 60, 210, 255]))
    box.export(tmp_path / "blue.glb")
    run_render(job(tmp_path / "blue.glb", tmp_path / "o", views=2, fov=60.0))
    for i in range(2):
        e = read_exr(tmp_path / "o" / "views" / f"view_{i:03d}.exr")
        m = eroded(e["mask"] > 0.5)
        assert m.sum() > 20
        b = exr_rgb(e)[m].mean(0)
        assert b[2] > 3 * b[0], b  # the material's base colour, not the default grey


def test_plain_glb_renders_grey(tmp_path):
    import trimesh

    trimesh.creation.box().export(tmp_path / "box.glb")
    run_render(job(tmp_path / "box.glb", tmp_path / "o", views=1, fov=60.0))
    e = read_exr(tmp_path / "o" / "views" / "view_000.exr")
    m = eroded(e["mask"] > 0.5)
    assert m.sum() > 20
    assert np.allclose(exr_rgb(e)[m].mean(0), 0.6, atol=0.03)  # RenderMesh's default albedo


def test_up_z_turns_a_z_up_mesh_upright(tmp_path):
    """A z-up post with a nose on its front (-Y, the z-up convention) stands upright, nose to +Z."""
    import trimesh

    post = trimesh.creation.box(extents=(0.3, 0.3, 1.2))  # tall along z
    nose = trimesh.creation.box(extents=(0.1, 0.3, 0.1))
    nose.apply_translation((0.0, -0.25, 0.0))  # sticks out of the post's -Y side by 0.1
    trimesh.util.concatenate([post, nose]).export(tmp_path / "post.ply")

    def render(up):
        out = tmp_path / f"o_{up}"
        run_render(job(tmp_path / "post.ply", out, views=1, res=48, passes="mask,depth", up=up, elevation=0.0))
        e = read_exr(out / "views" / "view_000.exr")
        m = e["mask"] > 0.5
        ys, xs = np.nonzero(m)
        return ys.max() - ys.min() + 1, xs.max() - xs.min() + 1, e["Z"], m

    h, w, depth, m = render("z")
    assert h > 2.5 * w, (h, w)  # upright post seen from the front
    cy, cx = 24, 24
    assert m[cy, cx] and m[cy - 10, cx]
    assert depth[cy, cx] < depth[cy - 10, cx] - 0.05, "the nose must face the camera (+Z)"
    h, w, _, _ = render("y")
    assert h < 2 * w, (h, w)  # y-up: the camera looks down the post's length


def test_labels_feed_the_segmentation_pass(red_cube, tmp_path):
    from PIL import Image

    lab = np.zeros((8, 8), np.uint8)
    lab[:4], lab[4:] = 3, 5
    im = Image.fromarray(lab, mode="L").convert("P")  # a paletted label PNG: indices as stored
    im.putpalette([0, 0, 0] * 256)
    im.save(tmp_path / "labels.png")
    run_render(job(red_cube, tmp_path / "o", views=1, passes="mask,segmentation", elevation=0.0, fov=60.0,
                   labels=str(tmp_path / "labels.png")))
    e = read_exr(tmp_path / "o" / "views" / "view_000.exr")
    m, seg = e["mask"] > 0.5, e["segmentation"]
    assert set(np.unique(seg[m]).tolist()) == {3.0, 5.0}
    assert (seg[~m] == 0).all()
    rows = np.nonzero(m.any(1))[0]
    assert (seg[rows.min() + 1][m[rows.min() + 1]] == 3).all()  # top of the face: label 3
    assert (seg[rows.max() - 1][m[rows.max() - 1]] == 5).all()


def test_rgb_background_with_decimals(red_cube, tmp_path):
    run_render(job(red_cube, tmp_path / "o", views=1, fov=60.0, background="0.25,0.5,0.75"))
    e = read_exr(tmp_path / "o" / "views" / "view_000.exr")
    outer = eroded(e["mask"] < 0.5)
    assert np.allclose(exr_rgb(e)[outer], (0.25, 0.5, 0.75), atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Resume and determinism


def test_resume_renders_only_missing_views(red_cube, tmp_path):
    out = tmp_path / "o"
    cfg = job(red_cube, out, views=3, res=24, passes="mask,uv", animation="gif")
    assert run_render(cfg)["rendered"] == 3
    before = read_exr(out / "views" / "view_001.exr")
    for f in [*(out / "views").glob("view_001*"), out / "cameras" / "view_001.json"]:
        f.unlink()
    # What a run killed mid-write leaves: the rerun removes it.
    (out / "views" / ".view_001.k3x9ab_c.tmp.exr").write_bytes(b"half")
    (out / "cameras" / ".view_001.k3x9ab_c.tmp.json").write_text("{")
    s = run_render(cfg)
    assert not list(out.rglob("*.tmp*"))
    assert (s["rendered"], s["skipped"]) == (1, 2)
    assert (out / "views" / "view_001.exr").is_file() and (out / "cameras" / "view_001.json").is_file()
    assert (out / "views" / "view_001_uv.png").is_file() and (out / "views" / "view_001_mask.png").is_file()
    after = read_exr(out / "views" / "view_001.exr")
    assert all(np.array_equal(before[k], after[k]) for k in before)
    import imageio.v3 as iio

    assert iio.imread(out / "turntable.gif", index=None).shape[0] == 3  # resumed frames included
    s = run_render(cfg)
    assert (s["rendered"], s["skipped"]) == (0, 3)
    # a different resolution (other cameras) or other passes is not "done": render again
    s = run_render(job(red_cube, out, views=3, res=20, passes="mask,uv", animation="gif"))
    assert (s["rendered"], s["skipped"]) == (3, 0)
    assert read_exr(out / "views" / "view_000.exr")["mask"].shape == (20, 20)
    s = run_render(job(red_cube, out, views=3, res=20, passes="mask", animation="gif"))
    assert (s["rendered"], s["skipped"]) == (3, 0)
    s = run_render(job(red_cube, out, views=3, res=20, passes="mask", animation="gif", elevation=20.0))
    assert (s["rendered"], s["skipped"]) == (3, 0)  # same size, other cameras
    assert not list(out.rglob("*.tmp*"))


def test_resume_with_alpha_only(red_cube, tmp_path):
    cfg = job(red_cube, tmp_path / "o", views=2, res=24, spp=1, passes="alpha", animation="gif")
    assert run_render(cfg)["rendered"] == 2
    s = run_render(cfg)
    assert (s["rendered"], s["skipped"]) == (0, 2)
    assert set(read_exr(tmp_path / "o" / "views" / "view_000.exr")) == {"A"}
    assert (tmp_path / "o" / "turntable.gif").is_file()


def test_no_resume_renders_everything(red_cube, tmp_path):
    cfg = job(red_cube, tmp_path / "o", views=2, res=16, passes="mask")
    cfg.mesh, cfg.out = Path(cfg.mesh), tmp_path / "o"  # library callers may pass paths
    run_render(cfg)
    cfg.resume = False
    assert run_render(cfg)["rendered"] == 2


def test_same_seed_same_pixels(red_cube, tmp_path):
    a = run_render(job(red_cube, tmp_path / "a", views=2, spp=2, preset="studio", seed=3))
    b = run_render(job(red_cube, tmp_path / "b", views=2, spp=2, preset="studio", seed=3))
    assert a["rendered"] == b["rendered"] == 2
    for i in range(2):
        ea = read_exr(tmp_path / "a" / "views" / f"view_{i:03d}.exr")
        eb = read_exr(tmp_path / "b" / "views" / f"view_{i:03d}.exr")
        assert np.array_equal(exr_rgb(ea), exr_rgb(eb))
        assert np.array_equal(ea["A"], eb["A"])


# ---------------------------------------------------------------------------------------------
# Rigs


def _yaws(out: Path, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    cams = json.loads((out / "cameras.json").read_text())
    c = np.array([cam["center"] for cam in cams]) - np.asarray(target)
    return np.arctan2(c[:, 0], c[:, 2])


def test_frontal_rig_yaw_range_and_seed(red_cube, tmp_path):
    run_render(job(red_cube, tmp_path / "a", rig="frontal", views=4, res=16, passes="mask", seed=1))
    run_render(job(red_cube, tmp_path / "b", rig="frontal", views=4, res=16, passes="mask", seed=1))
    run_render(job(red_cube, tmp_path / "c", rig="frontal", views=4, res=16, passes="mask", seed=2))
    ya, yb, yc = _yaws(tmp_path / "a"), _yaws(tmp_path / "b"), _yaws(tmp_path / "c")
    assert len(ya) == 4
    assert (np.abs(ya) <= math.pi / 2 + 1e-9).all() and (np.abs(yc) <= math.pi / 2 + 1e-9).all()
    assert np.ptp(ya) > 0.05  # not all the same view
    assert np.allclose(ya, yb) and not np.allclose(ya, yc)
    for i in range(4):  # every frontal view sees the cube
        assert (read_exr(tmp_path / "a" / "views" / f"view_{i:03d}.exr")["mask"] > 0).any()


def test_orbit_rig_yaws_are_evenly_spaced(red_cube, tmp_path):
    run_render(job(red_cube, tmp_path / "o", rig="orbit", views=4, res=16, passes="mask"))
    y = _yaws(tmp_path / "o")
    assert np.allclose(np.mod(y, 2 * math.pi), [0, math.pi / 2, math.pi, 3 * math.pi / 2], atol=1e-6)


def test_camera_rig_single_camera(red_cube, tmp_path):
    cam = orbit_rig(3, 64, 48, RigConfig(subject_height=1.2, fov_x_deg=50.0))[1]
    (tmp_path / "cam.json").write_text(json.dumps(cam.to_dict()))
    s = run_render(job(red_cube, tmp_path / "o", rig="camera", camera=str(tmp_path / "cam.json"), res=32,
                       passes="mask,depth", views=7))
    assert s["views"] == 1  # --views is ignored: the file has one camera
    out = tmp_path / "o"
    written = Camera.load(out / "cameras" / "orbit_001.json")  # the camera's own name is kept
    assert (written.width, written.height) == (32, 24)  # res is the width; the aspect is kept
    assert np.allclose(written.R, cam.R) and np.allclose(written.t, cam.t)
    assert np.isclose(written.fov_x_deg, cam.fov_x_deg)
    e = read_exr(out / "views" / "orbit_001.exr")
    assert e["mask"].shape == (24, 32)
    px, _ = written.project(cube_corners())
    ys, xs = np.nonzero(e["mask"] > 0.5)
    assert abs(xs.min() - px[:, 0].min()) <= 1.0 and abs(ys.max() - px[:, 1].max()) <= 1.0


def test_camera_rig_odd_aspect_and_mixed_aspects(red_cube, tmp_path):
    odd = orbit_rig(1, 640, 481, RigConfig(subject_height=1.2))[0]  # 32 px wide: 24.05 px high
    (tmp_path / "odd.json").write_text(json.dumps(odd.to_dict()))
    run_render(job(red_cube, tmp_path / "o", rig="camera", camera=str(tmp_path / "odd.json"), passes="mask"))
    assert read_exr(tmp_path / "o" / "views" / "orbit_000.exr")["mask"].shape == (24, 32)
    mixed = [odd.to_dict(), orbit_rig(1, 32, 32, RigConfig(subject_height=1.2))[0].to_dict()]
    mixed[1]["name"] = "square"
    (tmp_path / "mixed.json").write_text(json.dumps(mixed))
    with pytest.raises(InputError, match="aspect ratio"):
        run_render(job(red_cube, tmp_path / "o2", rig="camera", camera=str(tmp_path / "mixed.json")))
    assert not (tmp_path / "o2").exists()


def test_camera_rig_list_of_cameras(red_cube, tmp_path):
    cams = orbit_rig(2, 32, 32, RigConfig(subject_height=1.2))
    (tmp_path / "cams.json").write_text(json.dumps([c.to_dict() for c in cams]))
    s = run_render(job(red_cube, tmp_path / "o", rig="camera", camera=str(tmp_path / "cams.json"), passes="mask"))
    assert (s["views"], s["rendered"]) == (2, 2)
    for c in cams:
        assert (tmp_path / "o" / "views" / f"{c.name}.exr").is_file()
        assert np.allclose(Camera.load(tmp_path / "o" / "cameras" / f"{c.name}.json").R, c.R)


def test_camera_rig_unsafe_or_duplicate_names_are_replaced(red_cube, tmp_path):
    cams = orbit_rig(2, 32, 32, RigConfig(subject_height=1.2))
    ds = [c.to_dict() for c in cams]
    ds[0]["name"], ds[1]["name"] = "../evil", "../evil"
    (tmp_path / "cams.json").write_text(json.dumps(ds))
    run_render(job(red_cube, tmp_path / "o", rig="camera", camera=str(tmp_path / "cams.json"), passes="mask"))
    assert sorted(p.name for p in (tmp_path / "o" / "views").glob("*.exr")) == ["view_000.exr", "view_001.exr"]
    assert not (tmp_path / "evil.exr").exists()


@pytest.mark.parametrize(
    "content, message",
    [
        ("[]", "empty"),
        ("{\"K\": 1}", "not a camera JSON"),
        ("[1, 2]", "not a JSON object"),
        ("{oops", "not a readable camera JSON"),
    ],
)
def test_camera_rig_bad_files(red_cube, tmp_path, content, message):
    (tmp_path / "cam.json").write_text(content)
    out = tmp_path / "o"
    with pytest.raises(InputError, match=message):
        run_render(job(red_cube, out, rig="camera", camera=str(tmp_path / "cam.json")))
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# Animations


def test_mp4_needs_imageio_ffmpeg(red_cube, tmp_path):
    out = tmp_path / "o"
    cfg = job(red_cube, out, views=2, res=16, passes="mask", animation="mp4")
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        with pytest.raises(MissingDependencyError, match=r"pip install 'diffav\[video\]'"):
            run_render(cfg)
        assert not out.exists(), "the missing dependency must be reported before anything is rendered"
    else:
        s = run_render(cfg)
        assert Path(s["outputs"]["animation"]).suffix == ".mp4"
        assert (out / "turntable.mp4").stat().st_size > 0


def test_write_animation_rejects_unknown_suffix(tmp_path):
    from diffav.render.outputs import write_animation

    frames = [np.zeros((8, 8, 3), np.uint8)] * 2
    with pytest.raises(ValueError):
        write_animation(tmp_path / "a.webm", frames)
    write_animation(tmp_path / "a.gif", [np.zeros((8, 8), np.uint8), np.full((8, 8, 1), 255, np.uint8)])
    assert (tmp_path / "a.gif").is_file()


# ---------------------------------------------------------------------------------------------
# The default body (loaded once per process)


def test_default_body_parts_and_segmentation(tmp_path):
    from diffav.core.labels import GARMENT_LABELS

    out = tmp_path / "body"
    s = run_render(RenderJobConfig(mesh=None, out=str(out), views=2, res=48, spp=4,
                                   passes="rgb,part,segmentation", animation="none", progress=False))
    assert s["rendered"] == 2 and "anny" in s["subject"]
    e = read_exr(out / "views" / "view_000.exr")
    assert {"R", "G", "B", "A", "part", "segmentation"} <= set(e)
    fg = e["A"] > 0.5
    parts = set(np.unique(e["part"]).tolist()) - {0.0}
    assert len(parts) >= 6, parts
    labels = set(np.unique(e["segmentation"][fg]).astype(int).tolist())
    for name in ("skin", "upper", "lower"):
        assert GARMENT_LABELS.index(name) in labels, (name, labels)
    assert (e["part"][e["A"] == 0] == 0).all()


def test_contact_sheet_label_outline_follows_its_text():
    """The dark outline hugs the light label: it ends within 2 px of where the text ends (a
    thick copy of the text used to drift a glyph past it on long labels)."""
    from diffav.render.outputs import contact_sheet

    grey = np.full((100, 300, 3), 128, np.uint8)
    sheet = contact_sheet([grey], columns=1, labels=["error, SSIM 0.826 and then some more"], tile=100)
    band = sheet[:24].astype(int).mean(-1)
    light = np.nonzero((band > 200).any(0))[0]
    dark = np.nonzero((band < 60).any(0))[0]
    assert len(light) and len(dark)
    assert dark.max() <= light.max() + 2 and dark.min() >= light.min() - 2, (light.max(), dark.max())
