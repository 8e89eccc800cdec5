"""``diffav edit length --animate``: the avatar's sleeves and trousers growing or shrinking from
their current lengths to the new ones, one length edit per frame."""

from __future__ import annotations

import math

import numpy as np

from diffav.render.camera import orbit_camera


def length_frames(av, sleeve, legs, completer, length_model, body, film, frames: int = 8) -> list[np.ndarray]:
    """(frames) (res, res, 3) uint8 renders from a fixed camera (25 degrees off the front).

    The start is the avatar's current lengths, estimated from its segmentation
    (:func:`~diffav.edit.ops.estimate_lengths`); a length left as None stays as it is.
    """
    from dataclasses import replace

    from diffav.body.posing import facing_yaw
    from diffav.edit.ops import estimate_lengths, length_edit
    from diffav.edit.writer import build_avatar
    from diffav.photo.animate import AvatarFilm

    s0, l0 = estimate_lengths(av.segmentation, body)
    out, cam = [], None
    for k in range(frames):
        t = k / (frames - 1)
        s = None if sleeve is None else s0 + t * (sleeve - s0)
        lg = None if legs is None else l0 + t * (legs - l0)
        avatar = build_avatar(body, length_edit(av, s, lg, completer, length_model, body).maps)
        f = AvatarFilm(avatar, film.res, film.spp)
        if cam is None:
            cam = orbit_camera(facing_yaw(avatar.pose[0]) + math.radians(25.0), film.res, film.res, replace(f.rig, elevation=0.1), "length")
        out.append(f.frame(cam, seed=k))
    return out
