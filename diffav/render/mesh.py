"""Moving a mesh of a built scene. The meshes themselves (RenderMesh, seams) are
:mod:`diffav.core.mesh`: pure numpy, so io/ can build them without importing the renderer."""

from __future__ import annotations

import numpy as np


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
