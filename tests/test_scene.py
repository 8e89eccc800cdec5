"""Scene construction: determinism across loads, lights that follow the camera, presets."""

import numpy as np
import pytest
import trimesh

from diffav.core.mesh import RenderMesh
from diffav.errors import InputError
from diffav.render.camera import RigConfig, orbit_rig
from diffav.render.scene import RenderScene, RenderSettings, auto_sampler, load_preset


def _sphere():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    return RenderMesh(s.vertices, s.faces, albedo=(0.7, 0.7, 0.7), name="sphere")


def test_same_seed_same_image_across_scene_loads(backend):
    """Mitsuba orders separate emitter shapes differently between loads; diffav's single light
    mesh keeps the noise identical. Ten fresh loads must give bit-identical images."""
    from diffav.render.passes import render_rgb

    cam = orbit_rig(3, 40, 40, RigConfig(subject_height=1.0))[1]
    imgs = [render_rgb(RenderScene([_sphere()], cam, load_preset("studio"), RenderSettings(spp=4)), seed=7).rgb for _ in range(10)]
    assert all(np.array_equal(imgs[0], im) for im in imgs[1:])
    other = render_rgb(RenderScene([_sphere()], cam, load_preset("studio"), RenderSettings(spp=4)), seed=8).rgb
    assert not np.array_equal(imgs[0], other)


def test_studio_lights_follow_the_camera(backend):
    """A sphere looks the same from every yaw when the light rig moves with the camera."""
    from diffav.render.passes import render_rgb

    cams = orbit_rig(4, 48, 48, RigConfig(subject_height=1.0))
    rs = RenderScene([_sphere()], cams[0], load_preset("studio"), RenderSettings(spp=64))
    imgs = []
    for c in cams:
        rs.set_camera(c)
        imgs.append(render_rgb(rs, seed=1).rgb)
    for im in imgs[1:]:
        assert np.abs(im - imgs[0]).mean() < 0.01
    # The key light is on the camera's left (image left, OpenCV x < 0): that side is brighter.
    left, right = imgs[0][:, :24].mean(), imgs[0][:, 24:].mean()
    assert left > right


def test_presets_load_and_bad_preset_names_file(tmp_path):
    for name in ("studio", "plain", "image_bg"):
        p = load_preset(name)
        assert p.name == name
    with pytest.raises(InputError, match="nope"):
        load_preset("nope")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(InputError, match="bad.json"):
        load_preset(bad)


@pytest.mark.parametrize("spp,sampler", [(16, "multijitter"), (64, "multijitter"), (32, "independent"), (1, "multijitter")])
def test_auto_sampler_renders_exactly_spp(spp, sampler):
    assert auto_sampler(spp) == sampler


def test_rebuild_on_fov_change(backend):
    from diffav.render.camera import Camera, intrinsics, look_at
    from diffav.render.passes import render_surface

    R, t = look_at([0, 0, 3], [0, 0, 0])
    narrow = Camera(intrinsics(32, 32, 20), R, t, 32, 32)
    wide = Camera(intrinsics(32, 32, 60), R, t, 32, 32)
    rs = RenderScene([_sphere()], narrow, load_preset("plain"))
    a = render_surface(rs).mask.mean()
    rs.set_camera(wide)
    b = render_surface(rs).mask.mean()
    assert a > 2 * b > 0


@pytest.mark.parametrize("n", [0, 1, 7, 5000])
def test_unique_pairs_is_numpys_row_unique(n):
    # The packed 1-D unique behind split_uv_seams, edge_pairs and vertex_uv_pairs: the same rows,
    # in the same order, with the same inverse as numpy's row-wise unique.
    from diffav.core.geometry import unique_pairs

    rng = np.random.default_rng(n)
    a, b = rng.integers(0, 40, n), rng.integers(0, 9, n)
    rows, inverse = np.unique(np.stack([a, b], 1), axis=0, return_inverse=True)
    got_rows, got_inverse = unique_pairs(a, b, return_inverse=True)
    assert np.array_equal(got_rows, rows.reshape(-1, 2)) and np.array_equal(got_inverse, inverse.ravel())
    assert np.array_equal(unique_pairs(a, b), rows.reshape(-1, 2))
    assert np.array_equal(got_rows[got_inverse], np.stack([a, b], 1).reshape(-1, 2))
