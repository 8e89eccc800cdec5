"""Colour, in one place: sRGB <-> linear RGB <-> CIE XYZ <-> CIELAB, and the CIE76 and CIEDE2000
colour differences, as small pure torch functions (after Kornia's ``kornia/color/lab.py``).

The same code serves as a metric (the consistency score, guided's colour holds, the benchmarks)
and as a loss: every function is differentiable, with finite gradients everywhere, also at the
points where the textbook formulas have none (grey colours, where hue is undefined; two equal
colours, where ΔE's square root has an infinite slope): there the gradient is the one of the
branch the value comes from, or 0.

Conventions, shared by every function here:

- **Channels last**: colours are ``(..., 3)`` tensors, any leading shape (a (B, 3, H, W) batch
  goes in as ``x.movedim(-3, -1)``). The result keeps the input's dtype and device.
- **sRGB** values are the encoded ones in [0, 1] (a PNG's value / 255); **linear** RGB is the
  renderer's. Nothing is clipped on the way to CIELAB, as in scikit-image, so a value a little
  outside [0, 1] still maps somewhere sensible; :func:`lab_to_srgb` clips to [0, 1] by default.
- **CIELAB** is D65 with the 2° observer, with scikit-image's constants exactly
  (:func:`skimage.color.rgb2lab`: its sRGB matrix, white point (0.95047, 1, 1.08883), thresholds
  0.008856 and 7.787), so these functions agree with ``skimage.color`` to float rounding and every
  number the project printed before this module still means the same. L is in [0, 100].
- **ΔE00** is Sharma, Wu and Dalal (2005)'s CIEDE2000 with kL = kC = kH = 1 by default, branch
  for branch as :func:`skimage.color.deltaE_ciede2000` computes it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

# scikit-image's (and Kornia's) linear sRGB -> XYZ matrix, D65.
SRGB_TO_XYZ = ((0.412453, 0.357580, 0.180423),
               (0.212671, 0.715160, 0.072169),
               (0.019334, 0.119193, 0.950227))
# D65, 2° observer: scikit-image's `xyz_tristimulus_values("D65", "2")`.
D65_WHITE = (0.95047, 1.0, 1.08883)
# CIELAB's f(t): the cube root above EPSILON, the line KAPPA t + 16/116 below it (scikit-image's
# rounded constants, not the exact (6/29)³ and 1 / (3 (6/29)²)).
LAB_EPSILON = 0.008856
LAB_KAPPA = 7.787
LAB_F_EPSILON = 0.2068966  # f(LAB_EPSILON): where the inverse switches branch
_TINY = 1e-30  # under a square root's or atan2's argument where the exact value is 0


def _check(x: torch.Tensor, name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim < 1 or x.shape[-1] != 3:
        raise ValueError(f"{name}: expected a (..., 3) tensor, got shape {tuple(x.shape)}")


def _matrix(rows, like: torch.Tensor) -> torch.Tensor:
    return torch.tensor(rows, dtype=like.dtype, device=like.device)


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """sqrt(x) for x >= 0, exactly 0 at 0 with a 0 gradient there (torch's is infinite)."""
    return torch.where(x > 0, x.clamp_min(_TINY).sqrt(), torch.zeros_like(x))


def srgb_to_linear(srgb: torch.Tensor) -> torch.Tensor:
    """sRGB-encoded (..., 3) -> linear RGB (..., 3) (the IEC 61966-2-1 curve, not clipped)."""
    _check(srgb, "srgb_to_linear")
    # the power's base is clamped so the branch torch.where discards has no NaN gradient
    return torch.where(srgb > 0.04045, ((srgb.clamp_min(0.04045) + 0.055) / 1.055) ** 2.4, srgb / 12.92)


def linear_to_srgb(linear: torch.Tensor) -> torch.Tensor:
    """Linear RGB (..., 3) -> sRGB-encoded (..., 3) (not clipped)."""
    _check(linear, "linear_to_srgb")
    return torch.where(linear > 0.0031308, 1.055 * linear.clamp_min(0.0031308) ** (1 / 2.4) - 0.055, 12.92 * linear)


def linear_to_xyz(linear: torch.Tensor) -> torch.Tensor:
    """Linear RGB (..., 3) -> CIE XYZ (..., 3), D65 (Y = 1 for white)."""
    _check(linear, "linear_to_xyz")
    return linear @ _matrix(SRGB_TO_XYZ, linear).T


def xyz_to_linear(xyz: torch.Tensor) -> torch.Tensor:
    """CIE XYZ (..., 3), D65 -> linear RGB (..., 3) (the inverse of :data:`SRGB_TO_XYZ`)."""
    _check(xyz, "xyz_to_linear")
    # inverted in float64 whatever the input, as scikit-image's `rgb_from_xyz`
    inv = torch.linalg.inv(torch.tensor(SRGB_TO_XYZ, dtype=torch.float64)).to(xyz.dtype).to(xyz.device)
    return xyz @ inv.T


def xyz_to_lab(xyz: torch.Tensor) -> torch.Tensor:
    """CIE XYZ (..., 3) -> CIELAB (..., 3): L in [0, 100], a and b about [-128, 127]."""
    _check(xyz, "xyz_to_lab")
    t = xyz / _matrix(D65_WHITE, xyz)
    f = torch.where(t > LAB_EPSILON, t.clamp_min(LAB_EPSILON) ** (1 / 3), LAB_KAPPA * t + 16.0 / 116.0)
    fx, fy, fz = f.unbind(-1)
    return torch.stack([116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)], -1)


