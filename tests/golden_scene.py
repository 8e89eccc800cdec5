"""The small scene behind the golden-image tests, and the command that rewrites its references:

    .venv/bin/python tests/golden_scene.py --write

Rewrite only when a change to the renders is intended, and look at the PNGs it writes first.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).parent / "golden" / "body_front_64.exr"
RES = 64
SPP = 256


def render_golden_scene() -> dict[str, np.ndarray]:
    """Every pass of the default body in its procedural outfit, seen from the front at 64 px."""
    import diffav
    from diffav.render.camera import RigConfig, orbit_rig
    from diffav.render.outputs import exr_channels
    from diffav.render.passes import PASSES, render_rgb, render_surface
    from diffav.render.scene import RenderScene, RenderSettings, load_preset
    from diffav.render_job import default_body_meshes

    diffav.set_backend()
    meshes, _ = default_body_meshes(texture_res=256, seed=0)
    lo, hi = meshes[0].vertices.min(0), meshes[0].vertices.max(0)
    rig = RigConfig(target=tuple(((lo + hi) / 2).tolist()), subject_height=float(hi[1] - lo[1]), elevation=0.1)
    cam = orbit_rig(8, RES, RES, rig)[1]  # a three-quarter view shows front and side
    rs = RenderScene(meshes, cam, load_preset("studio"), RenderSettings(spp=SPP))
    return exr_channels(render_rgb(rs, seed=0), render_surface(rs), PASSES)


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit(__doc__)
    from diffav.io.images import write_exr, write_png

    ch = render_golden_scene()
    GOLDEN.parent.mkdir(exist_ok=True)
    write_exr(GOLDEN, ch)
    rgb = np.stack([ch["R"], ch["G"], ch["B"]], -1)
    from diffav.io.images import linear_to_srgb

    write_png(GOLDEN.with_suffix(".png"), linear_to_srgb(rgb))
    print(f"wrote {GOLDEN} with channels {sorted(ch)}")
