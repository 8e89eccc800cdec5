"""diffav.io.images.to_half: OpenCV's fast float16 conversion must give numpy's bits."""

from __future__ import annotations

import numpy as np

from diffav.io.images import to_half


def test_to_half_gives_numpy_bits():
    rng = np.random.default_rng(0)
    x = (rng.standard_normal(200_000) * 10.0 ** rng.integers(-9, 6, 200_000)).astype(np.float32)
    # Ties to even, the largest half, overflow, subnormals, signed zeros, infinities, a quiet NaN.
    x[:12] = [65504.0, 65519.0, 65520.0, 1e6, 5.96e-8, 2.98e-8, 2.97e-8, 1.0 + 2**-11, -0.0, np.inf, -np.inf, np.nan]
    x = x.reshape(400, 500)
    with np.errstate(over="ignore"):
        ref = x.astype(np.float16)
    for a in (x, x[:, ::2], np.asfortranarray(x)):  # strided and Fortran-ordered input too
        h = to_half(a)
        assert h.dtype == np.float16 and h.shape == a.shape and h.flags.c_contiguous
        with np.errstate(over="ignore"):
            np.testing.assert_array_equal(h.view(np.uint16), a.astype(np.float16).view(np.uint16))
    np.testing.assert_array_equal(to_half(x).view(np.uint16), ref.view(np.uint16))
    # Other shapes and dtypes go through numpy's cast.
    assert to_half(np.ones((2, 3, 4), np.float64)).dtype == np.float16
    assert to_half(np.zeros((0, 3), np.float32)).shape == (0, 3)
