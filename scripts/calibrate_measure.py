#!/usr/bin/python3
"""Calibration figures on the simulated cell: for each cell file, a daemon on that cell traces the
sample parts with the nominal model, calibrates on the calibration plate, then traces them again
with the calibration active. The truth (stiffness scales, zero offsets) is read here from the cell
file and the nominal stiffnesses from the record; the daemon only has its touches. The traces are
scored against the part files' outlines here (distance of each point to the true outline).

    PYTHONPATH=build/python /usr/bin/python3 scripts/calibrate_measure.py build/daemon/contourd \
        [sim/cells/typical.json sim/cells/worn.json ...] [--param name=value ...] [--away] \
        [--no-trace]

--away also traces the square placed off the centre (two poses near the reach's corners, away
from where the plate's discs are); --no-trace only calibrates (identification figures, fast);
--dump DIR writes each trace's points and true outline to DIR/CELL/PART-TAG.json.
Random cells: scripts/make_random_cell.py SEED OUT.json.

Prints per cell: identified against true stiffness and zero offset per joint (with sigma and what
the report calls unidentifiable), residuals, condition number, touches, simulated duration, and
the RMS / max of each sample part before and after."""
import json
import math
import os
import subprocess
import sys
import tempfile
import time

from contourd_client import Client

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
PARTS = os.path.join(ROOT, "sim", "parts")
PLATE = os.path.join(PARTS, "calibration-plate.json")
SAMPLES = ("square-60", "l-bracket", "disc-40")
# Generated placements away from the table centre: (name, source part, x_mm, y_mm, theta_deg).
AWAY = (("square-ne", "square-60", 60.0, 50.0, 20.0), ("square-sw", "square-60", -60.0, -55.0, -35.0))


def outline_mm(path):
    """The part's outline in the table frame, mm (a one-outline file with a pose)."""
    part = json.load(open(path))
    pose = part.get("pose", {})
    x0, y0, th = pose.get("x_mm", 0.0), pose.get("y_mm", 0.0), math.radians(pose.get("theta_deg", 0.0))
    scale = 1000.0 if part.get("units") == "m" else 1.0
    out = []
    for px, py in part["outline"]:
        px, py = px * scale, py * scale
        out.append((px * math.cos(th) - py * math.sin(th) + x0, px * math.sin(th) + py * math.cos(th) + y0))
    return out


def seg_dist(p, a, b):
    dx, dy = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def score(points, poly):
    d = [min(seg_dist(p, poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly)))
         for p in points]
    if not d:
        return float("nan"), float("nan"), (float("nan"), float("nan"))
    worst = max(range(len(d)), key=lambda i: d[i])
    return math.sqrt(sum(x * x for x in d) / len(d)), max(d), points[worst]


def wait_idle(c, what, timeout_s=900):
    from contour.v1 import api_pb2
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if c.status().activity in (api_pb2.ACTIVITY_IDLE, api_pb2.ACTIVITY_FAULT):
            return
        time.sleep(0.05)
    raise RuntimeError(what + " did not end")


def trace_points(c, name):
    from contour.v1 import api_pb2
    if c.status().activity == api_pb2.ACTIVITY_FAULT:
        c.reset_fault()
    cid = c.request("start_trace", name=name).trace_started.contour_id
    while c.request("get_contour", id=cid, limit=1).contour.info.in_progress:
        time.sleep(0.05)
    pts, offset = [], 0
    while True:
        got = c.request("get_contour", id=cid, offset=offset, limit=5000).contour
        pts += [(p.x_mm, p.y_mm) for p in got.points]
        offset += len(got.points)
        if len(got.points) < 5000:
            return pts


def placed_parts(away, tmpdir):
    """(name, path) of the parts to trace: the samples, and with `away` the generated placements."""
    out = [(n, os.path.join(PARTS, n + ".json")) for n in SAMPLES]
    for name, src, x, y, th in (AWAY if away else ()):
        part = json.load(open(os.path.join(PARTS, src + ".json")))
        part["name"] = name
        part["pose"] = {"x_mm": x, "y_mm": y, "theta_deg": th}
        path = os.path.join(tmpdir, name + ".json")
        json.dump(part, open(path, "w"))
        out.append((name, path))
    return out


def trace_all(c, tag, parts, dump=None):
    out = {}
    for name, path in parts:
        c.sim_place_part(path)
        pts = trace_points(c, f"{name}-{tag}")
        out[name] = score(pts, outline_mm(path))
        if dump:
            json.dump({"points_mm": pts, "outline_mm": outline_mm(path)},
                      open(os.path.join(dump, f"{name}-{tag}.json"), "w"))
    return out


def calibrate(c, params):
    from contour.v1 import api_pb2
    if c.status().activity == api_pb2.ACTIVITY_FAULT:
        c.reset_fault()
    text = open(PLATE).read()
    r = c.request("calibrate", artefact_json=text, artefact_name="calibration-plate.json",
                  params=params)
    if not r.HasField("calibrate_started"):
        raise RuntimeError(str(r))
    cid = r.calibrate_started.calibration_id
    while True:
        cal = c.request("get_calibration", id=cid).calibration
        if cal.done:
            return cal
        time.sleep(0.1)


