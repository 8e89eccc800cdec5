"""Framing: where a camera rig aims and how far back it stands to hold a subject, and the
framing constants the dataset's views, the demo's photo and the avatar films share."""

from __future__ import annotations

import math

import numpy as np

from diffav.render.camera import Camera, RigConfig

# Elevation (radians) of orbit views and of the dataset-style photo.
ORBIT_ELEVATION = 0.1
# Frontal views jitter the camera distance by 10 %: the extra margin keeps the head and feet in.
FRONTAL_MARGIN = 0.2


def framing(lo: np.ndarray, hi: np.ndarray, fov: float, margin: float = 0.1) -> RigConfig:
    """A rig aimed at the centre of the bounds (lo, hi (3,), metres) that holds their height."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = (lo + hi) / 2
    # Arms out (T-pose) make the body wide: hold the larger of height and width in view.
    height = float(max(hi[1] - lo[1], hi[0] - lo[0], 0.3))
    return RigConfig(target=tuple(centre.tolist()), subject_height=height, fov_x_deg=fov, margin=margin)


def camera_angles(cam: Camera, target) -> tuple[float, float]:
    """(yaw, elevation) in radians of a camera about ``target``, as :func:`orbit_camera` takes them."""
    d = cam.center - np.asarray(target, np.float64)
    yaw = math.atan2(d[0], d[2])
    elevation = math.atan2(d[1], math.hypot(d[0], d[2]))
    return yaw, elevation
