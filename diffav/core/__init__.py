"""The shared vocabulary at the bottom of diffav: garment labels, lights and framing, geometry
and colour helpers, image metrics. Nothing here imports another diffav package except
:mod:`diffav.errors`, so every layer above may use it."""
