"""Synthetic photos with a known body and camera, for tests and benchmarks of the photo job.

A synthetic subject (:func:`diffav.data.synth.generate.generate_subject`) is path traced from an
orbit camera under random studio light; the ground truth is its pose, shape, camera, exact
person mask, garment labels and the 2D keypoints of its body projected into the photo.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from diffav.avatar.rerender import lit_scene, render_view
from diffav.core.mesh import body_render_mesh
from diffav.core.seeds import stable_seed
from diffav.data.synth.config import get_preset
from diffav.io.atomic import write_json
from diffav.io.images import linear_to_srgb8, srgb_to_linear, write_png
from diffav.io.mesh import bounds
from diffav.render.camera import Camera, orbit_camera
from diffav.render.framing import FRONTAL_MARGIN, ORBIT_ELEVATION, framing
from diffav.render.lighting import random_appearance
from diffav.render.scene import load_preset


@dataclass
class SyntheticPhoto:
    """A rendered photo and its ground truth.

    Attributes:
        srgb8: (H, W, 3) uint8 photo. mask: (H, W) bool person mask (exact).
        labels: (H, W) int32 garment labels per pixel.
        keypoints: (23, 3) float32 (x, y, 1) of the body's keypoints projected, pixels.
        camera: the photo's :class:`~diffav.render.camera.Camera`.
        pose: (J, 3) axis-angle, shape: (6,) phenotypes of the subject's body.
        subject: the :class:`~diffav.data.synth.generate.Subject`.
        appearance: the lighting it was rendered under.
    """

    srgb8: np.ndarray
    mask: np.ndarray
    labels: np.ndarray
    keypoints: np.ndarray
    camera: object
    pose: np.ndarray
    shape: np.ndarray
    subject: object
    appearance: object

    def write(self, folder: str | Path, name: str = "photo") -> dict[str, Path]:
        """Write ``name.png``, ``name_mask.png``, ``name_keypoints.json`` (17 COCO rows of x, y,
        confidence), ``name_labels.png`` (garment label per pixel) and
        ``name_truth.json`` (camera, pose, shape)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        paths = {
            "photo": write_png(folder / f"{name}.png", self.srgb8),
            "mask": write_png(folder / f"{name}_mask.png", (self.mask * 255).astype(np.uint8)),
            "labels": write_png(folder / f"{name}_labels.png", self.labels.astype(np.uint8)),
        }
        kp = np.round(self.keypoints[:17].astype(np.float64), 3).tolist()
        paths["keypoints"] = write_json(folder / f"{name}_keypoints.json", {"keypoints": kp})
        paths["truth"] = write_json(folder / f"{name}_truth.json", {
            "camera": self.camera.to_dict(), "pose": self.pose.tolist(), "shape": self.shape.tolist(),
        })
        return paths


def synthetic_photo(body, seed: int = 0, index: int = 0, res: int = 256, yaw_deg: float = 0.0, spp: int = 16,
                    uv_res: int = 128, texture_res: int = 256, preset: str = "default", aspect: float = 1.0) -> SyntheticPhoto:
    """Render synthetic subject ``index`` of ``seed`` as a photo ``res`` pixels wide
    (``res * aspect`` tall), seen from ``yaw_deg`` degrees around it."""
    import torch

    from diffav.data.synth.generate import generate_subject

    subj = generate_subject(body, seed, index, get_preset(preset), uv_res=uv_res, texture_res=texture_res)
    s = subj.scan
    mesh, _ = body_render_mesh(s.vertices, s.faces, s.uv, s.uv_faces, texture=srgb_to_linear(subj.texture / 255.0).astype(np.float32),
                               label_map=subj.segmentation, name="subject")
    rig = replace(framing(*bounds([mesh]), fov=40.0), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
    height = int(round(res * aspect))
    cam = orbit_camera(math.radians(yaw_deg), res, height, rig, "photo")
    app = random_appearance(load_preset("studio"), stable_seed(seed, index, "photo-light"))
    view = render_view(lit_scene([mesh], cam, app, spp), cam, spp, seed=stable_seed(seed, index, "photo-sampler"))
    with torch.no_grad():
        out = body(pose=torch.from_numpy(subj.pose)[None].to(body.dtype), shape=torch.from_numpy(subj.shape)[None].to(body.dtype))
    joints = out.joints[0].cpu().numpy().astype(np.float64)
    px, _ = cam.project(joints)
    kp = np.concatenate([px, np.ones((len(px), 1))], 1).astype(np.float32)
    return SyntheticPhoto(linear_to_srgb8(view.rgb), view.surface.mask.copy(), view.surface.segmentation.astype(np.int32), kp, cam,
                          subj.pose.astype(np.float32), subj.shape.astype(np.float32), subj, app)


def load_truth(path: str | Path) -> dict:
    """The ``*_truth.json`` written by :meth:`SyntheticPhoto.write`."""
    d = json.loads(Path(path).read_text())
    return {"camera": Camera.from_dict(d["camera"]), "pose": np.asarray(d["pose"], np.float32), "shape": np.asarray(d["shape"], np.float32)}
