#!/usr/bin/python3
"""A simulated cell with deviations drawn at random within the typical ranges (sim/README.md,
"Where the shipped values come from"), for measuring a calibration on cells nobody tuned it on.

    scripts/make_random_cell.py SEED [OUT.json]     # OUT.json absent: printed

The same seed gives the same cell. Ranges (uniform; typical.json lies inside them):
  stiffness_scale 0.7-1.3 per joint, probe_stiffness_scale 0.7-1.3,
  zero_offset_deg -0.1..0.1 (the wrist roll's too: it does not move the tip),
  origin_error_mm -0.5..0.5 per axis, tool_offset_error_mm -0.1..0.1 in x and y (z 0),
  tip_radius_error_mm 0..0.03, backlash_deg 0..0.02,
  force: gain error 1-2 % of either sign per axis, bias drift 0.15-0.25 N/min of either sign,
  warm-up drift 0.3-0.4 N of either sign, warm-up tau 120 s, walk 0.003 N/sqrt(s);
  torque limits those of typical.json (they are the arm's, not a deviation drawn here)."""
import json
import random
import sys

JOINTS = 5
TORQUE_LIMIT_NM = [3.0, 1.8, 3.0, 1.0, 0.5]


def signed(rng, lo, hi):
    return rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi)


def make_cell(seed):
    rng = random.Random(seed)
    joints = []
    for j in range(JOINTS):
        joints.append({
            "stiffness_scale": round(rng.uniform(0.7, 1.3), 3),
            "zero_offset_deg": round(rng.uniform(-0.1, 0.1), 4),
            "origin_error_mm": [round(rng.uniform(-0.5, 0.5), 3) for _ in range(3)],
            "backlash_deg": round(rng.uniform(0.0, 0.02), 4),
            "torque_limit_nm": TORQUE_LIMIT_NM[j],
        })
    return {
        "name": f"random-{seed}",
        "joints": joints,
        "probe_stiffness_scale": round(rng.uniform(0.7, 1.3), 3),
        "tool_offset_error_mm": [round(rng.uniform(-0.1, 0.1), 3), round(rng.uniform(-0.1, 0.1), 3),
                                 0.0],
        "tip_radius_error_mm": round(rng.uniform(0.0, 0.03), 4),
        "force": {
            "gain": [round(1.0 + signed(rng, 0.01, 0.02), 4) for _ in range(2)],
            "bias_drift_n_per_min": [round(signed(rng, 0.15, 0.25), 3) for _ in range(2)],
            "bias_walk_n_per_sqrt_s": 0.003,
            "warmup_drift_n": [round(signed(rng, 0.3, 0.4), 3) for _ in range(2)],
            "warmup_tau_s": 120,
        },
        "part": {"clamped": True},
    }


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit("usage: make_random_cell.py SEED [OUT.json]  (SEED: an integer, e.g. 1)")
    try:
        seed = int(sys.argv[1])
    except ValueError:
        sys.exit(f"make_random_cell.py: SEED is '{sys.argv[1]}', must be an integer, e.g. 1")
    text = json.dumps(make_cell(seed), indent=2) + "\n"
    if len(sys.argv) == 3:
        with open(sys.argv[2], "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
