#!/usr/bin/env python3
"""Draws the demo food court as a ROS map_server map (map.pgm + map.yaml).

Run once; the output is committed. The layout constants here are the same ones
site.toml's [sim] section names (stall service points, seats, entrances).
16.0 m x 12.5 m = 200 m^2 at 0.05 m per pixel.
"""
import os

RES = 0.05
W_M, H_M = 16.0, 12.5
W, H = int(W_M / RES), int(H_M / RES)
FREE, OCC = 254, 0

img = [[FREE] * W for _ in range(H)]  # img[row][col], row 0 = top = max y


def fill(x0, y0, x1, y1, v=OCC):
    """Fills the map-frame rectangle [x0,x1] x [y0,y1] (metres)."""
    for py in range(H):
        y = (H - 1 - py + 0.5) * RES
        if not (y0 <= y <= y1):
            continue
        for px in range(W):
            x = (px + 0.5) * RES
            if x0 <= x <= x1:
                img[py][px] = v


# Outer walls, 0.15 m thick.
t = 0.15
fill(0, 0, W_M, t)
fill(0, H_M - t, W_M, H_M)
fill(0, 0, t, H_M)
fill(W_M - t, 0, W_M, H_M)
# Entrances: gaps in the south wall and the west wall.
fill(6.5, 0, 8.5, t, FREE)
fill(0, 4.0, t, 5.5, FREE)
# Five stalls along the north wall: counters 2.0 m wide, 1.2 m deep, with gaps.
for k in range(5):
    x0 = 0.8 + k * 3.0
    fill(x0, H_M - t - 1.2, x0 + 2.0, H_M - t)
# Tables: 3 rows x 4 columns of 0.9 m square tables, each with 4 chairs (0.35 m squares).
for r in range(3):
    for c in range(4):
        cx = 3.2 + c * 3.2
        cy = 2.6 + r * 2.4
        fill(cx - 0.45, cy - 0.45, cx + 0.45, cy + 0.45)
        for dx, dy in ((-0.75, 0), (0.75, 0), (0, -0.75), (0, 0.75)):
            # chairs are small obstacles beside the table
            fill(cx + dx - 0.17, cy + dy - 0.17, cx + dx + 0.17, cy + dy + 0.17)
# A pillar.
fill(14.0, 5.0, 14.5, 5.5)

here = os.path.dirname(os.path.abspath(__file__))
with open(os.path.join(here, "map.pgm"), "wb") as f:
    f.write(b"P5\n# proxemap foodcourt\n%d %d\n255\n" % (W, H))
    for row in img:
        f.write(bytes(row))
with open(os.path.join(here, "map.yaml"), "w") as f:
    f.write("image: map.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"
            "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
print("wrote map.pgm %dx%d" % (W, H))
