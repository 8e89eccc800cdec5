"""Meshes as the renderer sees them: :mod:`diffav.core.mesh` (pure numpy, so io/ can build them
without importing the renderer), and moving a mesh of a built scene."""

from __future__ import annotations

import numpy as np

from diffav.core.mesh import RenderMesh, SeamSplit, body_render_mesh, split_uv_seams  # noqa: F401  re-export


def set_vertex_positions(rs, name: str, vertices: np.ndarray, update: bool = True) -> None:
    """Move the render vertices (seams split, (V, 3) metres) of mesh ``name`` of a
    :class:`~diffav.render.scene.RenderScene`; Mitsuba's parameter keys stay inside render/.
    ``update=False`` leaves the scene update (a BVH rebuild) to the caller's next change."""
    key = f"{name}.vertex_positions"
    if key not in rs.params:
        raise KeyError(f"the scene has no mesh {name!r}")
    rs.params[key] = rs.mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    if update:
        rs.params.update()
