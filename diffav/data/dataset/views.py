"""View plans of a subject: random frontal views (the training inputs), an orbit (registration
init) and two elevation rings (segmentation projection). Everything is deterministic in
(seed, subject): a subject's views don't depend on which shard, worker or order rendered it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from diffav.core.seeds import stable_seed
from diffav.data.dataset.config import BuildConfig
from diffav.render.camera import Camera, RigConfig, frontal_rig, orbit_camera
from diffav.render.framing import (  # noqa: F401  (also re-exports)
    FRONTAL_MARGIN,
    ORBIT_ELEVATION,
    camera_angles,
    framing,
)

KINDS = ("frontal", "orbit", "seg")
# Elevations (radians) of the two rings of segmentation views: from above sees shoulders, tops
# of feet and the head; from slightly below sees under the arms and chin.
SEG_ELEVATIONS = (0.35, -0.2)


@dataclass(frozen=True)
class ViewPlan:
    """One view to render.

    Attributes:
        kind: ``frontal``, ``orbit`` or ``seg``.
        index: position within its kind.
        camera: the OpenCV camera (named ``<kind>_<index>``).
        yaw: camera azimuth about the vertical axis, radians; 0 sees the body's front (+Z).
        elevation: camera height angle above the target, radians.
        seed: seed of the view's sampler, lighting and corruption.
        spp: samples per pixel.
    """

    kind: str
    index: int
    camera: Camera
    yaw: float
    elevation: float
    seed: int
    spp: int

    @property
    def folder(self) -> str:
        """Folder of the view's files, relative to the subject's folder."""
        return f"{self.kind}/{self.index:03d}"


def view_plans(cfg: BuildConfig, subject: str, rig: RigConfig) -> list[ViewPlan]:
    """Every view of ``subject``: ``cfg.frontal`` frontal, ``cfg.orbit`` orbit and
    ``cfg.seg_views`` segmentation views, in that order."""
    res = cfg.res
    plans: list[ViewPlan] = []
    frontal = RigConfig(rig.target, rig.distance, rig.subject_height, rig.elevation, rig.fov_x_deg, FRONTAL_MARGIN, rig.up)
    cams = frontal_rig(cfg.frontal, res, res, frontal, seed=stable_seed(cfg.seed, subject, "frontal-rig"))
    for i, cam in enumerate(cams):
        cam.name = f"frontal_{i:03d}"
        yaw, elev = camera_angles(cam, rig.target)
        plans.append(ViewPlan("frontal", i, cam, yaw, elev, stable_seed(cfg.seed, subject, "frontal", i), cfg.spp))
    ring = RigConfig(rig.target, rig.distance, rig.subject_height, ORBIT_ELEVATION, rig.fov_x_deg, rig.margin, rig.up)
    for i in range(cfg.orbit):
        yaw = 2 * math.pi * i / cfg.orbit
        cam = orbit_camera(yaw, res, res, ring, f"orbit_{i:03d}")
        plans.append(ViewPlan("orbit", i, cam, yaw, ORBIT_ELEVATION, stable_seed(cfg.seed, subject, "orbit", i), cfg.orbit_spp))
    for i in range(cfg.seg_views):
        # Alternate rings: even views look from above, odd ones from below, yaws interleaved.
        elev = SEG_ELEVATIONS[i % 2]
        yaw = 2 * math.pi * i / max(cfg.seg_views, 1)
        r = RigConfig(rig.target, rig.distance, rig.subject_height, elev, rig.fov_x_deg, FRONTAL_MARGIN, rig.up)
        cam = orbit_camera(yaw, res, res, r, f"seg_{i:03d}")
        plans.append(ViewPlan("seg", i, cam, yaw, elev, stable_seed(cfg.seed, subject, "seg", i), cfg.orbit_spp))
    return plans
