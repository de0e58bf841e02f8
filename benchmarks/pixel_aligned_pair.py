#!/usr/bin/env python3
"""Writes two pixel-aligned binary PLY clouds for `retrofit eval --metric nn --align sim3`:
GT.ply (N seeded points on the floor and two walls of a 6 x 5 x 2.8 m room) and RECON.ply (the
i-th GT point moved by a known Sim(3), scale 0.8, plus 3 mm uniform noise). No dependencies.

    python3 benchmarks/pixel_aligned_pair.py N GT.ply RECON.ply
"""
import math
import random
import sys
from array import array


def header(n):
    return (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    ).encode()


def main():
    n, gt_path, rec_path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    rng = random.Random(7)
    s, a = 0.8, 0.4
    c, si = math.cos(a), math.sin(a)
    gt, rec = array("f"), array("f")
    for i in range(n):
        k, u, v = i % 3, rng.random(), rng.random()
        p = ((6 * u, 5 * v, 0.0), (6 * u, 0.0, 2.8 * v), (0.0, 5 * u, 2.8 * v))[k]
        gt.extend(p)
        x, y, z = p
        q = (s * (c * x - si * y) + 1.0, s * (si * x + c * y) - 2.0, s * z + 0.5)
        rec.extend(q[j] + 0.006 * (rng.random() - 0.5) for j in range(3))
    for path, data in ((gt_path, gt), (rec_path, rec)):
        if sys.byteorder != "little":
            data.byteswap()
        with open(path, "wb") as f:
            f.write(header(n))
            data.tofile(f)


if __name__ == "__main__":
    main()
