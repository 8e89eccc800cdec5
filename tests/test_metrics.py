"""diffav.core.metrics: one PSNR/SSIM convention; MS-SSIM through pytorch-msssim, checked against
the written-out computation on random images."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from diffav.core import metrics as mt

# Float comparisons: make test runs these again under torch's scalar kernels (ATEN_CPU_CAPABILITY=default).
pytestmark = pytest.mark.float_sensitive


def test_psnr_convention():
    rng = np.random.default_rng(0)
    a = rng.uniform(0.2, 0.8, (20, 24, 3))
    mask = np.zeros((20, 24), bool)
    mask[5:15, 4:20] = True
    off = a + 0.1 * mask[..., None]  # MSE 0.01 inside: 20 dB; outside differences must not count
    off[~mask] = 1.0
    assert mt.masked_psnr(off, a, mask) == pytest.approx(20.0, abs=1e-9)
    assert mt.masked_psnr(off * 2, a * 2, mask, data_range=2.0) == pytest.approx(20.0, abs=1e-9)
    # channels first gives the same number; a soft mask is thresholded at 0.5
    assert mt.masked_psnr(np.moveaxis(off, -1, 0), np.moveaxis(a, -1, 0), mask * 0.9, channel_axis=0) == pytest.approx(20.0)
    assert mt.masked_psnr(a, a, mask) == mt.PSNR_CAP_DB
    assert math.isnan(mt.masked_psnr(a, off, np.zeros_like(mask)))
    assert mt.psnr(a, a + 0.01) == pytest.approx(40.0)
    assert mt.masked_psnr(torch.from_numpy(off), torch.from_numpy(a), torch.from_numpy(mask)) == pytest.approx(20.0)


def test_ssim_convention_is_gaussian_wang_2004():
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(1)
    a = rng.uniform(0, 1, (32, 32))
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    ref = structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    # skimage's scalar leaves out the borders (half a window); the full map's interior is the same
    interior = np.zeros_like(a, bool)
    interior[5:-5, 5:-5] = True
    assert mt.masked_ssim(a, b, interior) == pytest.approx(ref, abs=1e-12)
    assert mt.ssim(a, a) == pytest.approx(1.0)
    # averaged over channels: three copies of one channel give that channel's value
    three = mt.masked_ssim(np.stack([a] * 3, -1), np.stack([b] * 3, -1), interior)
    assert three == pytest.approx(ref, abs=1e-12)
    assert math.isnan(mt.masked_ssim(a, b, np.zeros_like(interior)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_ms_ssim_library_matches_the_written_out_computation(dtype):
    from pytorch_msssim import ms_ssim as library_ms_ssim

    from diffav.nn.losses import MS_SSIM_WEIGHTS, ms_ssim, ms_ssim_scales

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 176, 192, generator=g, dtype=dtype)
    for noise in (0.02, 0.2):
        y = (x + noise * torch.randn(x.shape, generator=g, dtype=dtype)).clamp(0, 1)
        wts = [w / sum(MS_SSIM_WEIGHTS) for w in MS_SSIM_WEIGHTS]
        lib = library_ms_ssim(x, y, data_range=1.0, size_average=False, weights=wts)
        ours = ms_ssim_scales(x, y)
        # the library builds its window in float32, so even float64 agrees to ~1e-6 only
        torch.testing.assert_close(lib, ours, rtol=0, atol=1e-5)
        torch.testing.assert_close(ms_ssim(x, y), lib, rtol=0, atol=0)  # this size goes to the library
    odd = x[..., :177, :181]  # odd sides: pooled differently by the library, so the written-out path
    torch.testing.assert_close(ms_ssim(odd, odd * 0.9), ms_ssim_scales(odd, odd * 0.9), rtol=0, atol=0)
