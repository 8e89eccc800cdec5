"""The avatar's animations and previews: one scene shared by the turntable and the report's novel
views (diffav.photo.animate, diffav.photo.report), and the GIF writer (diffav.render.outputs)."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def avatar(backend, body):
    from diffav.avatar.assemble import assemble_avatar
    from diffav.completion.model import Completion

    rng = np.random.default_rng(0)
    r = 32
    tex = torch.from_numpy(rng.uniform(0, 1, (3, r, r)).astype(np.float32))
    disp = torch.zeros(3, r, r)
    disp[2] = 0.005
    c = Completion(tex, torch.ones(r, r, dtype=torch.int64), torch.zeros(3, r, r), disp)
    return assemble_avatar(body, c, texture_size=64)


def test_a_shared_film_renders_what_fresh_ones_do(avatar):
    """The pipeline renders the turntable and then the report's novel views through one
    AvatarFilm: every frame must be the bits that a film of its own gives."""
    from diffav.photo.animate import AvatarFilm, turntable
    from diffav.photo.report import novel_views

    res, spp = 40, 2
    alone_turn = turntable(avatar, 3, res, spp)
    alone_novel = novel_views(avatar, res, spp)
    film = AvatarFilm(avatar, res, spp)
    shared_turn = turntable(avatar, 3, res, spp, film)
    shared_novel = novel_views(avatar, res, spp, film)
    assert len(shared_turn) == 3 and len(shared_novel) == len(alone_novel) == 3
    assert alone_turn[0].std() > 1  # the avatar is in the frame
    for a, b in zip(alone_turn, shared_turn):
        np.testing.assert_array_equal(a, b)
    for (na, a), (nb, b) in zip(alone_novel, shared_novel):
        assert na == nb
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("size", [(24, 24), (400, 300)])
def test_gif_is_what_pillow_writes_for_the_rgb_frames(tmp_path, size):
    """write_animation palettises the frames itself (on every core): the file must stay byte for
    byte what Pillow's GIF writer makes of the (scaled-down) RGB frames, as imageio had it."""
    import cv2
    import imageio.v3 as iio

    from diffav.render.outputs import write_animation

    h, w = size
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:h, 0:w]
    frames = [np.clip(np.stack([xx * 255 / w, yy * 255 / h, np.full_like(xx, 40 * i)], -1) + rng.normal(0, 8, (h, w, 3)), 0, 255)
              .astype(np.uint8) for i in range(4)]
    path = write_animation(tmp_path / "a.gif", frames, fps=12, gif_max_size=200)
    small = [cv2.resize(f, (round(w * 200 / max(h, w)), round(h * 200 / max(h, w))), interpolation=cv2.INTER_AREA) if max(h, w) > 200 else f
             for f in frames]
    ref = io.BytesIO()
    iio.imwrite(ref, np.stack(small), extension=".gif", duration=83, loop=0)
    assert path.read_bytes() == ref.getvalue()
    back = iio.imread(path, index=None)
    assert back.shape[:3] == (4, *small[0].shape[:2])


def test_avatar_vertices_are_the_body_models_bit_for_bit(avatar, body):
    """The repose and reshape films pose the avatar through fit.skinning.posed_vertices (one
    skinning): the same operations as ``body(pose, shape, offsets)``, so the same bits, in a new
    pose and in a new shape (whose offsets are decoded again from the displacement map)."""
    from diffav.photo.animate import avatar_vertices
    from diffav.uv.displacement import decode_displacement

    rng = np.random.default_rng(3)
    poses = np.stack([avatar.pose, avatar.pose + rng.normal(0, 0.15, avatar.pose.shape)]).astype(np.float32)
    shapes = np.stack([avatar.shape, np.clip(avatar.shape + 0.2, 0, 1)]).astype(np.float32)
    faces, uv, uvf = body.faces.cpu().numpy(), body.uv.cpu().numpy(), body.uv_faces.cpu().numpy()
    with torch.no_grad():
        for given in (None, shapes):
            got = avatar_vertices(body, avatar, poses, given)
            for i, v in enumerate(got):
                shape = torch.from_numpy(avatar.shape if given is None else given[i])[None].to(body.dtype)
                offsets = torch.from_numpy(avatar.offsets)[None].to(body.dtype)
                if given is not None:
                    bare = body(shape=shape).rest_vertices[0]
                    offsets = decode_displacement(torch.from_numpy(avatar.displacement).to(bare.dtype), bare, faces, uv, uvf)[None]
                want = body(pose=torch.from_numpy(poses[i])[None], shape=shape, offsets=offsets).vertices[0].numpy()
                assert v.dtype == np.float32 and v.shape == (body.num_vertices, 3)
                np.testing.assert_array_equal(v, want)
    assert not np.array_equal(got[0], got[1])  # the second pose moved it