def lab_to_xyz(lab: torch.Tensor) -> torch.Tensor:
    """CIELAB (..., 3) -> CIE XYZ (..., 3). A Z below 0 (b far above what any colour has) is set
    to 0, as scikit-image does (without its warning)."""
    _check(lab, "lab_to_xyz")
    L, a, b = lab.unbind(-1)
    fy = (L + 16.0) / 116.0
    f = torch.stack([a / 500.0 + fy, fy, (fy - b / 200.0).clamp_min(0.0)], -1)
    t = torch.where(f > LAB_F_EPSILON, f**3, (f - 16.0 / 116.0) / LAB_KAPPA)
    return t * _matrix(D65_WHITE, lab)


def srgb_to_lab(srgb: torch.Tensor) -> torch.Tensor:
    """sRGB-encoded (..., 3) -> CIELAB (..., 3), as :func:`skimage.color.rgb2lab`."""
    return xyz_to_lab(linear_to_xyz(srgb_to_linear(srgb)))


def lab_to_srgb(lab: torch.Tensor, clip: bool = True) -> torch.Tensor:
    """CIELAB (..., 3) -> sRGB-encoded (..., 3), clipped to [0, 1] when ``clip`` (as
    :func:`skimage.color.lab2rgb`, which always clips; the clip's gradient is 0 outside)."""
    rgb = linear_to_srgb(xyz_to_linear(lab_to_xyz(lab)))
    return rgb.clamp(0.0, 1.0) if clip else rgb


def linear_to_lab(linear: torch.Tensor) -> torch.Tensor:
    """Linear RGB (..., 3) -> CIELAB (..., 3)."""
    return xyz_to_lab(linear_to_xyz(linear))


def delta_e_cie76(lab1: torch.Tensor, lab2: torch.Tensor) -> torch.Tensor:
    """ΔE76: the Euclidean distance in CIELAB. (..., 3), (..., 3) (broadcast) -> (...)."""
    _check(lab1, "delta_e_cie76")
    _check(lab2, "delta_e_cie76")
    return _safe_sqrt(((lab1 - lab2) ** 2).sum(-1))


