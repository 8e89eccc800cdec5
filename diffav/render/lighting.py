"""Random, photoreal-ish appearance of a frontal view: studio lights of a random colour
temperature and strength (jittered in position), a tinted ambient dome, and a background colour
or procedural image composited through the render's alpha. Deterministic in the view's seed.

The scene is built once per subject; a view's lighting is written into the scene's parameters as
opaque Dr.Jit values, so changing it does not recompile the path tracer's kernels.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace

import numpy as np

from diffav.io.images import srgb_to_linear
from diffav.render.scene import LightSpec, ScenePreset

# Rec. 709 luminance weights: colour temperatures are normalised to unit luminance so that the
# temperature changes the hue of the light and not its brightness.
LUMA = np.array([0.2126, 0.7152, 0.0722])


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """(3,) linear RGB of a blackbody at ``kelvin`` (1000-40000 K), at unit luminance.

    Tanner Helland's fit of the blackbody locus in sRGB, linearised: good to a few per cent,
    plenty for varied studio lighting.
    """
    t = float(np.clip(kelvin, 1000.0, 40000.0)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * math.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10) - 305.0447927307)
    rgb = srgb_to_linear(np.clip(np.array([r, g, b]) / 255.0, 0.0, 1.0))
    return rgb / max(float(rgb @ LUMA), 1e-6)


@dataclass(frozen=True)
class Appearance:
    """One view's lighting and background.

    Attributes:
        lights: the studio lights, positions in the camera's OpenCV frame, radiance linear RGB.
        ambient: (3,) linear RGB radiance of the environment dome.
        background: ``("color", (r, g, b))`` linear RGB, or ``("image", (kind, seed))`` for a
            procedural image (see :func:`background_image`).
        info: a JSON-able summary for the manifest.
    """

    lights: tuple[LightSpec, ...]
    ambient: tuple[float, float, float]
    background: tuple
    info: dict


def neutral_appearance(preset: ScenePreset) -> Appearance:
    """The preset's own lighting on a plain grey background (orbit and segmentation views)."""
    amb = tuple(float(a) for a in np.broadcast_to(preset.ambient, 3))
    bg = preset.background if not isinstance(preset.background, str) else (0.8, 0.8, 0.8)
    return Appearance(tuple(preset.lights), amb, ("color", tuple(float(c) for c in bg)), {"kind": "neutral"})


def random_appearance(preset: ScenePreset, seed: int) -> Appearance:
    """Random lighting and background for a frontal view, from the preset's light rig."""
    rng = np.random.default_rng(seed)
    kelvin = float(rng.uniform(2800.0, 8000.0))
    tint = kelvin_to_rgb(kelvin)
    strength = float(rng.uniform(0.6, 1.4))
    flip = bool(rng.random() < 0.5)  # key light from the camera's left or right
    lights = []
    for light in preset.lights:
        x, y, z = light.position
        jitter = rng.uniform(-0.35, 0.35, 3) * np.array([1.0, 0.6, 0.4])
        pos = (float((-x if flip else x) + jitter[0]), float(y + jitter[1]), float(z + jitter[2]))
        gain = strength * float(rng.uniform(0.75, 1.25))
        rad = tuple(float(c) for c in np.asarray(light.radiance) * tint * gain)
        lights.append(replace(light, position=pos, radiance=rad))
    sky_kelvin = float(rng.uniform(4500.0, 12000.0))
    ambient = tuple(float(c) for c in kelvin_to_rgb(sky_kelvin) * rng.uniform(0.08, 0.5))
    if rng.random() < 0.4:
        # Saturation kept moderate: a mid-grey-ish backdrop with a hue, as in real studios.
        hue, sat, val = rng.random(), rng.uniform(0.0, 0.5), rng.uniform(0.15, 0.95)
        background: tuple = ("color", tuple(float(c) for c in srgb_to_linear(np.array(colorsys.hsv_to_rgb(hue, sat, val)))))
    else:
        background = ("image", (str(rng.choice(["gradient", "noise", "blobs"])), int(rng.integers(0, 2**31))))
    info = {
        "kind": "random",
        "kelvin": round(kelvin, 1),
        "strength": round(strength, 4),
        "key_side": "right" if flip else "left",
        "ambient": [round(a, 5) for a in ambient],
        "background": background[1][0] if background[0] == "image" else "color",
    }
    return Appearance(tuple(lights), ambient, background, info)


def background_image(background: tuple, width: int, height: int) -> np.ndarray:
    """(H, W, 3) float32 linear RGB for an :attr:`Appearance.background`."""
    kind, value = background
    if kind == "color":
        return np.broadcast_to(np.asarray(value, np.float32), (height, width, 3)).copy()
    style, seed = value
    rng = np.random.default_rng(seed)
    c0, c1 = (srgb_to_linear(np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.1, 0.6), rng.uniform(0.2, 0.95)))) for _ in range(2))
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    angle = rng.uniform(0, 2 * np.pi)
    s = (xx / width - 0.5) * np.cos(angle) + (yy / height - 0.5) * np.sin(angle)
    s = np.clip(s / 1.42 + 0.5, 0.0, 1.0)  # 0..1 across the diagonal
    if style == "noise":
        s = np.clip(0.6 * s + 0.4 * smooth_noise(height, width, 5, rng) * 0.5 + 0.2, 0.0, 1.0)
    elif style == "blobs":
        s = np.clip(0.5 * s + 0.5 * (smooth_noise(height, width, 3, rng) > 0).astype(np.float32), 0.0, 1.0)
        import cv2

        s = cv2.GaussianBlur(s, (0, 0), sigmaX=max(1.0, width / 40))
    img = c0[None, None] * (1 - s[..., None]) + c1[None, None] * s[..., None]
    # Fine grain, like sensor noise on a real backdrop.
    img = img * (1 + rng.normal(0, 0.02, (height, width, 1)))
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def smooth_noise(height: int, width: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 smooth noise, about unit standard deviation, with ``cells`` bumps across
    the shorter side (bicubic upsampling of a coarse Gaussian grid)."""
    import cv2

    cells = max(1, int(cells))
    short = max(min(height, width), 1)
    grid = rng.normal(0, 1, (max(2, round(cells * height / short)) + 1, max(2, round(cells * width / short)) + 1))
    out = cv2.resize(grid.astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    return (out / max(float(out.std()), 1e-6)).astype(np.float32)


def apply_appearance(rs, app: Appearance, update: bool = True) -> None:
    """Set the lights and ambient of a :class:`~diffav.render.scene.RenderScene` for the next
    ``set_camera`` (which places the lights): positions through its preset, radiance through
    opaque scene parameters. ``update=False`` leaves the parameter update to that
    ``set_camera``: each update rebuilds the scene's BVH (about 15 ms for a 100k-face scan)."""
    import drjit as dr

    mi = rs.mi
    if len(app.lights) != len(rs.preset.lights):
        raise ValueError("the appearance must have the scene's lights")
    # Kept in the preset too: a scene rebuild (new field of view) reads its lights from there.
    rs.preset.lights = list(app.lights)
    rs.preset.ambient = app.ambient
    p = rs.params
    for light in app.lights:
        key = f"light_{light.name}.emitter.radiance.value"
        value = mi.Color3f(*light.radiance)
        dr.make_opaque(value)
        p[key] = value
    if "ambient.radiance.value" in p:
        value = mi.Color3f(*app.ambient)
        dr.make_opaque(value)
        p["ambient.radiance.value"] = value
    if update:
        p.update()
