"""Builds docs/demo.png for the README from a `make demo` output folder.

    .venv/bin/python eval/readme_figure.py demo_out docs/demo.png
"""

import sys
from pathlib import Path

import numpy as np

from diffav.io.images import read_image, write_png
from diffav.render.outputs import contact_sheet


def main(src="demo_out", dst="docs/demo.png"):
    views = Path(src) / "views"
    names = sorted(p.name[: -len("_rgb.png")] for p in views.glob("*_rgb.png"))
    pick = [names[i * len(names) // 4] for i in range(4)]
    tiles, labels = [], []
    for n in pick:
        tiles.append(read_image(views / f"{n}_rgb.png"))
        labels.append(n)
    for p in ("uv", "part", "segmentation", "normal"):
        tiles.append(read_image(views / f"{names[1]}_{p}.png"))
        labels.append(p)
    tiles = [(t[..., :3] * 255 + 0.5).astype(np.uint8) for t in tiles]
    write_png(dst, contact_sheet(tiles, columns=8, labels=labels, tile=200))
    print(f"wrote {dst}")


if __name__ == "__main__":
    main(*sys.argv[1:])
