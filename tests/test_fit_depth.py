"""The body in depth (issue 23): the focal length when the photo gives none, and what keeps the
fit's scale and distance honest."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest


@pytest.mark.parametrize("value", [0, -35, 3.5, 65000])
def test_nonsense_exif_focal_is_ignored_with_a_warning(tmp_path, caplog, value):
    """An EXIF 35 mm-equivalent focal length no lens has (0, negative, below 5 mm, huge) is not
    used: the photo has no focal length (the default's then), and a warning names the file."""
    from PIL import Image

    from diffav.photo.inputs import load_photo

    ex = Image.Exif()
    ex.get_ifd(0x8769)[0xA405] = value
    path = tmp_path / "f.jpg"
    Image.fromarray(np.full((300, 400, 3), 90, np.uint8)).save(path, exif=ex)
    with caplog.at_level(logging.WARNING, logger="diffav.photo.inputs"):
        photo = load_photo(path)
    assert photo.focal_35mm is None
    warned = [r.getMessage() for r in caplog.records if "EXIF" in r.getMessage()]
    assert len(warned) == 1 and str(path) in warned[0] and "ignored" in warned[0]


def test_a_real_exif_focal_is_kept_without_a_warning(tmp_path, caplog):
    from PIL import Image

    from diffav.photo.inputs import load_photo

    ex = Image.Exif()
    ex.get_ifd(0x8769)[0xA405] = 26
    path = tmp_path / "f.jpg"
    Image.fromarray(np.full((300, 400, 3), 90, np.uint8)).save(path, exif=ex)
    with caplog.at_level(logging.WARNING, logger="diffav.photo.inputs"):
        assert load_photo(path).focal_35mm == 26
    assert not [r for r in caplog.records if "EXIF" in r.getMessage()]
