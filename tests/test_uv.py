"""Tests of diffav.uv on meshes built here: a lat-long sphere with a UV seam, and a flat grid cut
into two UV islands (one rotated by 180 degrees)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from diffav.uv import (
    DisplacementCodec,
    colorize_labels,
    decode_displacement,
    dilate_map,
    dilate_raster,
    encode_displacement,
    interpolate_vertex_values,
    label_colors,
    part_map,
    rasterize_uv,
    sample_at_vertices,
    sample_uv_map,
    splat_points,
    tangent_frames,
    texel_centers,
    vertex_normals,
)

# Float comparisons: make test runs these again under torch's scalar kernels (ATEN_CPU_CAPABILITY=default).
pytestmark = pytest.mark.float_sensitive

# ------------------------------------------------------------------------------------ meshes


def uv_sphere(n_lat: int = 24, n_lon: int = 48, margin: float = 0.02):
    """Unit sphere: 2 poles + (n_lat - 1) rings of n_lon vertices, outward-facing faces.

    UV is lat-long inside [margin, 1 - margin]: the seam column is duplicated in uv and each pole
    has one uv copy per adjacent face, so U > V.
    """
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.arange(n_lon) * 2 * np.pi / n_lon
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), ct * np.ones_like(phi), st * np.sin(phi)], -1)
    verts = np.concatenate([[[0.0, 1.0, 0.0]], ring.reshape(-1, 3), [[0.0, -1.0, 0.0]]])
    south = verts.shape[0] - 1
    scale = 1 - 2 * margin
    uv, uv_id = [], {}

    def vid(r, k):
        return 1 + (r - 1) * n_lon + k % n_lon

    def uid(r, k):  # k may be fractional (pole copies) and runs to n_lon (the seam copy)
        if (r, k) not in uv_id:
            uv_id[r, k] = len(uv)
            uv.append((margin + scale * (1 - k / n_lon), margin + scale * (1 - r / n_lat)))
        return uv_id[r, k]

    faces, uv_faces = [], []
    last = n_lat - 1
    for k in range(n_lon):
        faces.append((0, vid(1, k + 1), vid(1, k)))
        uv_faces.append((uid(0, k + 0.5), uid(1, k + 1), uid(1, k)))
        faces.append((south, vid(last, k), vid(last, k + 1)))
        uv_faces.append((uid(n_lat, k + 0.5), uid(last, k), uid(last, k + 1)))
        for r in range(1, last):
            a, b, c, d = vid(r, k), vid(r, k + 1), vid(r + 1, k), vid(r + 1, k + 1)
            ua, ub, uc, ud = uid(r, k), uid(r, k + 1), uid(r + 1, k), uid(r + 1, k + 1)
            faces += [(a, b, d), (a, d, c)]
            uv_faces += [(ua, ub, ud), (ua, ud, uc)]
    return verts, np.array(faces), np.array(uv), np.array(uv_faces)


def split_grid(n: int = 8):
    """Flat (n+1)^2 grid in z = 0, faces facing +z; its left half and right half are two UV
    islands, the right one rotated by 180 degrees, so the middle column has two uv copies."""
    xs = np.linspace(0, 1, n + 1)
    gx, gy = np.meshgrid(xs, xs)
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    half = n // 2
    uv, uv_id = [], {}

    def uid(i, j, island):
        if (i, j, island) not in uv_id:
            uv_id[i, j, island] = len(uv)
            x, y = xs[j], xs[i]
            if island == 0:
                uv.append((0.05 + 0.8 * x, 0.1 + 0.8 * y))
            else:  # rotated 180 degrees and moved right
                uv.append((0.95 - 0.8 * (x - 0.5), 0.9 - 0.8 * y))
        return uv_id[i, j, island]

    faces, uv_faces = [], []
    for i in range(n):
        for j in range(n):
            isl = int(j >= half)
            corners = [(i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)]
            a, b, c, d = (r * (n + 1) + q for r, q in corners)
            ua, ub, uc, ud = (uid(r, q, isl) for r, q in corners)
            faces += [(a, b, d), (a, d, c)]
            uv_faces += [(ua, ub, ud), (ua, ud, uc)]
    return verts, np.array(faces), np.array(uv), np.array(uv_faces)


def uv_area(uv, uv_faces):
    tri = uv[uv_faces]
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum()


def smooth_field(points, seed=0, amplitude=1.0):
    """(V, 3) smooth random vector field of 3-D points: low-frequency sinusoids."""
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(3, 3)) * 1.5
    return amplitude * np.sin(points @ k + rng.uniform(0, 2 * np.pi, size=3))


def random_rotation(seed=0):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture(scope="module")
def sphere():
    return uv_sphere()


@pytest.fixture(scope="module")
def grid():
    return split_grid()


# ------------------------------------------------------------------------------------ raster


@pytest.mark.parametrize("mesh", ["sphere", "grid"])
def test_raster_covers_uv_triangles(mesh, request):
    verts, faces, uv, uv_faces = request.getfixturevalue(mesh)
    assert uv.shape[0] > verts.shape[0]  # seams
    r = rasterize_uv(uv, uv_faces, (256, 192), cache=False)
    assert r.face_index.shape == (256, 192) and r.barycentric.shape == (256, 192, 3)
    assert r.face_index.dtype == np.int64 and r.barycentric.dtype == np.float32
    assert np.array_equal(r.mask, r.face_index >= 0)
    assert abs(r.coverage - uv_area(uv, uv_faces)) < 0.01
    b = r.barycentric[r.mask]
    assert np.allclose(b.sum(1), 1, atol=1e-5) and b.min() >= 0
    assert np.all(r.barycentric[~r.mask] == 0)
    rec = (b[:, :, None] * uv[uv_faces[r.face_index[r.mask]]]).sum(1)
    err_texels = np.abs(rec - texel_centers((256, 192))[r.mask]) * [192, 256]
    assert err_texels.max() < 0.01


def test_raster_matches_brute_force():
    rng = np.random.default_rng(3)
    uv = rng.uniform(0, 1, size=(12, 2))
    uv_faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]])
    r = rasterize_uv(uv, uv_faces, (20, 24), cache=False)
    c = texel_centers((20, 24)).reshape(-1, 2)
    inside_any = np.zeros(len(c), bool)
    for f, (a, b, cc) in enumerate(uv[uv_faces]):
        m = np.array([[b[0] - a[0], cc[0] - a[0]], [b[1] - a[1], cc[1] - a[1]]])
        st = np.linalg.solve(m, (c - a).T).T
        inside = (st >= -1e-9).all(1) & (st.sum(1) <= 1 + 1e-9)
        inside_any |= inside
        hit = r.face_index.ravel() == f
        assert inside[hit].all(), "texel assigned to a face that doesn't contain its centre"
    assert np.array_equal(inside_any, r.mask.ravel())


def test_raster_cache_is_shared_and_read_only(sphere):
    _, _, uv, uv_faces = sphere
    a = rasterize_uv(uv, uv_faces, 64)
    b = rasterize_uv(uv.copy(), uv_faces.copy(), (64, 64))
    assert a is b
    with pytest.raises(ValueError):
        a.face_index[0, 0] = 3
    assert rasterize_uv(uv, uv_faces, 64, cache=False) is not a


def test_dilate_raster_extends_islands(grid):
    _, _, uv, uv_faces = grid
    r = rasterize_uv(uv, uv_faces, 128, cache=False)
    d = dilate_raster(r, uv, uv_faces, pixels=3)
    assert d.mask.sum() > r.mask.sum()
    assert np.array_equal(d.face_index[r.mask], r.face_index[r.mask])
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(~r.mask)
    assert dist[d.mask].max() <= 3
    assert (dist <= 3).sum() == d.mask.sum()
    b = d.barycentric[d.mask]
    assert np.allclose(b.sum(1), 1, atol=1e-5) and b.min() >= 0


def test_dilate_map_fills_gutter_only():
    mask = np.zeros((10, 12), bool)
    mask[3:6, 4:8] = True
    img = np.zeros((10, 12, 2))
    img[mask] = np.arange(24).reshape(12, 2) + 1.0
    out = dilate_map(img, mask, pixels=2)
    assert np.array_equal(out[mask], img[mask])
    assert out[3, 2, 0] == img[3, 4, 0] and out[4, 9, 1] == img[4, 7, 1]
    assert np.all(out[0] == 0) and np.all(out[:, 11] == 0)  # beyond 2 px
    full = dilate_map(torch.tensor(img).permute(2, 0, 1), mask, pixels=None)
    assert full.shape == (2, 10, 12) and torch.all(full != 0)
    t = torch.tensor(img[..., 0], requires_grad=True)
    dilate_map(t, mask, 2).sum().backward()
    filled = (dilate_map(mask.astype(float), mask, 2) > 0) & ~mask
    assert t.grad[torch.tensor(filled)].abs().sum() == 0  # overwritten gutter texels
    assert t.grad[torch.tensor(mask)].sum() == mask.sum() + filled.sum()
    assert t.grad.sum() == mask.size


# ------------------------------------------------------------------------------- sampling


def test_sample_uv_map_conventions():
    h, w = 4, 6
    img = np.zeros((h, w, 2), np.float32)
    img[0, :, 0] = 1.0  # top row, v = 1
    img[:, w - 1, 1] = 2.0  # right column, u = 1
    centres = texel_centers((h, w)).reshape(-1, 2)
    out = sample_uv_map(img, centres)
    assert isinstance(out, np.ndarray) and out.shape == (h * w, 2)
    np.testing.assert_allclose(out, img.reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(sample_uv_map(img, centres, mode="nearest"), img.reshape(-1, 2))
    np.testing.assert_allclose(sample_uv_map(img, [[0.5, 1.0]]), [[1.0, 0.0]], atol=1e-6)

    chw = torch.tensor(img).permute(2, 0, 1)
    assert sample_uv_map(chw, torch.tensor(centres)).shape == (h * w, 2)
    assert sample_uv_map(chw, torch.rand(3, 5, 2)).shape == (3, 5, 2)
    assert sample_uv_map(chw[None].expand(4, -1, -1, -1), torch.rand(5, 2)).shape == (4, 5, 2)
    assert sample_uv_map(chw[0], torch.rand(5, 2)).shape == (5,)


def test_sample_uv_map_gradcheck():
    torch.manual_seed(0)
    m = torch.randn(2, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    uv = (0.1 + 0.8 * torch.rand(2, 7, 2, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: sample_uv_map(a, b), (m, uv))


def test_interpolate_per_uv_vertex_is_exact(sphere):
    _, _, uv, uv_faces = sphere
    r = rasterize_uv(uv, uv_faces, 128)
    out = interpolate_vertex_values(r, uv_faces, uv.astype(np.float32))
    assert out.shape == (128, 128, 2) and np.all(out[~r.mask] == 0)
    np.testing.assert_allclose(out[r.mask], texel_centers(128)[r.mask], atol=1e-5)


def test_interpolate_then_sample_at_vertices_round_trip(sphere, grid):
    for verts, faces, uv, uv_faces in (sphere, grid):
        vals = smooth_field(verts)
        r = rasterize_uv(uv, uv_faces, 256)
        img = dilate_map(interpolate_vertex_values(r, faces, vals), r.mask, 2)
        back = sample_at_vertices(img, uv, uv_faces, faces, len(verts))
        assert isinstance(back, np.ndarray) and back.shape == vals.shape
        assert np.linalg.norm(back - vals) / np.linalg.norm(vals) < 0.01
        # Torch path: channels-first map, and gradients reach the vertex values.
        v = torch.tensor(vals, requires_grad=True)
        img_t = dilate_map(interpolate_vertex_values(r, faces, v).permute(2, 0, 1), r.mask, 2)
        back_t = sample_at_vertices(img_t, uv, uv_faces, faces, len(verts))
        np.testing.assert_allclose(back_t.detach().numpy(), back, atol=1e-5)
        back_t.square().sum().backward()
        assert v.grad is not None and v.grad.abs().sum() > 0


def test_splat_then_sample_smooth_field(grid):
    verts, faces, uv, uv_faces = grid
    rng = np.random.default_rng(1)
    n = 100_000
    fi = rng.integers(0, len(faces), n)
    bary = rng.dirichlet(np.ones(3), n)
    pts_uv = (bary[:, :, None] * uv[uv_faces[fi]]).sum(1)
    vals = np.stack([np.sin(3 * pts_uv[:, 0]) * np.cos(2 * pts_uv[:, 1]), pts_uv.sum(1)], 1)
    fi_with_miss = fi.copy()
    fi_with_miss[:10] = -1  # misses are skipped
    for mode in ("bilinear", "nearest"):
        splat = splat_points(fi_with_miss, bary, vals, uv, uv_faces, 64, mode=mode)
        img, weight = splat  # unpacks as a pair
        assert img.shape == (64, 64, 2) and weight.shape == (64, 64)
        assert np.isclose(weight.sum(), n - 10)
        filled = dilate_map(img, weight > 0, pixels=None)
        got = sample_uv_map(filled, pts_uv[10:2000])
        tol = 0.02 if mode == "bilinear" else 0.05
        assert np.abs(got - vals[10:2000]).max() < tol, mode
    v = torch.tensor(vals, requires_grad=True)
    splat_points(fi, bary, v, uv, uv_faces, 32).map.sum().backward()
    assert v.grad.abs().sum() > 0


# --------------------------------------------------------------------------- frames, codec


def test_vertex_normals_and_frames(sphere, grid):
    verts, faces, uv, uv_faces = sphere
    n = vertex_normals(torch.tensor(verts), faces)
    assert (n.numpy() * verts).sum(1).min() > 0.999  # about radial on a unit sphere
    np.testing.assert_allclose(n.norm(dim=1).numpy(), 1, atol=1e-12)
    batched = vertex_normals(torch.tensor(np.stack([verts, 2 * verts])), faces)
    assert batched.shape == (2, len(verts), 3)
    np.testing.assert_allclose(batched[1].numpy(), n.numpy(), atol=1e-12)
    for verts, faces, uv, uv_faces in (sphere, grid):
        fr = tangent_frames(verts, faces, uv, uv_faces)
        assert fr.shape == (len(verts), 3, 3)
        eye = np.broadcast_to(np.eye(3), fr.shape)
        np.testing.assert_allclose(fr @ fr.transpose(0, 2, 1), eye, atol=1e-9)
        assert np.allclose(np.linalg.det(fr), 1)
        np.testing.assert_allclose(fr[:, 2], vertex_normals(verts, faces), atol=1e-9)
    # Grid: +u is +x on the left island and -x on the rotated right one.
    verts, faces, uv, uv_faces = grid
    fr = tangent_frames(verts, faces, uv, uv_faces)
    left, right = verts[:, 0] < 0.49, verts[:, 0] > 0.51
    np.testing.assert_allclose(fr[left, 0], np.tile([1.0, 0, 0], (left.sum(), 1)), atol=1e-9)
    np.testing.assert_allclose(fr[right, 0], np.tile([-1.0, 0, 0], (right.sum(), 1)), atol=1e-9)
    np.testing.assert_allclose(fr[:, 2], np.tile([0, 0, 1.0], (len(verts), 1)), atol=1e-9)


def test_displacement_round_trip(sphere):
    verts, faces, uv, uv_faces = sphere
    offsets = smooth_field(verts, seed=2, amplitude=0.05)
    codec = DisplacementCodec(faces, uv, uv_faces, 256)
    disp = codec.encode(torch.tensor(offsets), torch.tensor(verts))
    assert disp.shape == (256, 256, 3)
    back = codec.decode(disp, torch.tensor(verts))
    rel = (back - torch.tensor(offsets)).norm() / torch.tensor(offsets).norm()
    assert rel < 0.02, float(rel)
    # Numpy in, numpy out, same numbers; batched shapes.
    disp_np = encode_displacement(offsets, verts, faces, uv, uv_faces, codec.raster)
    np.testing.assert_allclose(disp_np, disp.numpy(), atol=1e-12)
    back_np = decode_displacement(disp_np, verts, faces, uv, uv_faces)
    np.testing.assert_allclose(back_np, back.numpy(), atol=1e-12)
    pair = torch.tensor(np.stack([offsets, -offsets]))
    two = codec.encode(pair, torch.tensor(np.stack([verts, verts])))
    assert two.shape == (2, 256, 256, 3)
    back_two = codec.decode(two, torch.tensor(verts))
    np.testing.assert_allclose(back_two[1].numpy(), -back.numpy(), atol=1e-12)


def test_displacement_follows_target_frames(sphere):
    verts, faces, uv, uv_faces = sphere
    offsets = torch.tensor(smooth_field(verts, seed=4, amplitude=0.03))
    v = torch.tensor(verts)
    q = torch.tensor(random_rotation(5))
    codec = DisplacementCodec(faces, uv, uv_faces, 128)
    disp = codec.encode(offsets, v)
    moved = v @ q.T + torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    want = codec.decode(disp, v) @ q.T
    np.testing.assert_allclose(codec.decode(disp, moved).numpy(), want.numpy(), atol=1e-10)
    # The map of a rotated body with rotated offsets is the same map.
    np.testing.assert_allclose(codec.encode(offsets @ q.T, moved).numpy(), disp.numpy(), atol=1e-10)
    # Normal offsets stay normal offsets on a stretched body.
    normal_out = 0.01 * vertex_normals(v, faces)
    stretched = v * torch.tensor([1.0, 1.5, 0.7], dtype=torch.float64)
    got = codec.decode(codec.encode(normal_out, v), stretched)
    want = 0.01 * vertex_normals(stretched, faces)
    assert ((got - want).norm() / want.norm()) < 0.03


def test_displacement_codec_is_differentiable(grid):
    verts, faces, uv, uv_faces = grid
    codec = DisplacementCodec(faces, uv, uv_faces, 32)
    v = torch.tensor(verts, requires_grad=True)
    o = torch.tensor(smooth_field(verts, amplitude=0.01), requires_grad=True)
    codec.decode(codec.encode(o, v), v).square().sum().backward()
    assert o.grad.abs().sum() > 0 and torch.isfinite(v.grad).all()


# ---------------------------------------------------------------------------------- parts


def test_part_map_and_colors(sphere):
    verts, faces, uv, uv_faces = sphere
    labels = np.where(verts[faces].mean(1)[:, 1] > 0, 1, 2)
    r = rasterize_uv(uv, uv_faces, 64)
    pm = part_map(r, labels)
    assert pm.dtype == np.int64 and pm.shape == (64, 64)
    assert np.all(pm[~r.mask] == 0) and set(np.unique(pm[r.mask])) == {1, 2}
    assert np.all(pm[:30][r.mask[:30]] == 1)  # top rows are the northern hemisphere (v up)
    assert torch.equal(part_map(r, torch.tensor(labels)), torch.from_numpy(pm))
    pal = label_colors(40)
    assert pal.shape == (40, 3) and pal.dtype == np.uint8 and np.all(pal[0] == 0)
    assert len({tuple(c) for c in pal}) == 40
    assert np.array_equal(label_colors(5), pal[:5])
    rgb = colorize_labels(pm)
    assert rgb.shape == (64, 64, 3) and np.all(rgb[~r.mask] == 0)
    assert np.array_equal(rgb[pm == 2][0], pal[2])


# ----------------------------------------------------------------------------------- errors


def test_wrong_shapes_raise(sphere):
    verts, faces, uv, uv_faces = sphere
    r = rasterize_uv(uv, uv_faces, 32)
    bad = [
        lambda: rasterize_uv(uv[:, :1], uv_faces, 32),
        lambda: rasterize_uv(uv, uv_faces[:, :2], 32),
        lambda: rasterize_uv(uv, uv_faces + len(uv), 32),
        lambda: rasterize_uv(uv, uv_faces.astype(float), 32),
        lambda: rasterize_uv(uv, uv_faces, 0),
        lambda: rasterize_uv(uv, uv_faces, (8, 8, 3)),
        lambda: sample_uv_map(torch.zeros(3, 8, 8), torch.zeros(5, 3)),
        lambda: sample_uv_map(torch.zeros(2, 3, 8, 8), torch.zeros(3, 5, 2)),
        lambda: sample_uv_map(torch.zeros(1, 1, 3, 8, 8), torch.zeros(5, 2)),
        lambda: sample_uv_map(torch.zeros(3, 8, 8), torch.zeros(5, 2), mode="cubic"),
        lambda: interpolate_vertex_values(r, faces, np.zeros((len(verts) - 1, 3))),
        lambda: interpolate_vertex_values(r, faces[:10], np.zeros((len(verts), 3))),
        lambda: interpolate_vertex_values("raster", faces, np.zeros((len(verts), 3))),
        lambda: splat_points(np.zeros(4, int), np.zeros((4, 2)), np.zeros(4), uv, uv_faces, 8),
        lambda: splat_points(np.zeros(4, int), np.zeros((4, 3)), np.zeros(5), uv, uv_faces, 8),
        lambda: sample_at_vertices(np.zeros((8, 8, 3)), uv, uv_faces, faces, 10),
        lambda: dilate_map(np.zeros((8, 9)), np.zeros((8, 8), bool)),
        lambda: part_map(r, np.zeros(3, int)),
        lambda: colorize_labels(-np.ones((4, 4), int)),
        lambda: vertex_normals(np.zeros((5, 2)), faces),
        lambda: tangent_frames(verts, faces, uv, uv_faces[:-1]),
        lambda: encode_displacement(np.zeros((len(verts), 2)), verts, faces, uv, uv_faces, r),
        lambda: encode_displacement(np.zeros((3, 3)), verts, faces, uv, uv_faces, r),
        lambda: decode_displacement(np.zeros((3, 32, 32)), verts, faces, uv, uv_faces),
        lambda: DisplacementCodec(faces, uv, uv_faces[:5], 16),
    ]
    for i, fn in enumerate(bad):
        with pytest.raises(ValueError):
            fn()
            pytest.fail(f"case {i} did not raise")
