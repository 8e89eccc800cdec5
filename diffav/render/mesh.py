"""Meshes as the renderer sees them: :mod:`diffav.core.mesh` (pure numpy, so io/ can build them
without importing the renderer)."""

from diffav.core.mesh import RenderMesh, SeamSplit, body_render_mesh, split_uv_seams  # noqa: F401  re-export
