"""Garment, skin, face and hair textures painted in the body's UV space.

Every texel is painted from the surface point it shows on the zero-pose body (its face and
barycentrics in a :class:`diffav.uv.UVRaster`), never from its raw uv, so patterns run on across
UV seams. Stripes, checks and dots are laid out in *fabric coordinates* (around, along), metres:
on the trunk, along is height and around the arc about the vertical axis; on a sleeve or a
trouser leg, along follows the limb and around circles it. "Around" is measured from the front
and from the back (mirrored), so it is continuous at the sides, where real garments have seams;
sleeves meet the trunk at a plane through the shoulder joint, like a set-in sleeve. Colours are
sRGB in [0, 1].
"""

from __future__ import annotations

import functools

import numpy as np

from diffav.data.synth.garments import (
    LAYERS,
    RestGeometry,
    SurfacePoints,
    hood_mask,
    smoothstep,
    tie_mask,
)
from diffav.paths import anny_data_dir

# Half-width and half-depth of the sections the "around" coordinate is measured on, metres
# (Anny's average body; scaled with the shoulder width).
_TRUNK = (0.15, 0.10)
_ARM = (0.045, 0.045)
_LEG = (0.075, 0.075)


# ------------------------------------------------------------------------------------ noise


def fourier_noise(points: np.ndarray, seed: int, scale: float, octaves: int = 3, waves: int = 8, stretch=(1.0, 1.0, 1.0)) -> np.ndarray:
    """(N,) smooth noise of 3-D points, about unit variance: sums of plane waves.

    Args:
        points: (N, 3) metres.
        seed: picks the wave directions and phases.
        scale: wavelength of the first octave, metres; each octave halves it.
        stretch: per-axis frequency factors (streaks run along an axis with a small factor).
    """
    rng = np.random.default_rng(seed)
    out = np.zeros(len(points), np.float32)
    total = 0.0
    # float32 halves the time of the cosines, the bulk of texture painting; wave arguments stay
    # small (points are within metres of the origin), so the precision is ample.
    p = (np.asarray(points, np.float64) * np.asarray(stretch)).astype(np.float32)
    for o in range(octaves):
        d = rng.normal(size=(waves, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        f = (2.0**o) / scale * rng.uniform(0.8, 1.25, waves)
        phase = rng.uniform(0, 2 * np.pi, waves).astype(np.float32)
        amp = 0.5**o
        k = (2 * np.pi * d * f[:, None]).T.astype(np.float32)
        out += np.float32(amp) * np.cos(p @ k + phase).sum(1)
        total += amp * amp * waves / 2
    return (out / np.sqrt(total)).astype(np.float64)


# ------------------------------------------------------------------------ fabric coordinates


def _around(d: np.ndarray, side: np.ndarray, front: np.ndarray, a: float, b: float) -> np.ndarray:
    """Arc length round an elliptic section (half-width ``a`` along ``side``, half-depth ``b``
    along ``front``) from the front (or the back: the halves are mirrored, so the value is
    continuous at the sides), for offsets d (N, 3) from the section's axis, metres.

    With t the elliptic angle, s = a sin t + b (t - sin t) has the true slope at the front
    (a) and at the side (b) and is within a few percent of the true arc in between.
    """
    t = np.arctan2((d @ side) / a, np.abs(d @ front) / b)
    return a * np.sin(t) + b * (t - np.sin(t))


def _limb_frame(a: np.ndarray, b: np.ndarray):
    axis = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
    front = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
    front /= max(float(np.linalg.norm(front)), 1e-9)
    return axis, front, np.cross(axis, front)


def fabric_coords(geom: RestGeometry, points: np.ndarray, faces: np.ndarray, layer: str):
    """(around (N,), along (N,), piece (N,) int) fabric coordinates, metres, for a garment layer,
    at points on the body faces ``faces``.

    Pieces: 0 trunk, 1 left sleeve or leg, 2 right sleeve or leg.
    """
    j = geom.joints
    n = len(points)
    around = np.zeros(n)
    along = points[:, 1].copy()
    piece = np.zeros(n, np.int64)
    if layer == "lower":
        for k, side in ((1, "left"), (2, "right")):
            sel = (points[:, 0] >= 0) if side == "left" else (points[:, 0] < 0)
            axis, front, lateral = _limb_frame(j[f"{side}_hip"], j[f"{side}_ankle"])
            d = points[sel] - j[f"{side}_hip"]
            d = d - (d @ axis)[:, None] * axis
            around[sel] = _around(d, lateral, front, _LEG[0] * geom.torso_scale, _LEG[1] * geom.torso_scale)
            piece[sel] = k
        return around, along, piece
    zc = float(geom.neck[2])
    d = points - np.array([0.0, 0.0, zc])
    around[:] = _around(d, np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), _TRUNK[0] * geom.torso_scale, _TRUNK[1] * geom.torso_scale)
    ts = geom.torso_scale
    lower_arm = np.isin(geom.face_part[faces], [geom.part_names.index(n) for n in ("lower_arm_l", "lower_arm_r", "hand_l", "hand_r")])
    for k, side in ((1, "left"), (2, "right")):
        s, e, w = j[f"{side}_shoulder"], j[f"{side}_elbow"], j[f"{side}_wrist"]
        # The sleeve seam: a cylinder round the upper arm, cut by a plane at the shoulder joint
        # (the torso and arm parts meet along a ragged line; this is a smooth one).
        up = (e - s) / max(float(np.linalg.norm(e - s)), 1e-9)
        t_up = (points - s) @ up
        r = np.linalg.norm(points - s - t_up[:, None] * up, axis=1)
        sel = (np.sign(points[:, 0]) == np.sign(s[0])) & (lower_arm | ((t_up > -0.01 * ts) & (r < 0.075 * ts)))
        axis, front, lateral = _limb_frame(s, w)
        t = (points - s) @ axis
        d = points[sel] - s
        d = d - (d @ axis)[:, None] * axis
        around[sel] = _around(d, lateral, front, _ARM[0] * geom.torso_scale, _ARM[1] * geom.torso_scale)
        along[sel] = -t[sel]
        piece[sel] = k
    return around, along, piece


# --------------------------------------------------------------------------------- patterns


def _mix(a, b, t):
    t = np.asarray(t, np.float64)[..., None]
    return np.asarray(a, np.float64) * (1 - t) + np.asarray(b, np.float64) * t


def _soft_step(x, edge: float, width: float):
    """0 below ``edge``, 1 above, with an antialiasing ramp of ``width``."""
    return np.clip((x - edge) / max(width, 1e-9) + 0.5, 0.0, 1.0)


def paint_pattern(spec: dict, geom: RestGeometry, sp: SurfacePoints, layer: str, texel: float) -> np.ndarray:
    """(N, 3) sRGB colours of a garment pattern (from :func:`outfit.sample_pattern`) at points.

    ``texel`` is the size of one texel on the body, metres, for antialiasing.
    """
    kind = spec["kind"]
    c = [np.asarray(x, np.float64) for x in spec["colors"]]
    n = len(sp.points)
    around, along, piece = fabric_coords(geom, sp.points, sp.faces, layer)
    aa = texel * 1.5
    if kind == "stripes":
        th = spec["angle"]
        w = (np.cos(th) * around + np.sin(th) * along) / spec["period"]
        frac = w - np.floor(w)
        band = _soft_step(frac, 1 - spec["duty"], aa / spec["period"]) * _soft_step(-frac, -0.999, aa / spec["period"])
        out = _mix(c[0], c[1], band)
    elif kind == "checks":
        th = spec["angle"]
        w1 = (np.cos(th) * around + np.sin(th) * along) / spec["period"]
        w2 = (-np.sin(th) * around + np.cos(th) * along) / spec["period"]
        b1 = _soft_step(w1 - np.floor(w1), 1 - spec["line"], aa / spec["period"])
        b2 = _soft_step(w2 - np.floor(w2), 1 - spec["line"], aa / spec["period"])
        out = _mix(_mix(c[0], c[1], 0.7 * b1), c[2], 0.55 * b2)
        out *= (1 - 0.25 * b1 * b2)[:, None]
    elif kind == "dots":
        P = spec["period"]
        row = np.floor(along / P)
        u = around / P + 0.5 * (row % 2)
        du = u - np.round(u)
        dv = along / P - row - 0.5
        r = np.hypot(du, dv)
        out = _mix(c[0], c[1], 1 - _soft_step(r, spec["radius"], aa / P))
    elif kind == "noise":
        f = fourier_noise(sp.points, spec["seed"], spec["scale"])
        style = spec.get("style", "blotch")
        if style == "camo":
            g = fourier_noise(sp.points, spec["seed"] + 1, spec["scale"] * 0.8)
            out = np.where((f > 0.3)[:, None], c[1], np.where((g > 0.2)[:, None], c[2], c[0]))
        elif style == "melange":
            fine = fourier_noise(sp.points, spec["seed"] + 2, 0.004, octaves=2, waves=6)
            twill = np.sin(2 * np.pi * (around + along) / 0.0035)
            out = _mix(c[0], c[2], np.clip(0.15 + 0.12 * fine + 0.08 * twill + 0.1 * f, 0, 1))
        else:
            out = _mix(c[0], c[1], smoothstep(f, -0.6, 0.6))
    elif kind == "blocks":
        style = spec.get("style", "band")
        if style == "sleeves":
            mask = (piece > 0).astype(np.float64)
        elif style == "split":
            d = sp.points - geom.neck + np.array([0.0, 0.25 * geom.torso_length, 0.0])
            mask = _soft_step(d @ np.asarray(spec["split_normal"]), 0.0, aa)
        else:
            y0 = geom.hip_y + spec["band"][0] * geom.torso_length
            y1 = y0 + spec["band"][1] * geom.torso_length
            y = sp.points[:, 1]
            mask = _soft_step(y, y0, aa) * (1 - _soft_step(y, y1, aa))
            if layer == "lower":
                y0, y1 = geom.joints["left_knee"][1] - 0.02, geom.joints["left_knee"][1] + 0.04
                mask = _soft_step(y, y0, aa) * (1 - _soft_step(y, y1, aa))
        out = _mix(c[0], c[1], mask)
    else:
        out = np.broadcast_to(c[0], (n, 3)).astype(np.float64)
    grain = fourier_noise(sp.points, spec.get("seed", 0) + 7, 0.01, octaves=2, waves=6)
    return np.clip(out * (1 + spec.get("fabric_noise", 0.03) * grain)[:, None], 0, 1)


_PRINT_SHAPES = ("circle", "ring", "star", "square", "bars", "triangle")


def chest_print_mask(spec: dict, geom: RestGeometry, sp: SurfacePoints, texel: float) -> np.ndarray:
    """(N,) coverage in [0, 1] of a small logo-like print on the front of the chest."""
    size = spec["size"] * geom.torso_scale
    # "height" is how far below the shoulder joints the print's centre sits, past 4 cm.
    cx, cy = spec["offset_x"] * geom.torso_scale, geom.shoulder_y - (0.04 + spec["height"]) * geom.torso_scale
    u = (sp.points[:, 0] - cx) / size
    v = (sp.points[:, 1] - cy) / size
    r, th = np.hypot(u, v), np.arctan2(v, u)
    shape = spec["shape"]
    if shape == "circle":
        sd = r - 1
    elif shape == "ring":
        sd = np.abs(r - 0.8) - 0.2
    elif shape == "star":
        sd = r - (0.55 + 0.45 * np.abs(np.cos(2.5 * (th - np.pi / 2))) ** 3)
    elif shape == "square":
        sd = np.maximum(np.abs(u), np.abs(v)) - 0.8
    elif shape == "bars":
        lengths = (0.9, 0.6, 0.75)
        sd = np.full(len(u), np.inf)
        for k, L in enumerate(lengths):
            sd = np.minimum(sd, np.maximum(np.abs(v - 0.45 * (1 - k)) - 0.14, np.abs(u) - L))
    else:  # triangle
        sd = np.maximum(-v - 0.7, np.abs(u) * 1.6 + v - 0.8)
    front = (sp.normals[:, 2] > 0.35) & (sp.points[:, 2] > geom.neck[2])
    return np.where(front, 1 - _soft_step(sd * size, 0.0, texel * 1.5), 0.0)


def paint_tie(tie: dict, sp: SurfacePoints) -> np.ndarray:
    """(N, 3) a tie's colour, with diagonal stripes when it has a ``stripe`` colour."""
    base = np.broadcast_to(np.asarray(tie["color"], np.float64), (len(sp.points), 3))
    if "stripe" not in tie:
        return base
    w = (sp.points[:, 0] + sp.points[:, 1]) / 0.02
    return _mix(base, tie["stripe"], (w - np.floor(w) > 0.7).astype(np.float64))


def paint_hood(hood: dict, geom: RestGeometry, sp: SurfacePoints, texel: float, col: np.ndarray) -> np.ndarray:
    """(N, 3) the garment colours ``col`` with the hood's on it: its fabric, and its lining
    showing as a band along its edge."""
    inside = hood_mask(geom, sp, hood)
    if not inside.any():
        return col
    # The band: hood points within a couple of centimetres of a point outside it (its rim).
    from scipy.spatial import cKDTree

    out = col.copy()
    rim = np.zeros(len(inside), bool)
    if (~inside).any():
        d, _ = cKDTree(sp.points[~inside]).query(sp.points[inside], distance_upper_bound=0.02 * geom.torso_scale)
        rim[np.flatnonzero(inside)[np.isfinite(d)]] = True
    out[inside] = _mix(np.broadcast_to(np.asarray(hood["color"], np.float64), (int(inside.sum()), 3)), col[inside], 0.25)
    out[rim] = np.asarray(hood["edge"], np.float64)
    return np.clip(out, 0, 1)


# ----------------------------------------------------------------------- skin, face, hair


@functools.lru_cache(maxsize=4)
def _makehuman_mask(name: str, resolution: int) -> np.ndarray | None:
    """(H, W) float MakeHuman texture mask (lips, eyelids) in Anny's UV layout, or None."""
    import cv2

    path = anny_data_dir() / "mpfb2" / "textures" / f"mpfb_{name}.jpg"
    if not path.is_file():
        return None
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return None
    out = cv2.resize(img, (resolution, resolution), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    out.flags.writeable = False
    return out


def paint_skin(outfit: dict, sp: SurfacePoints, seed: int) -> np.ndarray:
    """(N, 3) skin: the subject's tone with a little low-frequency variation."""
    tone = np.asarray(outfit["skin"]["tone"], np.float64)
    f = fourier_noise(sp.points, seed, 0.15, octaves=3)
    return np.clip(tone * (1 + 0.035 * f)[:, None], 0, 1)


def paint_face(outfit: dict, geom: RestGeometry, sp: SurfacePoints, texel_rc: np.ndarray, resolution: int, seed: int) -> np.ndarray:
    """(N, 3) the face: skin, lips and eyelids (MakeHuman masks, which fit Anny's UV layout),
    brows, eyeballs with an iris, dark mouth and eye sockets.

    texel_rc: (N, 2) the points' texel (row, col) in a ``resolution`` map.
    """
    out = paint_skin(outfit, sp, seed)
    face = outfit["face"]
    for name, color, strength in (("lips", face["lips"], 0.85), ("eyelids", np.asarray(outfit["skin"]["tone"]) * 0.8, 0.5)):
        m = _makehuman_mask(name, resolution)
        if m is not None:
            out = _mix(out, color, strength * m[texel_rc[:, 0], texel_rc[:, 1]])
    p, hs = sp.points, geom.head_scale
    for side in ("left", "right"):
        e = geom.joints[f"{side}_eye"]
        # A brow: a thin arc 2 cm above the eye, thicker towards the nose.
        du = (p[:, 0] - e[0]) / (0.024 * hs)
        arch = e[1] + (0.019 + 0.005 * (1 - du**2)) * hs
        dv = (p[:, 1] - arch) / ((0.0035 + 0.002 * np.clip(-np.sign(e[0]) * du, 0, 1)) * hs)
        brow = (du**2 + dv**2 < 1) & (sp.normals[:, 2] > 0.2) & (p[:, 2] > e[2] - 0.02 * hs)
        out[brow] = _mix(out[brow], face["brows"], 0.85)
    eyes = geom.eyes[sp.faces]
    if eyes.any():
        out[eyes] = (0.86, 0.84, 0.8)
        for side in ("left", "right"):
            e = geom.joints[f"{side}_eye"]
            sel = eyes & (np.sign(p[:, 0]) == np.sign(e[0]))
            d = p[sel] - e
            r = np.hypot(d[:, 0], d[:, 1]) / hs
            front = sp.normals[sel, 2] > 0.3
            col = np.where(((r < 0.0055) & front)[:, None], np.asarray(face["eyes"]), out[sel])
            out[sel] = np.where(((r < 0.0025) & front)[:, None], 0.03, col)
    inside = geom.interior[sp.faces]
    out[inside] = np.asarray(face["lips"]) * 0.45
    return out


def paint_hair(outfit: dict, sp: SurfacePoints, seed: int) -> np.ndarray:
    """(N, 3) hair: its colour with streaks running down the head."""
    base = np.asarray(outfit["hair"]["color"], np.float64)
    streak = fourier_noise(sp.points, seed, 0.02, octaves=3, stretch=(1.0, 0.12, 1.0))
    fine = fourier_noise(sp.points, seed + 1, 0.004, octaves=2, waves=6, stretch=(1.0, 0.2, 1.0))
    return np.clip(base * (1 + 0.18 * streak + 0.1 * fine)[:, None] + 0.03 * streak[:, None], 0, 1)


def paint_shoes(outfit: dict, geom: RestGeometry, sp: SurfacePoints, seed: int, texel: float) -> np.ndarray:
    """(N, 3) shoes: upper colour and a sole band along the bottom."""
    shoes = outfit["shoes"]
    base = np.asarray(shoes["color"], np.float64)
    grain = fourier_noise(sp.points, seed, 0.01, octaves=2, waves=6)
    out = base * (1 + 0.04 * grain)[:, None]
    floor = min(geom.joints["left_heel"][1], geom.joints["right_heel"][1]) - 0.03 * geom.torso_scale
    sole = 1 - _soft_step(sp.points[:, 1], floor + shoes["sole"], texel * 1.5)
    return np.clip(_mix(out, shoes["sole_color"], sole), 0, 1)


def paint_texture(geom: RestGeometry, outfit: dict, raster, layers: np.ndarray, sp: SurfacePoints) -> np.ndarray:
    """(H, W, 3) float sRGB texture of the subject; texels outside ``raster.mask`` are 0.

    Args:
        raster: :class:`diffav.uv.UVRaster` of the body's UV layout at the texture size.
        layers: (N,) layer of each covered texel (``raster.mask`` order).
        sp: the covered texels' surface points.
    """
    h, w = raster.resolution
    seed = int(outfit["noise_seed"])
    # The size of one texel on the body, from the body's surface area over its UV area.
    tri = geom.vertices[geom.faces]
    area3 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() / 2
    texel = float(np.sqrt(area3 / max(raster.mask.sum(), 1)))
    rc = np.argwhere(raster.mask)
    colors = np.zeros((len(layers), 3))
    for k, name in enumerate(LAYERS):
        sel = layers == k
        if not sel.any():
            continue
        sub = SurfacePoints(sp.points[sel], sp.normals[sel], sp.faces[sel])
        if name == "skin":
            colors[sel] = paint_skin(outfit, sub, seed)
        elif name == "face":
            colors[sel] = paint_face(outfit, geom, sub, rc[sel], h, seed)
        elif name == "hair":
            colors[sel] = paint_hair(outfit, sub, seed + 11)
        elif name == "shoes":
            colors[sel] = paint_shoes(outfit, geom, sub, seed + 13, texel)
        else:
            spec = outfit["jacket" if name == "jacket" else "upper" if name == "shirt" else "lower"]
            col = paint_pattern(spec["texture"], geom, sub, name, texel)
            logo = spec.get("chest_print")
            if logo:
                col = _mix(col, logo["color"], chest_print_mask(logo, geom, sub, texel))
            for layer in spec.get("front_print") or ():
                col = _mix(col, layer["color"], chest_print_mask(layer, geom, sub, texel))
            tie = spec.get("tie")
            if tie:
                col = _mix(col, paint_tie(tie, sub), tie_mask(geom, sub, tie))
            hood = outfit.get("hood")
            if hood and hood["on"] == name:
                col = paint_hood(hood, geom, sub, texel, col)
            colors[sel] = col
    out = np.zeros((h, w, 3))
    out[raster.mask] = colors
    return out
