"""diffav.core.colour: sRGB <-> linear <-> XYZ <-> CIELAB and ΔE00, against scikit-image and
Sharma et al. 2005's reference pairs; float64 gradcheck; finite gradients where the formulas
have none."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from diffav.core import colour

# Sharma, Wu and Dalal (2005), "The CIEDE2000 color-difference formula: implementation notes,
# supplementary test data and mathematical observations", Table 1: (L1, a1, b1, L2, a2, b2, ΔE00),
# printed to 4 decimals. Pairs 7-16 and 21-24 are the cases that catch the hue branches.
SHARMA_PAIRS = (
    (50.0000, 2.6772, -79.7751, 50.0000, 0.0000, -82.7485, 2.0425),
    (50.0000, 3.1571, -77.2803, 50.0000, 0.0000, -82.7485, 2.8615),
    (50.0000, 2.8361, -74.0200, 50.0000, 0.0000, -82.7485, 3.4412),
    (50.0000, -1.3802, -84.2814, 50.0000, 0.0000, -82.7485, 1.0000),
    (50.0000, -1.1848, -84.8006, 50.0000, 0.0000, -82.7485, 1.0000),
    (50.0000, -0.9009, -85.5211, 50.0000, 0.0000, -82.7485, 1.0000),
    (50.0000, 0.0000, 0.0000, 50.0000, -1.0000, 2.0000, 2.3669),
    (50.0000, -1.0000, 2.0000, 50.0000, 0.0000, 0.0000, 2.3669),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0009, 7.1792),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0010, 7.1792),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0011, 7.2195),
    (50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0012, 7.2195),
    (50.0000, -0.0010, 2.4900, 50.0000, 0.0009, -2.4900, 4.8045),
    (50.0000, -0.0010, 2.4900, 50.0000, 0.0010, -2.4900, 4.8045),
    (50.0000, -0.0010, 2.4900, 50.0000, 0.0011, -2.4900, 4.7461),
    (50.0000, 2.5000, 0.0000, 50.0000, 0.0000, -2.5000, 4.3065),
    (50.0000, 2.5000, 0.0000, 73.0000, 25.0000, -18.0000, 27.1492),
    (50.0000, 2.5000, 0.0000, 61.0000, -5.0000, 29.0000, 22.8977),
    (50.0000, 2.5000, 0.0000, 56.0000, -27.0000, -3.0000, 31.9030),
    (50.0000, 2.5000, 0.0000, 58.0000, 24.0000, 15.0000, 19.4535),
    (50.0000, 2.5000, 0.0000, 50.0000, 3.1736, 0.5854, 1.0000),
    (50.0000, 2.5000, 0.0000, 50.0000, 3.2972, 0.0000, 1.0000),
    (50.0000, 2.5000, 0.0000, 50.0000, 1.8634, 0.5757, 1.0000),
    (50.0000, 2.5000, 0.0000, 50.0000, 3.2592, 0.3350, 1.0000),
    (60.2574, -34.0099, 36.2677, 60.4626, -34.1751, 39.4387, 1.2644),
    (63.0109, -31.0961, -5.8663, 62.8187, -29.7946, -4.0864, 1.2630),
    (61.2901, 3.7196, -5.3901, 61.4292, 2.2480, -4.9620, 1.8731),
    (35.0831, -44.1164, 3.7933, 35.0232, -40.0716, 1.5901, 1.8645),
    (22.7233, 20.0904, -46.6940, 23.0331, 14.9730, -42.5619, 2.0373),
    (36.4612, 47.8580, 18.3852, 36.2715, 50.5065, 21.2231, 1.4146),
    (90.8027, -2.0831, 1.4410, 91.1528, -1.6435, 0.0447, 1.4441),
    (90.9257, -0.5406, -0.9208, 88.6381, -0.8985, -0.7239, 1.5381),
    (6.7747, -0.2908, -2.4247, 5.8714, -0.0985, -2.2286, 0.6377),
    (2.0776, 0.0795, -1.1350, 0.9033, -0.0636, -0.5514, 0.9082),
)

DTYPES = (torch.float32, torch.float64)


def lab_tolerance(dtype: torch.dtype) -> float:
    """Absolute bound on a CIELAB value's rounding error in ``dtype``. A channel of XYZ is a sum of
    three products (a few ulps of values <= 1.09); f(t)'s slope is at most 7.787 (the line, and
    the cube root where it meets it); a = 500 (fx - fy) multiplies by 500, so one ulp of XYZ
    becomes at most about 500 * 7.787 * 2 ≈ 7800 ulps of a. A factor 4 covers the few ulps."""
    return 4 * 7800 * torch.finfo(dtype).eps


def delta_e_tolerance(dtype: torch.dtype, de: np.ndarray) -> np.ndarray:
    """Bound on ΔE00's rounding error from its inputs' (:func:`lab_tolerance`: ΔE00's slope in each
    of L, a, b is at most about 2, from the a-stretch 1 + G <= 1.5 and the weights S >= 1) and its
    own arithmetic (about 100 operations, relative)."""
    eps = torch.finfo(dtype).eps
    return 2 * 3 * lab_tolerance(dtype) + 200 * eps * (1 + np.abs(de))


def random_srgb(n: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand((n, 3), generator=g, dtype=torch.float64)
    # add the corners and edges of the cube (black, white, greys, saturated primaries)
    corners = torch.tensor([[i, j, k] for i in (0.0, 1.0) for j in (0.0, 1.0) for k in (0.0, 1.0)], dtype=torch.float64)
    greys = torch.linspace(0, 1, 17, dtype=torch.float64)[:, None].expand(17, 3)
    return torch.cat([x, corners, greys]).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_srgb_to_lab_matches_skimage(dtype):
    from skimage.color import lab2rgb, rgb2lab

    x = random_srgb(4000, 0, dtype)
    lab = colour.srgb_to_lab(x)
    assert lab.dtype == dtype and lab.shape == x.shape
    ref = rgb2lab(x.double().numpy())  # the same inputs, in float64
    np.testing.assert_allclose(lab.double().numpy(), ref, rtol=0, atol=lab_tolerance(dtype))
    # and back (skimage's lab2rgb clips to [0, 1] like ours)
    back = colour.lab_to_srgb(torch.from_numpy(ref).to(dtype))
    np.testing.assert_allclose(back.double().numpy(), lab2rgb(ref), rtol=0, atol=64 * torch.finfo(dtype).eps)
    np.testing.assert_allclose(back.double().numpy(), x.double().numpy(), rtol=0, atol=64 * torch.finfo(dtype).eps)


@pytest.mark.parametrize("dtype", DTYPES)
def test_delta_e_ciede2000_matches_skimage(dtype):
    from skimage.color import deltaE_ciede2000, rgb2lab

    a, b = random_srgb(4000, 1), random_srgb(4000, 2)
    la, lb = rgb2lab(a.numpy()), rgb2lab(b.numpy())
    # also pairs near each other and pairs of greys against colours (the hue branches)
    lc = la + np.random.default_rng(3).normal(0, 1.5, la.shape)
    ours = colour.delta_e_ciede2000(colour.srgb_to_lab(a.to(dtype)), colour.srgb_to_lab(b.to(dtype))).double().numpy()
    ref = deltaE_ciede2000(la, lb)
    np.testing.assert_array_less(np.abs(ours - ref), delta_e_tolerance(dtype, ref))
    # the near pairs straight from CIELAB: both sides see the same values, rounded to dtype
    la_t, lc_t = torch.from_numpy(la).to(dtype), torch.from_numpy(lc).to(dtype)
    near = colour.delta_e_ciede2000(la_t, lc_t).double().numpy()
    ref_near = deltaE_ciede2000(la_t.double().numpy(), lc_t.double().numpy())
    np.testing.assert_array_less(np.abs(near - ref_near), delta_e_tolerance(dtype, ref_near))


@pytest.mark.parametrize("dtype", DTYPES)
def test_delta_e_ciede2000_sharma_pairs(dtype):
    p = torch.tensor(SHARMA_PAIRS, dtype=torch.float64)
    de = colour.delta_e_ciede2000(p[:, :3].to(dtype), p[:, 3:6].to(dtype)).double()
    want = p[:, 6].numpy().copy()
    if dtype == torch.float32:
        # pair 14's hues are 180° apart exactly, where ΔE00 is discontinuous (Sharma's note 2):
        # which side float32 lands on is rounding; the other side is pair 15's value
        want[13] = want[14] if abs(de[13] - want[14]) < abs(de[13] - want[13]) else want[13]
    # the table is rounded to 4 decimals: half a unit of the last one, plus rounding
    np.testing.assert_array_less(np.abs(de.numpy() - want), 5e-5 + delta_e_tolerance(dtype, want))
    # symmetric
    de2 = colour.delta_e_ciede2000(p[:, 3:6].to(dtype), p[:, :3].to(dtype)).double()
    np.testing.assert_allclose(de2.numpy(), de.numpy(), rtol=0, atol=float(delta_e_tolerance(dtype, 100.0)))


def test_delta_e_cie76_is_the_lab_distance():
    from skimage.color import deltaE_cie76

    a, b = colour.srgb_to_lab(random_srgb(500, 4)), colour.srgb_to_lab(random_srgb(500, 5))
    np.testing.assert_allclose(colour.delta_e_cie76(a, b).numpy(), deltaE_cie76(a.numpy(), b.numpy()), rtol=1e-12, atol=1e-12)


def test_identity_and_shapes():
    x = random_srgb(5, 6)[:30].reshape(2, 3, 5, 3)  # any leading shape, channels last
    lab = colour.srgb_to_lab(x)
    assert lab.shape == (2, 3, 5, 3)
    assert colour.delta_e_ciede2000(lab, lab).shape == (2, 3, 5)
    assert torch.all(colour.delta_e_ciede2000(lab, lab) == 0)
    # broadcasting: one reference colour against many
    assert colour.delta_e_ciede2000(lab, lab[0, 0, 0]).shape == (2, 3, 5)
    np.testing.assert_allclose(colour.linear_to_srgb(colour.srgb_to_linear(x)).numpy(), x.numpy(), atol=1e-14)
    np.testing.assert_allclose(colour.xyz_to_linear(colour.linear_to_xyz(x)).numpy(), x.numpy(), atol=1e-14)
    white = colour.srgb_to_lab(torch.ones(3, dtype=torch.float64))
    # (100, 0, 0) up to the rounding of skimage's 6-digit matrix against its white point
    np.testing.assert_allclose(white.numpy(), [100.0, 0.0, 0.0], atol=1e-2)


def test_bad_shapes_and_types():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        colour.srgb_to_lab(torch.zeros(4, 4))
    with pytest.raises(TypeError, match="torch.Tensor"):
        colour.srgb_to_lab(np.zeros((4, 3)))


def test_gradcheck_conversions():
    from torch.autograd import gradcheck

    # away from the branch points (0.04045, 0.0031308, the 0.008856 knee): finite differences
    # straddling one would see a kink (the curves are C1 there only to their rounded constants)
    x = (0.1 + 0.8 * torch.rand(6, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(7))).requires_grad_()
    assert gradcheck(colour.srgb_to_lab, (x,))
    lab = colour.srgb_to_lab(x.detach()).requires_grad_()
    assert gradcheck(lambda t: colour.lab_to_srgb(t, clip=False), (lab,))
    dark = torch.full((2, 3), 0.01, dtype=torch.float64).requires_grad_()  # the linear branches
    assert gradcheck(colour.srgb_to_lab, (dark,))


def test_gradcheck_delta_e():
    from torch.autograd import gradcheck

    g = torch.Generator().manual_seed(8)
    a = colour.srgb_to_lab(torch.rand(8, 3, dtype=torch.float64, generator=g)).requires_grad_()
    b = colour.srgb_to_lab(torch.rand(8, 3, dtype=torch.float64, generator=g)).requires_grad_()
    assert gradcheck(colour.delta_e_ciede2000, (a, b))
    assert gradcheck(colour.delta_e_cie76, (a, b))
    srgb = torch.rand(4, 3, dtype=torch.float64, generator=g).requires_grad_()
    ref = torch.rand(4, 3, dtype=torch.float64, generator=g)
    assert gradcheck(lambda s: colour.delta_e_ciede2000(colour.srgb_to_lab(s), colour.srgb_to_lab(ref)), (srgb,))


def test_gradients_finite_where_the_formulas_have_none():
    """Greys (hue undefined, chroma 0), equal colours (ΔE's sqrt at 0), black and out-of-range
    values: a loss must not get NaN or inf."""
    srgb = torch.tensor([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.2, 0.6, 0.9], [-0.1, 0.5, 1.2]],
                        dtype=torch.float64, requires_grad=True)
    lab = colour.srgb_to_lab(srgb)
    for other in (lab.detach(), lab.detach().flip(0), torch.zeros_like(lab)):
        srgb.grad = None
        loss = colour.delta_e_ciede2000(lab, other).sum() + colour.delta_e_cie76(lab, other).sum()
        loss.backward(retain_graph=True)
        assert torch.isfinite(srgb.grad).all(), srgb.grad
    # and through the inverse, including a Z that clips to 0
    lab2 = torch.tensor([[50.0, 0.0, 0.0], [50.0, 10.0, 400.0]], dtype=torch.float64, requires_grad=True)
    colour.lab_to_srgb(lab2).sum().backward()
    assert torch.isfinite(lab2.grad).all()


def test_numpy_helpers_match_torch():
    x = random_srgb(25, 9).numpy()[:50].reshape(5, 10, 3)
    np.testing.assert_array_equal(colour.srgb_to_lab_np(x), colour.srgb_to_lab(torch.from_numpy(x)).numpy())
    np.testing.assert_allclose(colour.lab_to_srgb_np(colour.srgb_to_lab_np(x)), x, atol=1e-13)
