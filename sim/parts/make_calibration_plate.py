#!/usr/bin/env python3
"""Writes calibration-plate.json: seven discs and a straight bar on one dowel-pinned plate.

Each disc is a regular polygon with its vertices on a circle of radius DISC_RADIUS_MM about its
own origin, placed by "at"; its flat facets lie at most DISC_RADIUS_MM * (1 - cos(pi / N)) inside
the circle. Run from anywhere: python3 sim/parts/make_calibration_plate.py
"""
import json
import math
import pathlib
import re

DISC_RADIUS_MM = 12.0
DISC_VERTICES = 256
DISC_CENTRES_MM = [(95.0, 95.0), (-95.0, 95.0), (-95.0, -95.0), (95.0, -95.0)]
BAR_LENGTH_MM, BAR_WIDTH_MM = 120.0, 12.0
BAR_CENTRE_MM = (0.0, -120.0)
# Discs inside the square, where parts are traced: without them the fit sees the arm only at
# the plate's edge and extrapolates to its middle. After the bar, so the first five keep their
# indices.
INNER_DISC_CENTRES_MM = [(0.0, 0.0), (-95.0, 0.0), (95.0, 0.0)]
HEIGHT_MM = 20.0


def disc():
    return [[round(DISC_RADIUS_MM * math.cos(2 * math.pi * k / DISC_VERTICES), 6),
             round(DISC_RADIUS_MM * math.sin(2 * math.pi * k / DISC_VERTICES), 6)]
            for k in range(DISC_VERTICES)]


def bar():
    hx, hy = BAR_LENGTH_MM / 2, BAR_WIDTH_MM / 2
    return [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]


def solid(outline, at):
    return {"outline": outline, "height_mm": HEIGHT_MM,
            "at": {"x_mm": at[0], "y_mm": at[1], "theta_deg": 0.0}}


def main():
    plate = {
        "name": "calibration-plate",
        "units": "mm",
        "solids": [solid(disc(), c) for c in DISC_CENTRES_MM] + [solid(bar(), BAR_CENTRE_MM)] +
                  [solid(disc(), c) for c in INNER_DISC_CENTRES_MM],
        "pose": {"x_mm": 0.0, "y_mm": 0.0, "theta_deg": 0.0},
    }
    # One vertex per line keeps the file readable and its diffs small.
    text = re.sub(r"\[\s+(-?[0-9.e+-]+),\s+(-?[0-9.e+-]+)\s+\]", r"[\1, \2]",
                  json.dumps(plate, indent=1))
    path = pathlib.Path(__file__).with_name("calibration-plate.json")
    path.write_text(text + "\n")
    sag = DISC_RADIUS_MM * (1 - math.cos(math.pi / DISC_VERTICES))
    print(f"wrote {path}: facets at most {sag:.6f} mm inside the {DISC_RADIUS_MM} mm circle")


if __name__ == "__main__":
    main()
