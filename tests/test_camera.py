import json
import math

import numpy as np
import pytest
import trimesh

from diffav.core.mesh import RenderMesh
from diffav.errors import InputError
from diffav.render.camera import (
    Camera,
    frontal_rig,
    intrinsics,
    look_at,
    make_rig,
    orbit_rig,
    turntable_rig,
)

# Float comparisons: make test runs these again under torch's scalar kernels (ATEN_CPU_CAPABILITY=default).
pytestmark = pytest.mark.float_sensitive


def _marker(centre, radius=0.05):
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return RenderMesh(np.asarray(s.vertices) + np.asarray(centre), np.asarray(s.faces), name="marker")


@pytest.mark.parametrize("offset", [(0.0, 0.0), (9.0, -6.0)])
def test_marker_lands_where_json_projects_it(backend, tmp_path, offset):
    """A 3D marker, projected with the saved JSON matrices, lands on the pixel where it renders."""
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, ScenePreset

    W, H = 192, 144
    R, t = look_at([0.4, 0.3, 2.5], [0.0, 0.0, 0.0])
    K = intrinsics(W, H, 45.0)
    K[0, 2] += offset[0]
    K[1, 2] += offset[1]
    cam = Camera(K, R, t, W, H, "c")
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(cam.to_dict()))
    saved = Camera.load(path)
    rng = np.random.default_rng(1)
    for centre in rng.uniform(-0.35, 0.35, (4, 3)):
        rs = RenderScene([_marker(centre)], cam, ScenePreset(lights=[], ambient=1.0))
        mask = render_surface(rs).mask
        ys, xs = np.nonzero(mask)
        assert len(xs) > 5
        proj = saved.project(centre[None])[0][0]
        assert abs(xs.mean() - proj[0]) < 0.5 and abs(ys.mean() - proj[1]) < 0.5, (xs.mean(), ys.mean(), proj)


def test_cropped_camera_renders_the_same_pixels(backend):
    """A crop renders pixel for pixel the window of the full view (projection and surface pass)."""
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, ScenePreset

    R, t = look_at([0.4, 0.3, 2.5], [0.0, 0.0, 0.0])
    cam = Camera(intrinsics(96, 80, 45.0), R, t, 96, 80, "c")
    crop = cam.cropped(17, 9, 50, 44)
    p = np.array([[0.1, -0.05, 0.2]])
    np.testing.assert_allclose(crop.project(p)[0], cam.project(p)[0] - [17, 9], atol=1e-9)
    mesh = _marker([0.05, 0.02, 0.0], radius=0.25)
    full = render_surface(RenderScene([mesh], cam, ScenePreset(lights=[], ambient=1.0)))
    part = render_surface(RenderScene([mesh], crop, ScenePreset(lights=[], ambient=1.0)))
    window = full.mask[9:53, 17:67]
    assert window.sum() > 100 and window.sum() < window.size
    assert (part.mask == window).mean() > 0.995
    np.testing.assert_allclose(part.depth[part.mask & window], full.depth[9:53, 17:67][part.mask & window], atol=1e-4)


def test_depth_pass_matches_projection_depth(backend):
    from diffav.render.passes import render_surface
    from diffav.render.scene import RenderScene, ScenePreset

    R, t = look_at([0.0, 0.0, 2.0], [0.0, 0.0, 0.0])
    cam = Camera(intrinsics(64, 64, 30), R, t, 64, 64)
    quad = trimesh.creation.box(extents=(1.0, 1.0, 0.01))
    rs = RenderScene([RenderMesh(quad.vertices, quad.faces, name="box")], cam, ScenePreset(lights=[], ambient=1.0))
    s = render_surface(rs)
    assert s.mask[32, 32]
    assert s.depth[32, 32] == pytest.approx(2.0 - 0.005, abs=1e-4)
    np.testing.assert_allclose(s.normal[32, 32], [0, 0, 1], atol=1e-4)


def test_look_at_is_opencv():
    R, t = look_at([0, 0, 3], [0, 0, 0])
    np.testing.assert_allclose(R, np.diag([1.0, -1.0, -1.0]), atol=1e-12)  # x right, y down, z forward
    cam = Camera(intrinsics(100, 80, 60), R, t, 100, 80)
    (px, py), z = (lambda p: (p[0][0], p[1][0]))(cam.project(np.array([[0.0, 0.0, 0.0]])))
    assert (px, py) == pytest.approx((49.5, 39.5)) and z == pytest.approx(3.0)
    (px2, py2) = cam.project(np.array([[0.1, 0.1, 0.0]]))[0][0]
    assert px2 > px and py2 < py  # +X is right, +Y (up) is towards row 0


def test_rigs():
    cams = orbit_rig(8, 64, 64)
    yaws = [math.atan2(c.center[0], c.center[2]) for c in cams]
    assert yaws[0] == pytest.approx(0.0) and len({round(y, 6) for y in yaws}) == 8
    fr = frontal_rig(10, 64, 64, seed=3)
    assert all(abs(math.atan2(c.center[0], c.center[2])) <= math.pi / 2 + 1e-9 for c in fr)
    assert [c.t.tolist() for c in fr] == [c.t.tolist() for c in frontal_rig(10, 64, 64, seed=3)]
    assert [c.t.tolist() for c in fr] != [c.t.tolist() for c in frontal_rig(10, 64, 64, seed=4)]
    assert len(turntable_rig(36, 32, 32)) == 36
    with pytest.raises(InputError):
        make_rig("spiral", 3, 32, 32)
    with pytest.raises(InputError):
        orbit_rig(0, 32, 32)


def test_json_round_trip_and_resize(tmp_path):
    R, t = look_at([1, 1, 2], [0, 0, 0])
    cam = Camera(intrinsics(64, 48, 50), R, t, 64, 48, "x")
    again = Camera.from_dict(json.loads(json.dumps(cam.to_dict())))
    np.testing.assert_allclose(again.K, cam.K)
    np.testing.assert_allclose(again.R, cam.R)
    big = cam.resized(128, 96)
    p = np.array([[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(big.project(p)[0], (cam.project(p)[0] + 0.5) * 2 - 0.5, atol=1e-9)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="bad.json"):
        Camera.load(bad)
