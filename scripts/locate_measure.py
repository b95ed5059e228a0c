#!/usr/bin/python3
"""Locate figures on the simulated cell: each sample part traced at its file's pose, then put
back and moved by SimMovePart, and located against that trace. The true pose comes from the
part file's origin and the move (p' = R p + o - R o + d); the daemon only has its touches.

    PYTHONPATH=build/python /usr/bin/python3 scripts/locate_measure.py build/daemon/contourd

Prints one row per move: the error of the located pose at the part's centroid (mm) and in
rotation (deg; modulo 90 for the square, whose quarter turns fit alike; none for the disc, whose
rotation nothing fixes), touches, method, duration (tracker clock), residual RMS and 1 sigma,
and the refusal of a different part."""
import json
import math
import os
import subprocess
import sys
import tempfile
import time

from contourd_client import Client

PARTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "sim", "parts")
MOVES = [(5, -5, 2), (-12, 8, -7), (18, 12, 12), (-25, -10, -16), (30, -20, 20), (-8, 30, -20)]


def truth(origin_mm, dx, dy, dth_deg):
    th = math.radians(dth_deg)
    ox, oy = origin_mm
    rx, ry = ox * math.cos(th) - oy * math.sin(th), ox * math.sin(th) + oy * math.cos(th)
    return ox - rx + dx, oy - ry + dy, dth_deg


def apply(pose, p):
    x, y, th = pose
    t = math.radians(th)
    return (p[0] * math.cos(t) - p[1] * math.sin(t) + x, p[0] * math.sin(t) + p[1] * math.cos(t) + y)


def centroid_table_mm(part):
    """The outline's vertex mean at the file's pose (table frame, mm)."""
    pts = part["outline"]
    cx = sum(p[0] for p in pts) / len(pts)
    cy = sum(p[1] for p in pts) / len(pts)
    return apply((part["pose"]["x_mm"], part["pose"]["y_mm"], part["pose"]["theta_deg"]), (cx, cy))


SYMMETRY_DEG = {"square-60": 90.0, "l-bracket": 360.0, "disc-40": None}


def clear_fault(c):
    from contour.v1 import api_pb2
    if c.status().activity == api_pb2.ACTIVITY_FAULT:
        c.acquire_control()
        c.reset_fault()


def trace(c, name):
    clear_fault(c)
    c.acquire_control()
    cid = c.request("start_trace", name=name).trace_started.contour_id
    while True:
        info = c.request("get_contour", id=cid, limit=1).contour.info
        if not info.in_progress:
            return info
        time.sleep(0.02)


def main():
    binary = sys.argv[1]
    d = tempfile.mkdtemp(prefix="locm-")
    sock = os.path.join(d, "api.sock")
    log = open(os.path.join(d, "log"), "w")
    proc = subprocess.Popen([binary, "--sim", "--sim-speed", "max", "--listen", "unix:" + sock,
                             "--db", os.path.join(d, "c.db")], stdout=log, stderr=log)
    try:
        for _ in range(200):
            if os.path.exists(sock):
                break
            time.sleep(0.05)
        c = Client("unix:" + sock)
        print(f"{'part':<10} {'move (mm, mm, deg)':>20} {'ok':>3} {'err mm':>7} {'err deg':>8} "
              f"{'touches':>7} {'method':>18} {'time s':>7} {'rms mm':>7} sigma x/y mm/deg")
        worst_mm = worst_deg = 0.0
        for name in ("square-60", "l-bracket", "disc-40"):
            path = os.path.join(PARTS, name + ".json")
            part = json.load(open(path))
            origin = (part["pose"]["x_mm"], part["pose"]["y_mm"])
            c.sim_place_part(path)
            ref = trace(c, name + "-ref")
            for dx, dy, dth in MOVES:
                clear_fault(c)
                c.sim_place_part(path)
                c.sim_move_part(dx, dy, dth)
                l = c.locate(ref.id, timeout_s=600)
                tx, ty, tth = truth(origin, dx, dy, dth)
                c0 = centroid_table_mm(part)
                a = apply((l.x_mm, l.y_mm, l.theta_deg), c0)
                b = apply((tx, ty, tth), c0)
                e_mm = math.hypot(a[0] - b[0], a[1] - b[1])
                sym = SYMMETRY_DEG[name]
                e_deg = float("nan") if sym is None else abs(
                    (l.theta_deg - tth + sym / 2) % sym - sym / 2)
                det = "" if l.theta_determined else " (theta reported free)"
                if l.ok:
                    worst_mm = max(worst_mm, e_mm)
                    if sym is not None:
                        worst_deg = max(worst_deg, e_deg)
                print(f"{name:<10} {f'{dx:+},{dy:+},{dth:+}':>20} {'yes' if l.ok else 'NO':>3} "
                      f"{e_mm:7.3f} {e_deg:8.3f} {len(l.touches):7d} {l.method:>18} "
                      f"{l.duration_s:7.1f} {l.residual_rms_mm:7.4f} "
                      f"{l.sigma_x_mm:.4f}/{l.sigma_y_mm:.4f}/{l.sigma_theta_deg:.4f}"
                      f" theta {l.theta_deg:.2f} (true {tth:.2f}){det}"
                      + ("" if l.ok else "  " + l.message))
        # A different part: the l-bracket's reference against the square.
        c.sim_place_part(os.path.join(PARTS, "l-bracket.json"))
        ref = trace(c, "l-bracket-ref2")
        c.sim_place_part(os.path.join(PARTS, "square-60.json"))
        l = c.locate(ref.id, timeout_s=600)
        print(f"square-60 against the l-bracket: {'LOCATED' if l.ok else 'refused'} after "
              f"{len(l.touches)} touches ({l.method}): {l.message}")
        print(f"worst pose error of the located: {worst_mm:.3f} mm, {worst_deg:.3f} deg")
    finally:
        proc.terminate()
        proc.wait()


if __name__ == "__main__":
    main()