def _polar(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(chroma, hue in [0, 2π)) of (a, b); hue 0 where the chroma is 0, with 0 gradients there."""
    c = _safe_sqrt(a * a + b * b)
    grey = c == 0
    h = torch.atan2(torch.where(grey, torch.zeros_like(b), b), torch.where(grey, torch.ones_like(a), a))
    return c, torch.where(h < 0, h + 2 * math.pi, h)


def delta_e_ciede2000(lab1: torch.Tensor, lab2: torch.Tensor, kL: float = 1.0, kC: float = 1.0, kH: float = 1.0) -> torch.Tensor:
    """ΔE00 (CIEDE2000, Sharma et al. 2005) between CIELAB colours.

    Args:
        lab1, lab2: (..., 3) CIELAB (broadcast against each other).
        kL, kC, kH: the parametric weights of lightness, chroma and hue (1 for the reference conditions).

    Returns:
        (...) ΔE00, >= 0, the same dtype.
    """
    _check(lab1, "delta_e_ciede2000")
    _check(lab2, "delta_e_ciede2000")
    lab1, lab2 = torch.broadcast_tensors(lab1, lab2)
    L1, a1, b1 = lab1.unbind(-1)
    L2, a2, b2 = lab2.unbind(-1)
    two_pi = 2 * math.pi
    p25 = 25.0**7
    # a is stretched by the mean chroma; everything after works in the new (primed) coordinates
    c_mean = 0.5 * (_safe_sqrt(a1 * a1 + b1 * b1) + _safe_sqrt(a2 * a2 + b2 * b2))
    c7 = c_mean**7
    scale = 1 + 0.5 * (1 - _safe_sqrt(c7 / (c7 + p25)))
    C1, h1 = _polar(a1 * scale, b1)
    C2, h2 = _polar(a2 * scale, b2)
    l_mean = 0.5 * (L1 + L2)
    tmp = (l_mean - 50) ** 2
    SL = 1 + 0.015 * tmp / torch.sqrt(20 + tmp)
    L_term = (L2 - L1) / (kL * SL)
    c_mean = 0.5 * (C1 + C2)
    SC = 1 + 0.045 * c_mean
    C_term = (C2 - C1) / (kC * SC)
    h_diff, h_sum, CC = h2 - h1, h1 + h2, C1 * C2
    grey = CC == 0
    dH = torch.where(h_diff > math.pi, h_diff - two_pi, torch.where(h_diff < -math.pi, h_diff + two_pi, h_diff))
    dH = torch.where(grey, torch.zeros_like(dH), dH)
    dH_term = 2 * _safe_sqrt(CC) * torch.sin(dH / 2)
    wrap = ~grey & (h_diff.abs() > math.pi)
    h_mean = torch.where(wrap & (h_sum < two_pi), h_sum + two_pi, torch.where(wrap, h_sum - two_pi, h_sum))
    h_mean = torch.where(grey, 2 * h_mean, h_mean) * 0.5
    T = (1 - 0.17 * torch.cos(h_mean - math.radians(30)) + 0.24 * torch.cos(2 * h_mean)
         + 0.32 * torch.cos(3 * h_mean + math.radians(6)) - 0.20 * torch.cos(4 * h_mean - math.radians(63)))
    SH = 1 + 0.015 * c_mean * T
    H_term = dH_term / (kH * SH)
    c7 = c_mean**7
    Rc = 2 * _safe_sqrt(c7 / (c7 + p25))
    dtheta = math.radians(30) * torch.exp(-(((torch.rad2deg(h_mean) - 275) / 25) ** 2))
    R_term = -torch.sin(2 * dtheta) * Rc * C_term * H_term
    return _safe_sqrt((L_term**2 + C_term**2 + H_term**2 + R_term).clamp_min(0.0))


def srgb_to_lab_np(srgb):
    """numpy (..., 3) sRGB -> numpy (..., 3) float64 CIELAB, for the numpy callers (the scores,
    guided's holds): :func:`srgb_to_lab` in float64."""
    return srgb_to_lab(torch.from_numpy(np.ascontiguousarray(srgb, np.float64))).numpy()


def lab_to_srgb_np(lab):
    """numpy (..., 3) CIELAB -> numpy (..., 3) float64 sRGB in [0, 1]: :func:`lab_to_srgb` in float64."""
    return lab_to_srgb(torch.from_numpy(np.ascontiguousarray(lab, np.float64))).numpy()
