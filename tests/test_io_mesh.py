"""diffav's one OBJ writer (diffav.io.mesh.write_obj): the exact text it writes, texture
coordinates indexed apart from the vertices, the material and texture beside it as a set, read
back by the mesh reader, and nothing left under a final name when a write fails."""

from __future__ import annotations

import numpy as np
import pytest

from diffav.io.mesh import load_meshes, obj_bytes, write_obj

# Two triangles over four vertices whose shared edge is a UV seam: five texture coordinates.
V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.25]])
F = np.array([[0, 1, 2], [0, 2, 3]])
T = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.6, 0.5], [0.6, 1.0]])
TF = np.array([[0, 1, 2], [0, 3, 4]])


def test_the_text_is_v_vt_and_separately_indexed_faces():
    assert obj_bytes(V, F, T, TF, comment="diffav test", mtl="m.mtl").decode() == (
        "# diffav test\nmtllib m.mtl\nusemtl m\n"
        "v 0.000000 0.000000 0.000000\nv 1.000000 0.000000 0.000000\nv 1.000000 1.000000 0.000000\nv 0.000000 1.000000 0.250000\n"
        "vt 0.000000 0.000000\nvt 0.500000 0.000000\nvt 0.500000 0.500000\nvt 0.600000 0.500000\nvt 0.600000 1.000000\n"
        "f 1/1 2/2 3/3\nf 1/1 3/4 4/5\n"
    )
    assert obj_bytes(V, F, T, TF, mtl="m.mtl", material="skin").decode().splitlines()[1:3] == ["mtllib m.mtl", "usemtl skin"]
    assert obj_bytes(V, F).decode().splitlines()[-2:] == ["f 1 2 3", "f 1 3 4"]  # no uv: plain faces
    assert "mtllib" not in obj_bytes(V, F, T, TF).decode()


def test_a_textured_obj_is_written_as_a_set_and_reads_back(tmp_path):
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:, 4:] = 200
    paths = write_obj(tmp_path / "thing.obj", V, F, T, TF, tex, comment="diffav test")
    assert list(paths) == ["png", "mtl", "obj"] and [p.name for p in paths.values()] == ["thing.png", "thing.mtl", "thing.obj"]
    assert (tmp_path / "thing.mtl").read_text() == "newmtl thing\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd thing.png\n"
    assert (tmp_path / "thing.obj").read_bytes() == obj_bytes(V, F, T, TF, comment="diffav test", mtl="thing.mtl")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thing.mtl", "thing.obj", "thing.png"]  # no temporary left
    (m,) = load_meshes(tmp_path / "thing.obj")
    assert m.texture is not None and m.texture.shape[:2] == (8, 8)
    # trimesh splits the seam's vertex; the corners are the ones written.
    np.testing.assert_allclose(np.unique(np.round(m.vertices, 6), axis=0), np.unique(V, axis=0))


def test_an_untextured_obj_names_no_material(tmp_path):
    paths = write_obj(tmp_path / "bare.obj", V, F, T, TF)
    assert list(paths) == ["obj"] and sorted(p.name for p in tmp_path.iterdir()) == ["bare.obj"]
    assert (tmp_path / "bare.obj").read_bytes() == obj_bytes(V, F, T, TF)
    with pytest.raises(ValueError, match="texture needs texture coordinates"):
        write_obj(tmp_path / "x.obj", V, F, texture8=np.zeros((2, 2, 3), np.uint8))


def test_a_failed_write_leaves_the_old_set_and_no_temporary(tmp_path, monkeypatch):
    import diffav.io.mesh as mesh

    tex = np.full((4, 4, 3), 90, np.uint8)
    write_obj(tmp_path / "a.obj", V, F, T, TF, tex)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def broken(target, data):
        raise OSError("disk full")

    monkeypatch.setattr(mesh, "write_bytes", broken)
    with pytest.raises(OSError, match="disk full"):
        write_obj(tmp_path / "a.obj", V * 2, F, T, TF, tex)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
