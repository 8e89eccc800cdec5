"""A generated subject as a user's photo: path traced under varied light over varied backdrops,
with the photo-only cases of :mod:`diffav.data.synth.cases` (an object in the hand, the frame
cutting the person off at the knees, mid-thigh or the waist).

Lights (:data:`LIGHTS`): ``studio`` (the studio rig under a random colour temperature, as the
old dataset had it, :func:`diffav.render.lighting.random_appearance`), ``outdoor``
(``scenes/outdoor.json``: a small high sun to one side, a sky panel, a ground bounce), ``indoor``
(a warm ceiling light and a cool window to one side), ``coloured`` (the studio rig with saturated
lights of different hues) and ``hard`` (one small strong key light, almost no fill). Backdrops
(:data:`BACKDROPS`): a plain colour, the procedural gradient / noise / blob images, a sky over
the ground, a room's wall over its floor. Everything is deterministic in ``seed``.

Lengths are metres, the world frame Y up with the subject facing +Z; images are (H, W, ...) with
linear RGB unless named sRGB.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace

import numpy as np

from diffav.core.mesh import RenderMesh, body_render_mesh
from diffav.io.images import linear_to_srgb8, srgb_to_linear
from diffav.io.mesh import bounds
from diffav.render.camera import RigConfig, orbit_camera
from diffav.render.framing import FRONTAL_MARGIN, ORBIT_ELEVATION, framing
from diffav.render.lighting import (
    LUMA,
    background_image,
    kelvin_to_rgb,
    random_appearance,
)
from diffav.render.passes import render_surface
from diffav.render.scene import (
    LightSpec,
    RenderScene,
    RenderSettings,
    ScenePreset,
    load_preset,
)

LIGHTS = ("studio", "outdoor", "indoor", "coloured", "hard")
BACKDROPS = ("plain", "gradient", "noise", "blobs", "sky", "room")
# Crop lines: fractions from the hip joints (0) to the knees (1) below them, or up the torso.
_CROP_THIGH = {"knees": 1.0, "mid_thigh": 0.5}
_WAIST = 0.25  # of the hip-to-shoulder length above the hip joints


@dataclass(frozen=True)
class PhotoConfig:
    """How a subject's photo is taken.

    Attributes:
        width, height: pixels (portrait by default, as most photos of people are).
        spp: path-tracing samples per pixel.
        fov: horizontal field of view, degrees.
        yaw: range of the camera's azimuth about the subject, degrees (0 sees the front).
        light_probs: weights of :data:`LIGHTS`.
        backdrop_probs: weights of :data:`BACKDROPS` (``sky`` always goes with ``outdoor``
            light, ``room`` with ``indoor``; these weights pick the others' backdrops).
    """

    width: int = 384
    height: int = 512
    spp: int = 32
    fov: float = 40.0
    yaw: tuple[float, float] = (-30.0, 30.0)
    light_probs: tuple[float, ...] = (0.3, 0.2, 0.2, 0.15, 0.15)
    backdrop_probs: tuple[float, ...] = (0.3, 0.25, 0.2, 0.25, 0.0, 0.0)


@dataclass
class SubjectPhoto:
    """A rendered photo and what is known about it.

    Attributes:
        srgb8: (H, W, 3) uint8 sRGB photo.
        person: (H, W) bool pixels of the subject (not of a held object).
        occluder: (H, W) bool pixels of the held object (all False without one).
        camera: the photo's :class:`~diffav.render.camera.Camera`.
        info: JSON-able record: light, backdrop, yaw (degrees), crop, held object.
    """

    srgb8: np.ndarray
    person: np.ndarray
    occluder: np.ndarray
    camera: object
    info: dict


# ------------------------------------------------------------------------------- lighting


def _kelvin(rng, lo, hi) -> np.ndarray:
    return kelvin_to_rgb(float(rng.uniform(lo, hi)))


def _hue(rng: np.random.Generator, sat=(0.6, 1.0)) -> np.ndarray:
    c = srgb_to_linear(np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(*sat), 1.0)))
    return c / max(float(c @ LUMA), 1e-3)


def light_preset(kind: str, rng: np.random.Generator):
    """(ScenePreset, info dict) for a light of :data:`LIGHTS`; positions follow the camera
    (OpenCV frame: x right, y down, z forward)."""
    side = float(rng.choice([-1.0, 1.0]))
    info: dict = {"light": kind, "side": "left" if side < 0 else "right"}
    if kind == "studio":
        base = load_preset("studio")
        app = random_appearance(base, int(rng.integers(2**31)))
        info.update({k: v for k, v in app.info.items() if k in ("kelvin", "strength")})
        return replace(base, lights=list(app.lights), ambient=app.ambient), info
    if kind == "outdoor":
        base = load_preset("outdoor")
        gain = float(rng.uniform(0.7, 1.3))
        lights = [replace(lt, position=(side * abs(lt.position[0]) if lt.name == "sun" else lt.position[0], *lt.position[1:]),
                          radiance=tuple(c * gain for c in lt.radiance)) for lt in base.lights]
        info["gain"] = round(gain, 4)
        return replace(base, lights=lights, ambient=tuple(float(a) * gain for a in np.broadcast_to(base.ambient, 3))), info
    if kind == "indoor":
        warm = _kelvin(rng, 2600, 3600) * rng.uniform(5.0, 9.0)
        cool = _kelvin(rng, 5500, 8000) * rng.uniform(2.0, 5.0)
        lights = [LightSpec("ceiling", (float(rng.uniform(-0.5, 0.5)), -3.2, float(rng.uniform(1.5, 3.0))), 1.6, tuple(map(float, warm))),
                  LightSpec("window", (side * 2.8, -0.6, float(rng.uniform(1.0, 2.5))), 1.8, tuple(map(float, cool)))]
        amb = tuple(float(c) for c in _kelvin(rng, 3000, 4500) * rng.uniform(0.05, 0.18))
        return ScenePreset("indoor", lights, amb, (0.6, 0.55, 0.5)), info
    if kind == "coloured":
        base = load_preset("studio")
        strength = float(rng.uniform(0.7, 1.3))
        lights = [replace(lt, position=(side * lt.position[0], *lt.position[1:]),
                          radiance=tuple(float(c) for c in np.mean(lt.radiance) * strength * _hue(rng))) for lt in base.lights]
        amb = tuple(float(c) for c in _hue(rng, (0.2, 0.6)) * rng.uniform(0.05, 0.25))
        info["strength"] = round(strength, 4)
        return replace(base, name="coloured", lights=lights, ambient=amb), info
    if kind == "hard":
        size = float(rng.uniform(0.15, 0.3))
        power = float(rng.uniform(9.0, 16.0)) * 1.44  # the studio key's radiance x area, or so
        rad = _kelvin(rng, 3500, 6500) * power / size**2
        lights = [LightSpec("key", (side * float(rng.uniform(1.5, 3.0)), float(rng.uniform(-3.0, -1.0)), float(rng.uniform(0.0, 1.5))), size,
                            tuple(map(float, rad)))]
        amb = float(rng.uniform(0.01, 0.06))
        info["size"] = round(size, 3)
        return ScenePreset("hard", lights, amb, (0.5, 0.5, 0.5)), info
    raise ValueError(f"unknown light {kind!r}; one of {', '.join(LIGHTS)}")


def backdrop(kind: str, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) float32 linear RGB backdrop of :data:`BACKDROPS`."""
    if kind == "plain":
        hsv = (rng.random(), rng.uniform(0.0, 0.5), rng.uniform(0.15, 0.95))
        return background_image(("color", tuple(float(c) for c in srgb_to_linear(np.array(colorsys.hsv_to_rgb(*hsv))))), width, height)
    if kind in ("gradient", "noise", "blobs"):
        return background_image(("image", (kind, int(rng.integers(2**31)))), width, height)
    y = np.arange(height, dtype=np.float32)[:, None, None]
    if kind == "sky":
        horizon = rng.uniform(0.5, 0.7) * height
        top, low = np.array([0.35, 0.55, 0.85]) * rng.uniform(0.85, 1.1), np.array([0.78, 0.85, 0.92])
        ground = np.array(colorsys.hsv_to_rgb(rng.uniform(0.08, 0.3), rng.uniform(0.2, 0.5), rng.uniform(0.3, 0.6)))
        t = np.clip(y / horizon, 0, 1)
        g = ground * (1 - 0.25 * np.clip((y - horizon) / max(height - horizon, 1), 0, 1))
        img = np.where(y < horizon, top * (1 - t) + low * t, g)
    elif kind == "room":
        floor_y = rng.uniform(0.72, 0.88) * height
        wall = np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.35), rng.uniform(0.5, 0.95)))
        floor = np.array(colorsys.hsv_to_rgb(rng.uniform(0.05, 0.12), rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6)))
        shade = 1 - 0.2 * (y / height)
        img = np.where(y < floor_y - 0.012 * height, wall * shade, np.where(y < floor_y, wall * 0.6, floor))
    else:
        raise ValueError(f"unknown backdrop {kind!r}; one of {', '.join(BACKDROPS)}")
    img = img * np.ones((1, width, 1)) * (1 + rng.normal(0, 0.015, (height, width, 1)))
    return srgb_to_linear(np.clip(img, 0, 1)).astype(np.float32)


