"""Render a z slice of medzone output files side by side as a PNG.

Usage (Debian's interpreter, which has pyopenvdb; needs python3-pil):
    /usr/bin/python3 docs/render_slices.py OUT.png K FILE.vdb [FILE.vdb ...]

K is the index of the slice (z = K * voxel size).

Colours: white outside the solid, grey the solid (grid `df` <= 0), blue the
medial zone (grid `mz` <= 0), dark red the medial axis (active `ma` voxels).
Each panel is labelled with the file's gamma (grid metadata `medzone_gamma`).
"""
import sys

import numpy as np
import pyopenvdb as vdb
from PIL import Image, ImageDraw

SCALE = 3


def dense_slice(grid, lo, hi, k):
    arr = np.zeros((hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, 1), dtype=np.float32)
    grid.copyToArray(arr, ijk=(lo[0], lo[1], k))
    return arr[:, :, 0]


def panel(path, k):
    grids = {g.name: g for g in vdb.readAll(path)[0]}
    df, mz, ma = grids["df"], grids["mz"], grids["ma"]
    lo, hi = df.evalActiveVoxelBoundingBox()
    solid = dense_slice(df, lo, hi, k) <= 0
    zone = dense_slice(mz, lo, hi, k) <= 0
    axis = dense_slice(ma, lo, hi, k) > 0
    img = np.full(solid.shape + (3,), 255, dtype=np.uint8)
    img[solid] = (200, 200, 200)
    img[zone] = (70, 130, 180)
    img[axis] = (140, 20, 20)
    # x to the right, y up.
    img = np.flipud(np.transpose(img, (1, 0, 2)))
    im = Image.fromarray(img).resize((img.shape[1] * SCALE, img.shape[0] * SCALE), Image.NEAREST)
    gamma = mz.metadata.get("medzone_gamma", float("nan"))
    ImageDraw.Draw(im).text((6, 6), "gamma = %.2f" % gamma, fill=(0, 0, 0))
    return im


def main():
    out, k, files = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    panels = [panel(f, k) for f in files]
    w = sum(p.width for p in panels) + 8 * (len(panels) - 1)
    h = max(p.height for p in panels)
    sheet = Image.new("RGB", (w, h), (255, 255, 255))
    x = 0
    for p in panels:
        sheet.paste(p, (x, 0))
        x += p.width + 8
    sheet.save(out)


if __name__ == "__main__":
    main()
