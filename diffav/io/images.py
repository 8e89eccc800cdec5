"""Images: PNG previews (sRGB, 8 bit) and multichannel float EXR (OpenEXR), written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diffav.errors import InputError
from diffav.io.atomic import atomic_path


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] -> sRGB-encoded values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear RGB."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


_SRGB_LUT_SIZE = 1 << 14
_srgb_lut: np.ndarray | None = None


def linear_to_srgb8(x: np.ndarray) -> np.ndarray:
    """Linear RGB -> sRGB uint8 through a 16k-entry table (10x faster than the power law, and
    within one 8-bit level of it)."""
    global _srgb_lut
    if _srgb_lut is None:
        _srgb_lut = to_uint8(linear_to_srgb(np.linspace(0.0, 1.0, _SRGB_LUT_SIZE)))
    idx = (np.clip(x, 0.0, 1.0) * (_SRGB_LUT_SIZE - 1) + 0.5).astype(np.int32)
    return _srgb_lut[idx]


def to_half(x: np.ndarray) -> np.ndarray:
    """Float array -> contiguous float16, the very bits of numpy's cast (round to nearest even;
    checked on 2M values with infinities, quiet NaNs, subnormals and overflow). Two-dimensional
    float32 arrays go through OpenCV's vectorised (F16C) conversion, which releases the GIL and
    is ten times faster than numpy's (0.3 vs 2.9 ms at 512²: numpy's was a fifth of the file
    writing of a render view); anything else through numpy (a float64 array too: a float32 step
    would round twice)."""
    x = np.asarray(x)
    if x.ndim == 2 and x.dtype == np.float32 and x.size:
        import cv2

        return cv2.multiply(np.ascontiguousarray(x), 1.0, dtype=cv2.CV_16F)
    return np.ascontiguousarray(x, np.float16)


def to_uint8(x: np.ndarray) -> np.ndarray:
    """[0, 1] floats -> uint8, rounded."""
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _decode(path: str | Path, what: str, convert) -> np.ndarray:
    """Open ``path`` with Pillow, load it and return ``convert(image)``; every way it can fail
    (missing, not an image, truncated, a decompression bomb) is one InputError naming the file."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} file not found")
    try:
        with Image.open(path) as im:
            im.load()
            return convert(im)
    except Image.DecompressionBombError as exc:  # not an OSError: it would escape as a traceback
        raise InputError(f"{path}: refused as a possible decompression bomb ({' '.join(str(exc).split())})") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise InputError(f"{path}: not a readable {what} ({exc.__class__.__name__}: {exc})") from None


def _image_values(im) -> np.ndarray:
    if im.mode in ("I;16", "I;16B", "I"):
        return np.asarray(im, dtype=np.float32) / 65535.0
    return np.asarray(im.convert("RGBA" if "A" in im.mode else "RGB"), dtype=np.float32) / 255.0


def _label_values(im) -> np.ndarray:
    if im.mode in ("P", "L", "I", "I;16", "I;16B", "I;16L"):
        return np.asarray(im)
    if im.mode == "PA":
        return np.asarray(im)[..., 0]
    if im.mode in ("1", "LA"):
        return np.asarray(im.convert("L"))
    return np.asarray(im.convert("RGB"))[..., 0]


def read_image(path: str | Path) -> np.ndarray:
    """Read an 8/16-bit image as float32 (H, W, C) in [0, 1] (values as stored, sRGB for photos)."""
    arr = _decode(path, "image", _image_values)
    return arr if arr.ndim == 3 else arr[..., None]


def read_label_map(path: str | Path) -> np.ndarray:
    """Read an integer label image as (H, W) int32 labels, values as stored: the palette index of
    a paletted PNG, the grey level of an 8/16-bit grey image, the red channel of an RGB(A) one."""
    return np.ascontiguousarray(_decode(path, "label image", _label_values), dtype=np.int32)


def write_png(path: str | Path, image: np.ndarray, level: int = 3, rle: bool = False) -> Path:
    """Write (H, W), (H, W, 3) or (H, W, 4) uint8 (or [0, 1] float, stored as is) to PNG.

    ``level`` is zlib's compression level; ``rle`` picks zlib's run-length strategy, faster and
    smaller for renders on a plain background. OpenCV's encoder is used because it is faster than
    PIL's and releases the GIL, so writer threads overlap with rendering.
    """
    import cv2

    arr = image if image.dtype == np.uint8 else to_uint8(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim == 3:
        arr = arr[..., [2, 1, 0, 3][: arr.shape[2]]]  # OpenCV wants BGR(A)
    with atomic_path(path) as tmp:
        params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
        if rle:
            params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
        ok = cv2.imwrite(str(tmp), np.ascontiguousarray(arr), params)
        if not ok:
            raise OSError(f"{path}: could not write PNG")
    return Path(path)


EXR_COMPRESSION = ("zip", "rle", "piz", "none")


def write_exr(path: str | Path, channels: dict[str, np.ndarray], half: bool = False, compression: str = "zip") -> Path:
    """Write named (H, W) float channels (float16 ones stay half) to one multichannel EXR
    (lossless compression:
    ``zip`` is smallest; ``rle`` about twice as fast, and as small for renders with a plain
    background)."""
    import OpenEXR

    if not channels:
        raise ValueError("write_exr: no channels")
    def as_exr(c):
        c = np.asarray(c)
        # float16 channels stay half; anything else is float32 unless ``half`` asks for half.
        return to_half(c) if half or c.dtype == np.float16 else np.ascontiguousarray(c, dtype=np.float32)

    data = {name: as_exr(c) for name, c in channels.items()}
    shapes = {c.shape for c in data.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"write_exr: channels must share one (H, W) shape, got {shapes}")
    if compression not in EXR_COMPRESSION:
        raise ValueError(f"write_exr: compression must be one of {EXR_COMPRESSION}, got {compression!r}")
    comp = {"zip": OpenEXR.ZIP_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION, "none": OpenEXR.NO_COMPRESSION}
    header = {"compression": comp[compression], "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, data) as f:
            f.write(str(tmp))
    return Path(path)


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """Read every channel of an EXR as (H, W) float32 arrays, by name."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: EXR file not found")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            return {name: np.asarray(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
    except Exception as exc:  # OpenEXR raises bare RuntimeErrors
        raise InputError(f"{path}: not a readable EXR ({exc})") from None