# ------------------------------------------------------------------------- held object, crop


def held_object_mesh(spec: dict, vertices: np.ndarray, hand: np.ndarray):
    """A :class:`~diffav.core.mesh.RenderMesh` of the held object of ``spec`` (a cup, a phone, a
    book, a bottle: ``outfit["cases"]["held_object"]``) in front of the hand whose vertices are
    ``vertices[hand]`` (posed, world frame)."""
    import trimesh

    s = float(spec["size"])
    kind = spec["kind"]
    if kind == "cup":
        m = trimesh.creation.cylinder(radius=0.042 * s, height=0.1 * s, sections=24)
    elif kind == "bottle":
        m = trimesh.creation.cylinder(radius=0.035 * s, height=0.22 * s, sections=24)
    elif kind == "phone":
        m = trimesh.creation.box(extents=(0.075 * s, 0.15 * s, 0.01))
    else:  # book
        m = trimesh.creation.box(extents=(0.16 * s, 0.23 * s, 0.03 * s))
    v = np.asarray(m.vertices, np.float64)
    if kind in ("cup", "bottle"):
        v = v[:, [0, 2, 1]]  # trimesh's cylinders run along z: stand them up
    a = float(spec.get("spin", 0.0))
    rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    hv = vertices[hand]
    centre = hv.mean(0)
    # In front of the hand (its frontmost point) by half the object's depth, a little lower.
    front = float(hv[:, 2].max())
    depth = float(v[:, 2].max() - v[:, 2].min())
    pos = np.array([centre[0], centre[1] - 0.02, front + 0.5 * depth + 0.005])
    faces = np.asarray(m.faces, np.int64)
    colour = srgb_to_linear(np.asarray(spec["color"], np.float64))
    return RenderMesh(vertices=v @ rot.T + pos, faces=faces, vertex_colors=np.tile(colour, (len(v), 1)), name="held_object")


