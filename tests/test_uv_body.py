"""The UV toolkit on the real default-body topology (UV seams, several islands)."""

import numpy as np
import pytest
import torch

from diffav.uv import DisplacementCodec, dilate_map, interpolate_vertex_values, part_map, rasterize_uv, sample_at_vertices


@pytest.fixture(scope="module")
def topo(body):
    return body.faces.numpy(), body.uv.numpy(), body.uv_faces.numpy()


def test_raster_covers_layout(body, topo):
    faces, uv, uv_faces = topo
    r = rasterize_uv(uv, uv_faces, 512)
    a = uv[uv_faces]
    e1, e2 = a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert r.mask.mean() == pytest.approx(area, abs=0.01)
    assert (r.face_index[r.mask] >= 0).all() and (r.face_index[~r.mask] == -1).all()


def test_part_map_regions(body, topo):
    faces, uv, uv_faces = topo
    r = rasterize_uv(uv, uv_faces, 256)
    pm = part_map(r, body.face_part_labels().numpy())
    assert set(np.unique(pm[r.mask])) == set(range(1, len(body.part_names)))
    assert (pm[~r.mask] == 0).all()
    # The head is a large island of its own in MakeHuman's layout.
    assert (pm == body.part_names.index("head")).mean() > 0.05


def test_vertex_values_round_trip(body, topo):
    faces, uv, uv_faces = topo
    r = rasterize_uv(uv, uv_faces, 1024)
    v = body().vertices[0].numpy()
    vals = np.sin(3 * v) * 0.5 + 0.5  # smooth over the surface
    m = interpolate_vertex_values(r, faces, vals)
    raw = np.abs(sample_at_vertices(m, uv, uv_faces, faces, body.num_vertices) - vals).max(1)
    # Bilinear lookups at island borders read the empty gutter unless the map is dilated first.
    back = sample_at_vertices(dilate_map(m, r.mask, 4), uv, uv_faces, faces, body.num_vertices)
    err = np.abs(back - vals).max(1)
    assert np.percentile(err, 99) < 0.005 and err.max() < 0.05
    assert np.percentile(raw, 95) > np.percentile(err, 95)


def test_displacement_codec_round_trip_on_body(body, topo):
    faces, uv, uv_faces = topo
    codec = DisplacementCodec(torch.from_numpy(faces), torch.from_numpy(uv), torch.from_numpy(uv_faces), 512)
    out = body()
    v = out.rest_vertices[0].double()
    from diffav.uv import vertex_normals

    n = vertex_normals(v, torch.from_numpy(faces))
    # Clothing-like offsets: along the normal, smooth, up to 2 cm, plus a small tangential part.
    amp = 0.01 * (1 + torch.sin(6 * v[:, 1:2]))
    D = amp * n + 0.002 * torch.cos(5 * v)
    disp = codec.encode(D, v)
    back = codec.decode(disp, v)
    err = (back - D).norm(dim=-1)
    assert float(err.median()) < 1e-3  # under a millimetre for most vertices
    assert float(err.mean()) < 2e-3


def test_uv_part_map_method(body):
    pm = body.uv_part_map(128)
    assert pm.shape == (128, 128) and pm.max() == len(body.part_names) - 1