def run_cell(binary, cell_path, params, parts, dump=None):
    d = tempfile.mkdtemp(prefix="calm-")
    sock = os.path.join(d, "api.sock")
    log = open(os.path.join(d, "log"), "w")
    proc = subprocess.Popen([binary, "--sim", "--sim-speed", "max", "--cell", cell_path,
                             "--listen", "unix:" + sock, "--db", os.path.join(d, "c.db")],
                            stdout=log, stderr=log)
    try:
        for _ in range(200):
            if os.path.exists(sock):
                break
            time.sleep(0.05)
        c = Client("unix:" + sock)
        c.acquire_control()
        before = trace_all(c, "nominal", parts, dump)
        c.sim_place_part(PLATE)
        cal = calibrate(c, params)
        after = trace_all(c, "calibrated", parts, dump) if cal.ok else {}
        return cal, before, after
    finally:
        proc.terminate()
        proc.wait()


def main():
    args = sys.argv[1:]
    binary = args.pop(0)
    params, cells, away, trace, dump_root = {}, [], False, True, None
    while args:
        a = args.pop(0)
        if a == "--away":
            away = True
        elif a == "--no-trace":
            trace = False
        elif a == "--dump":
            dump_root = args.pop(0)
        elif a == "--param":
            k, v = args.pop(0).split("=", 1)
            params[k] = float(v)
        else:
            cells.append(a)
    if not cells:
        cells = [os.path.join(ROOT, "sim", "cells", n + ".json") for n in ("typical", "worn")]
    parts = placed_parts(away, tempfile.mkdtemp(prefix="calm-parts-")) if trace else []
    for cell_path in cells:
        cell = json.load(open(cell_path))
        dump = None
        if dump_root:
            dump = os.path.join(dump_root, os.path.splitext(os.path.basename(cell_path))[0])
            os.makedirs(dump, exist_ok=True)
        cal, before, after = run_cell(binary, cell_path, params, parts, dump)
        print(f"== {os.path.basename(cell_path)}: {'ok' if cal.ok else 'REFUSED'}: {cal.message}")
        un = set(cal.unidentifiable)
        print(f"{'joint':>5} {'k true':>8} {'k ident':>8} {'sigma':>7} {'err %':>6}  "
              f"{'zero true':>9} {'zero ident':>10} (deg)")
        for j, cj in enumerate(cell.get("joints", [])):
            k0 = cal.nominal_stiffness_n_m_per_rad[j] if j < len(cal.nominal_stiffness_n_m_per_rad) else float("nan")
            kt = k0 * cj.get("stiffness_scale", 1.0)
            ki = cal.stiffness_n_m_per_rad[j] if j < len(cal.stiffness_n_m_per_rad) else float("nan")
            sg = cal.stiffness_sigma[j] if j < len(cal.stiffness_sigma) else float("nan")
            zi = cal.zero_offset_deg[j] if j < len(cal.zero_offset_deg) else float("nan")
            mark_k = " (unidentifiable)" if f"stiffness_j{j + 1}" in un else ""
            mark_z = " (unidentifiable)" if f"zero_offset_j{j + 1}" in un else ""
            print(f"{j + 1:>5} {kt:8.0f} {ki:8.0f} {sg:7.0f} {100 * (ki - kt) / kt:6.1f}{mark_k:<17}"
                  f" {cj.get('zero_offset_deg', 0.0):9.3f} {zi:10.3f}{mark_z}")
        kp0 = cal.nominal_probe_stiffness_n_per_m
        kpt = kp0 * cell.get("probe_stiffness_scale", 1.0)
        kpi = cal.probe_stiffness_n_per_m
        mark = " (unidentifiable)" if "probe_stiffness" in un else ""
        print(f"probe {kpt:8.0f} {kpi:8.0f} {cal.probe_stiffness_sigma:7.0f} "
              f"{100 * (kpi - kpt) / kpt:6.1f}{mark}")
        for name, s in zip(cal.compliance_sum_names, cal.compliance_sum):
            print(f"  sum {name}: {s:.3e} m/N")
        bands = [f"{cj.get('backlash_deg', 0.0):.3f}/"
                 f"{cal.dead_band_deg[j] if j < len(cal.dead_band_deg) else float('nan'):.3f}"
                 for j, cj in enumerate(cell.get("joints", []))]
        print("dead band deg, true/identified per joint: " + ", ".join(bands))
        print(f"residual {cal.residual_before_mm:.4f} -> {cal.residual_after_mm:.4f} mm, condition "
              f"{cal.condition_number:.3g}, {cal.touches} touches, {cal.readings} readings, "
              f"{cal.duration_s:.1f} s simulated")
        nan = (float("nan"), float("nan"), (float("nan"), float("nan")))
        for name, _ in parts:
            b = before.get(name, nan)
            a = after.get(name, nan)
            print(f"  {name:<10} RMS / max: nominal {b[0]:.3f} / {b[1]:.3f} mm, calibrated "
                  f"{a[0]:.3f} / {a[1]:.3f} mm (worst at {a[2][0]:.1f}, {a[2][1]:.1f} mm)")


if __name__ == "__main__":
    main()