def crop_height(level: str, joints: dict, jitter: float = 0.0) -> float:
    """World height (y, metres) of the bottom edge of a photo cut at ``level``."""
    hip = (joints["left_hip"][1] + joints["right_hip"][1]) / 2
    knee = (joints["left_knee"][1] + joints["right_knee"][1]) / 2
    shoulder = (joints["left_shoulder"][1] + joints["right_shoulder"][1]) / 2
    if level == "waist":
        y = hip + _WAIST * (shoulder - hip)
    else:
        y = hip + _CROP_THIGH[level] * (knee - hip)
    return float(y + jitter * (shoulder - hip))


def cropped_camera(vertices: np.ndarray, bottom_y: float, yaw: float, cfg: PhotoConfig, at=None):
    """An orbit camera whose frame holds the subject from above its head down to ``bottom_y``,
    the image's bottom edge on that height at ``at`` ((x, z), metres: the hips' centre; None:
    the centre of the body above the cut), so the body below is cut off."""
    above = vertices[vertices[:, 1] > bottom_y]
    lo, hi = above.min(0), above.max(0)
    centre = (lo + hi) / 2
    # The height from the head down to the cut, as a waist-up or knee-up portrait frames it:
    # hands held out to the sides may leave the frame (holding them too would leave the person
    # small in an empty frame).
    height = float(hi[1] - bottom_y)
    rig = RigConfig(target=(float(centre[0]), float((hi[1] + bottom_y) / 2), float(centre[2])), subject_height=height,
                    fov_x_deg=cfg.fov, margin=0.15, elevation=ORBIT_ELEVATION)
    rig = replace(rig, distance=rig.framing_distance(cfg.width, cfg.height))
    x, z = (centre[0], centre[2]) if at is None else at
    probe = np.array([[x, bottom_y, z]])
    cam = orbit_camera(yaw, cfg.width, cfg.height, rig, "photo")
    for _ in range(3):
        # Move the camera (and its aim) up or down until the crop line meets the bottom edge.
        px, z = cam.project(probe)
        off = float(px[0, 1]) - (cfg.height - 0.5)
        dy = off * float(z[0]) / float(cam.K[1, 1])
        rig = replace(rig, target=(rig.target[0], rig.target[1] - dy, rig.target[2]))
        cam = orbit_camera(yaw, cfg.width, cfg.height, rig, "photo")
    return cam


