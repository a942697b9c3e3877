"""Render medial-axis point clouds (`medzone run --ma-points FILE.ply`) side
by side as a PNG: each panel shows the points projected along z (top view),
darker where they lie higher, with its label.

Usage (Debian's /usr/bin/python3 with python3-numpy and python3-pil):
    python3 docs/render_ma_points.py OUT.png LABEL=FILE.ply [LABEL=FILE.ply ...]

All panels share one scale and frame (the union of the clouds' x-y boxes).
"""
import sys

import numpy as np
from PIL import Image, ImageDraw

SIZE = 360


def read_ply(path):
    with open(path, "rb") as f:
        header = []
        while True:
            line = f.readline().decode("ascii").strip()
            header.append(line)
            if line == "end_header":
                break
        n = next(int(l.split()[2]) for l in header if l.startswith("element vertex"))
        props = [l.split()[2] for l in header if l.startswith("property float")]
        if "format binary_little_endian 1.0" not in header:
            sys.exit(f"{path}: expected a binary little-endian PLY")
        data = np.frombuffer(f.read(4 * len(props) * n), dtype="<f4").reshape(n, len(props))
    return {p: data[:, i] for i, p in enumerate(props)}


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out, items = sys.argv[1], [a.rsplit("=", 1) for a in sys.argv[2:]]
    clouds = [(label, read_ply(path)) for label, path in items]
    xs = np.concatenate([c["x"] for _, c in clouds])
    ys = np.concatenate([c["y"] for _, c in clouds])
    zs = np.concatenate([c["z"] for _, c in clouds])
    lo, hi = np.array([xs.min(), ys.min()]), np.array([xs.max(), ys.max()])
    scale = (SIZE - 20) / max(hi - lo)
    zlo, zhi = zs.min(), zs.max()
    img = Image.new("RGB", (SIZE * len(clouds), SIZE + 24), "white")
    draw = ImageDraw.Draw(img)
    for k, (label, c) in enumerate(clouds):
        x0 = k * SIZE
        draw.rectangle([x0, 0, x0 + SIZE - 1, SIZE - 1], outline=(200, 200, 200))
        order = np.argsort(c["z"])
        for i in order:
            px = x0 + 10 + (c["x"][i] - lo[0]) * scale
            py = SIZE - 10 - (c["y"][i] - lo[1]) * scale
            t = 0.0 if zhi == zlo else (c["z"][i] - zlo) / (zhi - zlo)
            col = tuple(int(v) for v in (200 - 170 * t, 40, 40 + 60 * t))
            draw.rectangle([px - 1, py - 1, px + 1, py + 1], fill=col)
        draw.text((x0 + 8, SIZE + 6), f"{label} ({len(c['x'])} points)", fill="black")
    img.save(out)


if __name__ == "__main__":
    main()
