"""``diffav view``: one self-contained page that carries the avatar's GLB byte for byte, its
segmentation and the vendored viewer script, fetches nothing, and refuses a bad folder in one
line (exit 2) without writing anything."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from diffav.avatar.gltf import GLBBuilder, read_glb


def _folder(tmp_path, labels=None):
    """A folder with a tiny (one-triangle) GLB and, if given, a segmentation label map."""
    import cv2

    g = GLBBuilder()
    acc = g.accessor(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), 34962, bounds=True)
    g.gltf["scene"] = g.add("scenes", {"nodes": [g.add("nodes", {"mesh": g.add("meshes", {"primitives": [{"attributes": {"POSITION": acc}}]})})]})
    folder = tmp_path / "av"
    folder.mkdir()
    (folder / "avatar.glb").write_bytes(g.glb())
    if labels is not None:
        cv2.imwrite(str(folder / "segmentation.png"), np.asarray(labels, np.uint8))
    return folder


def _script(html: str, name: str) -> str:
    return re.search(rf'<script[^>]*id="{name}">(.*?)</script>', html, re.DOTALL).group(1)


def test_page_carries_the_glb_and_fetches_nothing(tmp_path):
    from diffav.cli.view_cmd import main

    labels = np.zeros((16, 16), np.uint8)
    labels[4:12, 4:12] = 4
    folder = _folder(tmp_path, labels)
    assert main([str(folder)]) == 0
    html = (folder / "viewer.html").read_text()
    assert base64.b64decode(_script(html, "avatar-glb")) == (folder / "avatar.glb").read_bytes()
    seg = _script(html, "avatar-seg")
    assert seg.startswith("data:image/png;base64,")
    import cv2

    from diffav.uv.parts import label_colors

    rgb = cv2.imdecode(np.frombuffer(base64.b64decode(seg.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(rgb, label_colors(7)[np.full_like(labels, 4)])  # background filled from the island
    # Self-contained: no script, stylesheet or image loaded from anywhere, three.js inlined.
    assert not re.search(r"<(script|link|img)[^>]*\b(src|href)=", html)
    assert "diffav viewer; three.js r187" in html and "GLTFLoader" not in html.split("<script>", 1)[0]
    assert html.count("</script>") == html.count("<script")
    read_glb(base64.b64decode(_script(html, "avatar-glb")))


def test_out_option_and_no_segmentation(tmp_path):
    from diffav.avatar.viewer import write_viewer

    folder = _folder(tmp_path)
    out = write_viewer(folder, tmp_path / "page.html")
    assert out == tmp_path / "page.html" and _script(out.read_text(), "avatar-seg") == ""
    assert not (folder / "viewer.html").exists()


@pytest.mark.parametrize("case, message", [
    ("missing", "avatar folder not found"),
    ("no_glb", "no avatar.glb"),
    ("not_glb", "not a glTF 2.0 binary"),
    ("bad_labels", "outside 0..6"),
])
def test_bad_folder_is_one_line(tmp_path, capsys, case, message):
    from diffav.cli.view_cmd import main

    folder = tmp_path / "av"
    if case != "missing":
        folder = _folder(tmp_path, np.full((4, 4), 9) if case == "bad_labels" else None)
        if case == "no_glb":
            (folder / "avatar.glb").unlink()
        if case == "not_glb":
            (folder / "avatar.glb").write_bytes(b"solid not a glb at all")
    assert main([str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (folder / "viewer.html").exists()