# -------------------------------------------------------------------------------- the photo


def subject_photo(subject, body, cfg: PhotoConfig, seed: int) -> SubjectPhoto:
    """Render ``subject`` (:class:`~diffav.data.synth.generate.Subject`) as a photo.

    Args:
        body: the Anny body the subject was made with (joints and hand vertices).
        seed: draws the light, backdrop, yaw and the path tracer's samples.
    """
    import torch

    rng = np.random.default_rng(seed)
    lp = np.asarray(cfg.light_probs, np.float64)
    light = LIGHTS[rng.choice(len(LIGHTS), p=lp / lp.sum())]
    bp = np.asarray(cfg.backdrop_probs, np.float64)
    back = {"outdoor": "sky", "indoor": "room"}.get(light) or BACKDROPS[rng.choice(len(BACKDROPS), p=bp / bp.sum())]
    yaw = float(rng.uniform(*cfg.yaw))
    preset, info = light_preset(light, np.random.default_rng(rng.integers(2**31)))
    backdrop_rgb = backdrop(back, cfg.width, cfg.height, np.random.default_rng(rng.integers(2**31)))
    sampler_seed = int(rng.integers(2**31))

    s = subject.scan
    mesh, _ = body_render_mesh(s.vertices, s.faces, s.uv, s.uv_faces, texture=srgb_to_linear(subject.texture / 255.0).astype(np.float32),
                               label_map=subject.segmentation, name="subject")
    meshes = [mesh]
    cases = subject.outfit.get("cases", {})
    held = cases.get("held_object")
    if held:
        sides = cases.get("hand_front", {}).get("sides", ["L"])
        part = "hand_l" if sides[0] == "L" else "hand_r"
        hand = body.part_labels.cpu().numpy() == body.part_names.index(part)
        meshes.append(held_object_mesh(held, subject.vertices.astype(np.float64), hand))
    crop = cases.get("crop")
    if crop:
        with torch.no_grad():
            out = body(pose=torch.from_numpy(subject.pose)[None].to(body.dtype), shape=torch.from_numpy(subject.shape)[None].to(body.dtype))
        joints = {n: out.joints[0, k].double().cpu().numpy() for k, n in enumerate(body.joint_names)}
        bottom = crop_height(crop["level"], joints, crop.get("jitter", 0.0))
        hips = (joints["left_hip"] + joints["right_hip"]) / 2
        cam = cropped_camera(np.asarray(s.vertices, np.float64), bottom, math.radians(yaw), cfg, at=(hips[0], hips[2]))
        info["crop"] = crop["level"]
        info["crop_y"] = round(bottom, 4)
    else:
        rig = replace(framing(*bounds([mesh]), fov=cfg.fov), margin=FRONTAL_MARGIN, elevation=ORBIT_ELEVATION)
        cam = orbit_camera(math.radians(yaw), cfg.width, cfg.height, rig, "photo")
        info["crop"] = None
    rs = RenderScene(meshes, cam, preset, RenderSettings(spp=cfg.spp))
    img = np.array(rs.mi.render(rs.scene, spp=cfg.spp, seed=sampler_seed), dtype=np.float32)
    alpha = np.clip(img[..., 3], 0.0, 1.0)
    rgb = img[..., :3] + (1.0 - alpha)[..., None] * backdrop_rgb
    surf = render_surface(rs)
    person = surf.mask & (surf.shape == rs.shape_index("subject"))
    occluder = surf.mask & (surf.shape == rs.shape_index("held_object")) if held else np.zeros_like(person)
    info.update(backdrop=back, yaw=round(yaw, 3), held_object=held["kind"] if held else None)
    return SubjectPhoto(linear_to_srgb8(rgb), person, occluder, cam, info)
