"""Tiles `pbf preview` PNGs into one sheet (the README's docs/flow_scenes.png):

    .venv/bin/python benchmarks/flow_sheet.py OUT.png A.png B.png ...   (2 per row)

Needs the `plot` extra (Pillow comes with matplotlib)."""

import sys

from PIL import Image


def main() -> None:
    out, paths = sys.argv[1], sys.argv[2:]
    images = [Image.open(p).convert("RGB") for p in paths]
    w, h = max(i.width for i in images), max(i.height for i in images)
    cols = 2
    rows = -(-len(images) // cols)
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    for k, im in enumerate(images):
        sheet.paste(im, ((k % cols) * w, (k // cols) * h))
    sheet.save(out, optimize=True)


if __name__ == "__main__":
    main()
