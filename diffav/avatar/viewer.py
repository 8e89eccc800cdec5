"""A self-contained HTML viewer of an avatar folder: one page that carries the rigged GLB, the
segmentation texture and the viewer script (three.js r187, its GLTFLoader and OrbitControls,
bundled by ``tools/build_viewer.sh`` into ``diffav/assets/viewer/viewer.js``), so it opens from
``file://`` with no network and no server.

The page: orbit controls (drag to turn, wheel to zoom, right-drag to pan), a clip menu (the GLB's
animations: the walk, a ``--repose`` pose) with play / pause, and a texture / segmentation toggle.
``window.diffavViewer`` exposes its state to scripted checks (``ready``, ``clips``,
``play(name)``, ``time()``, ``frames``, ``error``).
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import numpy as np

from diffav.avatar.gltf import read_glb
from diffav.core.labels import GARMENT_LABELS
from diffav.errors import InputError
from diffav.io.atomic import write_bytes
from diffav.io.images import read_label_map
from diffav.paths import PACKAGE_DIR

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="diffav view">
<title>{title}</title>
<style>
  html, body {{ margin: 0; height: 100%; overflow: hidden; background: #9a9a9a; font: 14px system-ui, sans-serif; }}
  #view {{ display: block; width: 100vw; height: 100vh; }}
  #bar {{ position: fixed; left: 8px; top: 8px; display: flex; gap: 6px; align-items: center;
         background: rgba(255, 255, 255, 0.85); padding: 6px 8px; border-radius: 6px; }}
  #status {{ color: #333; }}
</style>
</head>
<body>
<canvas id="view"></canvas>
<div id="bar">
  <strong>{title}</strong>
  <select id="clip" aria-label="clip"><option value="">fitted pose</option></select>
  <button id="play">play</button>
  <button id="seg">segmentation</button>
  <span id="status">loading ...</span>
</div>
<script type="application/octet-stream" id="avatar-glb">{glb}</script>
<script type="text/plain" id="avatar-seg">{seg}</script>
<script>{script}</script>
</body>
</html>
"""


def viewer_script() -> str:
    """The vendored viewer bundle (three.js and the page's code), as text."""
    path = PACKAGE_DIR / "assets" / "viewer" / "viewer.js"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: the viewer script is missing ({exc.strerror or exc}); tools/build_viewer.sh builds it") from None


def segmentation_png(labels: np.ndarray) -> bytes:
    """(R, R) garment labels -> PNG bytes of their palette colours (:func:`diffav.uv.parts.label_colors`),
    background texels (0) filled with their nearest other label."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    from diffav.uv.parts import label_colors

    lab = np.asarray(labels)
    pal = label_colors(len(GARMENT_LABELS))
    if lab.ndim != 2 or lab.min() < 0 or lab.max() >= len(pal):
        raise ValueError(f"labels must be (R, R) in 0..{len(pal) - 1}")
    if (lab > 0).any():
        # Background texels (off the layout) take their nearest label: a viewer's texture lookup
        # at an island's border would show the background's black otherwise.
        _, (rows, cols) = distance_transform_edt(lab == 0, return_indices=True)
        lab = lab[rows, cols]
    ok, data = cv2.imencode(".png", np.ascontiguousarray(pal[lab][..., ::-1]))
    if not ok:
        raise OSError("could not encode the segmentation as PNG")
    return data.tobytes()


def viewer_html(glb: bytes, segmentation: np.ndarray | None = None, title: str = "avatar") -> str:
    """The viewer page of a GLB's bytes and, for the toggle, its (R, R) garment labels in the
    same UV layout (None: the toggle is off)."""
    # "</" cannot occur in base64 or in a data: URL, so neither can end its <script> early.
    seg = "" if segmentation is None else "data:image/png;base64," + base64.b64encode(segmentation_png(segmentation)).decode()
    script = viewer_script().replace("</script", "<\\/script")
    return _PAGE.format(title=html.escape(title), glb=base64.b64encode(glb).decode(), seg=seg, script=script)


def write_viewer(folder: str | Path, out: str | Path | None = None) -> Path:
    """Write the viewer page of an avatar folder (``avatar.glb``, and ``segmentation.png`` when
    there) to ``out`` (default ``FOLDER/viewer.html``), atomically.

    Raises:
        InputError: no such folder, no ``avatar.glb``, a file that is not a glTF binary, or a
            segmentation with labels outside the garment labels.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: avatar folder not found")
    glb_path = folder / "avatar.glb"
    if not glb_path.is_file():
        raise InputError(f"{folder}: no avatar.glb (an avatar folder is written by 'diffav avatar')")
    data = glb_path.read_bytes()
    try:
        gltf, _ = read_glb(data)
    except ValueError as exc:
        raise InputError(f"{glb_path}: {exc}") from None
    if not gltf.get("meshes"):
        raise InputError(f"{glb_path}: holds no mesh")
    seg = None
    seg_path = folder / "segmentation.png"
    if seg_path.is_file():
        seg = read_label_map(seg_path)
        if seg.min() < 0 or seg.max() >= len(GARMENT_LABELS):
            raise InputError(f"{seg_path}: label {int(seg.max())} outside 0..{len(GARMENT_LABELS) - 1} ({', '.join(GARMENT_LABELS)})")
    out = Path(out) if out is not None else folder / "viewer.html"
    return write_bytes(out, viewer_html(data, seg, folder.resolve().name or "avatar").encode("utf-8"))
