#!/usr/bin/python3
"""scripts/bench's measuring and reporting half. Run by scripts/bench after the build;
/usr/bin/python3 (it imports the generated protobuf modules and the contourd_client package).

    run_bench.py --build BUILD --out OUT [--quick | --smoke]

Every figure comes from the programs users run: contourd --sim (through its real socket API, with
the Python client), contourctl's CSV format, contour-sim score, and the bench programs in
BUILD/bin. Writes OUT/report.md and OUT/report.json and prints the Markdown.
"""

import argparse
import datetime
import glob
import json
import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The targets the report holds the figures to.
TARGET_VT_MM_S = 25.0
TARGET_SPEEDUP = 10.0
TARGET_RMS_MM = 0.25
TARGET_COMP_OVER_RAW = 1.0 / 3.0
TARGET_REPLAY_RATIO = 0.2
TARGET_PATH_REPLAY_RATIO = 0.5  # a path replay over the continuous trace it replays (issue 17)
TARGET_API_FLOOR_RATIO = 3.0
TARGET_LOCKSTEP_RT = 20.0
# Issue 17's tracing targets, checked on the speed sweep's row at the tracker's default set speed.
TARGET_SWEEP_SPEED_MM_S = 80.0           # square-60, l-bracket
TARGET_SWEEP_SPEED_CONCAVE_MM_S = 40.0   # parts with many concave vertices
TARGET_SWEEP_SPEEDUP = 15.0              # over the stepwise trace's tracing time
TARGET_SWEEP_RMS_MM = 0.12
TARGET_SWEEP_RMS_OVER_STEPWISE_MM = 0.03
F_SAFETY_N = 25.0                        # [safety] f_safety_n's default
TARGET_LOCATE_MM = 0.1
TARGET_LOCATE_DEG = 0.1
TARGET_LOCATE_TOUCHES = 8
TARGET_CONTACT_RATIO = 0.5
TARGET_CONTACT_RMS_MM = 0.15
TARGET_BUMP_PLACE_MM = 1.5
TARGET_BUMP_HEIGHT_MM = 0.1
SIMILAR_TOLERANCE_MM = 0.25


def log(*a):
    print("[bench %s]" % time.strftime("%H:%M:%S"), *a, file=sys.stderr, flush=True)


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def proc_status(pid):
    """VmRSS and VmHWM of a process in kB."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    k, v = line.split(":", 1)
                    out[k] = int(v.split()[0])
    except OSError:
        pass
    return out


def loadavg():
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def machine():
    model = "unknown"
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    try:
        commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
    except OSError:
        commit, dirty = "unknown", ""
    return {"cores": os.cpu_count(), "cpu_model": model, "commit": commit,
            "working_tree_modified": bool(dirty),
            "date_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
            "kernel": os.uname().release}


def part_start_mm(path):
    """The approach start contour-sim trace uses: 110 mm left of the table centre at the height of
    the placed part's area centroid, heading +x."""
    with open(path) as f:
        p = json.load(f)
    scale = {"mm": 1.0, "m": 1000.0}.get(p.get("units", "mm"), 1.0)
    pose = p.get("pose", {})
    th = math.radians(pose.get("theta_deg", 0.0))
    px, py = pose.get("x_mm", 0.0), pose.get("y_mm", 0.0)
    pts = [(math.cos(th) * x * scale - math.sin(th) * y * scale + px,
            math.sin(th) * x * scale + math.cos(th) * y * scale + py) for x, y in p["outline"]]
    a = cy = 0.0
    for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1]):
        c = x0 * y1 - x1 * y0
        a += c
        cy += (y0 + y1) * c
    cy = cy / (3.0 * a) if abs(a) > 1e-12 else sum(y for _, y in pts) / len(pts)
    return (-110.0, cy)


class Daemon:
    """contourd --sim on a temporary socket (and optionally a loopback TCP port)."""

    def __init__(self, build, workdir, name, part, speed, tcp=False, db=None, config=None):
        self.build = build
        self.dir = os.path.join(workdir, name)
        os.makedirs(self.dir, exist_ok=True)
        self.sock = os.path.join(self.dir, "api.sock")
        self.unix = "unix:" + self.sock
        self.db = db or os.path.join(self.dir, "contours.db")
        self.tcp = f"tcp:127.0.0.1:{free_port()}" if tcp else None
        cmd = [os.path.join(build, "bin", "contourd"), "--sim", "--sim-speed", str(speed), "--object", part,
               "--listen", self.unix, "--db", self.db, "--log-level", "warn"]
        if config:
            path = os.path.join(self.dir, "contourd.toml")
            with open(path, "w") as f:
                f.write(config)
            cmd[1:1] = ["--config", path]
        if self.tcp:
            # TCP needs a token file; the status load (GetStatus/Subscribe) goes without one.
            token = os.path.join(self.dir, "operator.token")
            fd = os.open(token, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.write(fd, (os.urandom(24).hex() + "\n").encode())
            os.close(fd)
            cmd += ["--listen", self.tcp, "--operator-token-file", token, "--allow-unauthenticated-status"]
        self.log_path = os.path.join(self.dir, "contourd.log")
        self.log = open(self.log_path, "w")
        env = dict(os.environ)
        env.pop("NOTIFY_SOCKET", None)
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env)
        self.pid = self.proc.pid
        deadline = time.monotonic() + 30
        from contourd_client import Client
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"contourd exited with {self.proc.returncode}: see {self.log_path}")
            if os.path.exists(self.sock):
                try:
                    with Client(self.unix, timeout=5) as c:
                        c.status()
                    break
                except Exception:
                    pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"contourd did not come up in 30 s: see {self.log_path}")
            time.sleep(0.05)

    def client(self, timeout=30):
        from contourd_client import Client
        return Client(self.unix, timeout=timeout)

    def memory(self):
        return proc_status(self.pid)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode


def run_json(cmd, timeout=600):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()[-500:]}")
    try:
        return json.loads(r.stdout)
    except json.JSONDecodeError:
        pass
    # The last JSON line (libraries may log to stdout before it).
    lines = [l for l in r.stdout.splitlines() if l.startswith("{")]
    if not lines:
        raise RuntimeError(f"{' '.join(cmd)} printed no JSON: {r.stdout[-300:]}")
    return json.loads(lines[-1])


def csv_path_mm(csv_path, raw):
    """Path length along the points of a contour CSV (contourctl's format), mm."""
    xs = []
    with open(csv_path) as f:
        header = f.readline().strip().split(",")
        ix = header.index("raw_x_mm" if raw else "x_mm")
        for line in f:
            v = line.split(",")
            xs.append((float(v[ix]), float(v[ix + 1])))
    return sum(math.dist(a, b) for a, b in zip(xs, xs[1:]))


# ------------------------------------------------------------------------------------------------
# 1, 2, 6a: traces and replays through the daemon at --sim-speed max


def trace_once(d, part_path, mode, band):
    from contour.v1 import api_pb2 as api
    c = d.client()
    phases = {}  # phase name -> first tracker time it was entered
    in_band = samples = 0
    c.request("subscribe", rate_hz=200.0, events=True)
    c.acquire_control()
    t_wall0 = time.monotonic()
    started = c.start_trace(name=f"bench-{os.path.basename(part_path)[:-5]}-{mode}", mode=mode,
                            start_mm=part_start_mm(part_path), heading_deg=0.0)
    c.release_control()
    cid = started.contour_id
    t_wall_end = None
    peak = {}
    end_phase = None
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline:
        msg = c.next_push(1.0)
        if msg is None:
            info = c.get_contour(cid, limit=1).info
            if not info.in_progress and end_phase:
                break
            continue
        kind = msg.WhichOneof("kind")
        if kind == "event":
            e = msg.event
            name = api.Phase.Name(e.phase)[6:].lower()
            phases.setdefault(name, e.tracker_time_s)
            if e.phase in (api.PHASE_DONE, api.PHASE_FAULT, api.PHASE_IDLE) and "initialise" in phases:
                end_phase = name
                t_wall_end = time.monotonic()
                break
        elif kind == "status_update":
            s = msg.status_update
            if s.phase == api.PHASE_TRACE:
                samples += 1
                f = math.hypot(s.force_x_n, s.force_y_n)
                in_band += band[0] <= f <= band[1]
    m = d.memory()
    peak = m
    # Wait for the store to finish the contour.
    for _ in range(600):
        info = c.get_contour(cid, limit=1).info
        if not info.in_progress:
            break
        time.sleep(0.05)
    c.request("unsubscribe")
    csv = os.path.join(d.dir, f"contour-{cid}.csv")
    n_points = c.export_csv(cid, csv)
    c.close()
    with open(csv) as f:
        joints = sum(1 for h in f.readline().strip().split(",") if h.startswith("q"))
    t0 = phases.get("initialise", 0.0)
    t_trace0 = phases.get("trace")
    t_trace1 = None
    for name in ("closed", "retreat", "done", "fault"):
        if name in phases and t_trace0 is not None and phases[name] >= t_trace0:
            t_trace1 = phases[name] if t_trace1 is None else min(t_trace1, phases[name])
    t_end = max(phases.values()) if phases else 0.0
    return {
        "contour_id": cid, "closed": info.closed, "complete": info.complete,
        "fault": api.Fault.Name(info.fault)[6:], "fault_message": info.fault_message,
        "end_phase": end_phase, "points": n_points,
        "approach_s": (phases["acquire"] - t0) if "acquire" in phases else None,
        "trace_s": (t_trace1 - t_trace0) if (t_trace0 is not None and t_trace1 is not None) else None,
        "sim_total_s": t_end - t0,
        "wall_s": (t_wall_end or time.monotonic()) - t_wall0,
        "in_band_share": in_band / samples if samples else None, "band_samples": samples,
        "csv": csv, "phases": phases, "memory_kb": peak, "joints": joints,
    }


def ensure_idle(d, timeout_s=60):
    """Leaves a fault (ResetFault) and waits until the tracker is idle."""
    from contour.v1 import api_pb2 as api
    with d.client() as c:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = c.status()
            if s.activity == api.ACTIVITY_IDLE:
                return True
            if s.activity == api.ACTIVITY_FAULT:
                try:
                    c.acquire_control()
                    c.reset_fault()
                    c.release_control()
                except Exception:  # noqa: BLE001 - "not backed off yet": try again
                    pass
            time.sleep(0.1)
    return False


def replay_once(d, cid):
    with d.client() as c:
        r = c.replay(cid, speed_scale=1.0, offset_mm=0.0, timeout_s=600)
    ensure_idle(d)
    return r


def section_traces(args, build, work, parts, errors_out):
    rows = []
    replays = []
    memory = []
    db_sizes = []
    for part in parts:
        name = os.path.basename(part)[:-5]
        d = Daemon(build, work, f"trace-{name}", part, "max")
        try:
            base = d.memory()
            with d.client() as c:
                cfg = c.config()
            dp = cfg.default_params
            f_touch, f_min = dp.get("f_touch_n", 3.0), dp.get("f_contact_min_n", 0.5)
            lo = dp.get("f_band_min_n", -1.0)
            lo = (f_touch + f_min) / 2 if lo < 0 else lo
            band = (lo, dp.get("f_band_max_n", 4.5))
            per_mode = {}
            for mode in (("continuous",) if args.smoke else ("stepwise", "continuous")):
                log(f"trace {name} {mode}")
                ensure_idle(d)
                try:
                    t = trace_once(d, part, mode, band)
                except Exception as e:  # noqa: BLE001 - reported in the table, the run goes on
                    log(f"trace {name} {mode} failed: {e}")
                    errors_out.append(f"trace {name} {mode}: {e}")
                    continue
                score = {}
                for comp, raw in (("on", False), ("off", True)):
                    cmd = [os.path.join(build, "bin", "contour-sim"), "score", part, t["csv"], "--json"]
                    if raw:
                        cmd.append("--raw")
                    try:
                        score[comp] = run_json(cmd)
                    except (RuntimeError, json.JSONDecodeError) as e:
                        score[comp] = {"error": str(e)}
                    score[comp]["path_mm"] = csv_path_mm(t["csv"], raw) if t["points"] > 1 else 0.0
                t["score"] = score
                t["part"], t["mode"], t["band_n"] = name, mode, band
                per_mode[mode] = t
                rows.append(t)
                if not args.smoke and t["closed"]:
                    log(f"replay {name} {mode}")
                    try:
                        r = replay_once(d, t["contour_id"])
                    except Exception as e:  # noqa: BLE001 - reported, not fatal
                        r = {"error": str(e)}
                    r.update({"part": name, "mode": mode, "trace_s": t["trace_s"]})
                    replays.append(r)
            mem = d.memory()
            memory.append({"part": name, "rss_after_start_kb": base.get("VmRSS"),
                           "peak_rss_kb": mem.get("VmHWM"), "rss_now_kb": mem.get("VmRSS")})
        finally:
            d.stop()
        pts = sum(r["points"] for r in rows if r["part"] == name)
        size = sum(os.path.getsize(d.db + s) for s in ("", "-wal") if os.path.exists(d.db + s))
        db_sizes.append({"part": name, "points": pts, "db_bytes": size})
    return rows, replays, memory, db_sizes


# ------------------------------------------------------------------------------------------------
# 3: the tracker loop in real time


def loop_stats(d):
    with d.client() as c:
        s = c.status()
    lp = s.loop
    return {"cycles": lp.cycles, "overruns": lp.overruns, "period_s": lp.period_s, "p50_us": lp.cycle_p50_us,
            "p99_us": lp.cycle_p99_us, "max_us": lp.cycle_max_us, "jitter_max_us": lp.jitter_max_us,
            "sim_speed": lp.sim_speed}


def keep_tracing(d, part, stop, results):
    """Back-to-back continuous traces in real time until `stop` is set."""
    from contourd_client import Client
    while not stop.is_set():
        try:
            with Client(d.unix, timeout=30) as c:
                c.acquire_control()
                started = c.start_trace(name="loop-load", mode="continuous", start_mm=part_start_mm(part),
                                        heading_deg=0.0)
                c.release_control()
                while not stop.is_set():
                    info = c.get_contour(started.contour_id, limit=1).info
                    if not info.in_progress:
                        results.append(info.closed)
                        break
                    time.sleep(0.2)
                if stop.is_set():
                    c.acquire_control()
                    c.abort()
                    c.release_control()
                # Let the retreat finish before the next start.
                for _ in range(100):
                    if c.status().activity == 1:  # ACTIVITY_IDLE
                        break
                    time.sleep(0.1)
        except Exception as e:  # noqa: BLE001
            results.append(f"error: {e}")
            time.sleep(0.5)


def fifo_granted(d):
    """Whether the daemon's tracker thread got SCHED_FIFO: it says in its log when it did not (or
    when tracker.realtime is false)."""
    d.log.flush()
    with open(d.log_path) as f:
        text = f.read()
    return not ("SCHED_FIFO" in text and "not permitted" in text) and "real-time scheduling disabled" not in text


NORMAL_SCHED_CONFIG = "[tracker]\nrealtime = false\n"


def section_loop(args, build, work, part, seconds):
    """3: the loop idle and under load, each with the tracker thread at SCHED_FIFO (the default;
    whether the machine granted it is read from the daemon's log) and with normal scheduling
    (tracker.realtime = false)."""
    out = {"seconds": seconds}
    for sched, config in (("fifo", None), ("normal", NORMAL_SCHED_CONFIG)):
        out[sched] = section_loop_one(args, build, work, part, seconds, sched, config)
    return out


def section_loop_one(args, build, work, part, seconds, sched, config):
    apibench = os.path.join(build, "bin", "contourd-apibench")
    out = {}
    log(f"loop idle {seconds} s ({sched})")
    d = Daemon(build, work, f"loop-idle-{sched}", part, "1", config=config)
    try:
        before = loop_stats(d)
        time.sleep(seconds)
        after = loop_stats(d)
        out["idle"] = {"before": before, "after": after, "cycles": after["cycles"] - before["cycles"],
                       "overruns": after["overruns"] - before["overruns"], "fifo": fifo_granted(d)}
    finally:
        d.stop()
    log(f"loop loaded {seconds} s ({sched})")
    d = Daemon(build, work, f"loop-loaded-{sched}", part, "1", config=config)
    try:
        stop = threading.Event()
        traces = []
        tracer = threading.Thread(target=keep_tracing, args=(d, part, stop, traces))
        before = loop_stats(d)
        tracer.start()
        load = run_json([apibench, "status", "--connect", d.unix, "--clients", "8", "--request-rate", "100",
                         "--subscribers", "32", "--rate", "100", "--seconds", str(seconds), "--json"],
                        timeout=seconds + 120)
        after = loop_stats(d)
        stop.set()
        tracer.join(60)
        out["loaded"] = {"before": before, "after": after, "cycles": after["cycles"] - before["cycles"],
                         "overruns": after["overruns"] - before["overruns"], "load": load,
                         "traces_closed": sum(1 for t in traces if t is True), "traces": len(traces),
                         "fifo": fifo_granted(d)}
    finally:
        d.stop()
    return out


def section_gbench(args, build):
    cmd = [os.path.join(build, "bin", "contourd-bench-tracker"), "--benchmark_format=json",
           "--benchmark_min_time=%s" % ("0.05" if args.quick else "0.5")]
    if args.smoke:
        cmd = cmd[:1] + ["--record-s=1.5", "--benchmark_filter=square-60/continuous", "--benchmark_format=json",
                         "--benchmark_min_time=0.01"]
    r = run_json(cmd)
    return [{"name": b["name"], "ns_per_step": b["real_time"] if b.get("time_unit") == "ns" else None,
             "cpu_ns_per_step": b["cpu_time"], "iterations": b["iterations"],
             "ticks_recorded": b.get("ticks_recorded")} for b in r["benchmarks"]]


# ------------------------------------------------------------------------------------------------
# 4: API round trips against the echo floor, while a trace runs


def section_api(args, build, work, part, seconds):
    apibench = os.path.join(build, "bin", "contourd-apibench")
    d = Daemon(build, work, "api", part, "1", tcp=True)
    out = {"seconds_per_run": seconds, "runs": [], "stream": None}
    try:
        with d.client() as c:
            c.acquire_control()
            c.start_trace(name="api-load", mode="stepwise", start_mm=part_start_mm(part), heading_deg=0.0)
            c.release_control()
        # Measure while the trace itself runs (the approach takes ~25 s in real time).
        from contour.v1 import api_pb2 as api_pb
        deadline = time.monotonic() + (0 if args.smoke else 90)
        while time.monotonic() < deadline:
            with d.client() as c:
                if c.status().phase in (api_pb.PHASE_TRACE, api_pb.PHASE_CLOSED, api_pb.PHASE_DONE,
                                        api_pb.PHASE_FAULT, api_pb.PHASE_RETREAT):
                    break
            time.sleep(0.25)
        with d.client() as c:
            out["trace_phase_at_start"] = c.status().phase_name
        before = loop_stats(d)
        counts = [1, 2] if args.smoke else [1, 8, 32]
        transports = [("unix", d.unix, "unix:" + os.path.join(d.dir, "echo.sock")),
                      ("tcp", d.tcp, f"tcp:127.0.0.1:{free_port()}")]
        reps = 1 if args.smoke else 3
        for tname, addr, echo_addr in transports:
            for n in counts:
                log(f"api {tname} {n} clients")
                sts, ecs = [], []
                # Interleaved slices (daemon, echo, daemon, echo, ...): both see the same machine load;
                # the table gives the median over the slices.
                for _ in range(reps):
                    st = run_json([apibench, "status", "--connect", addr, "--clients", str(n), "--seconds",
                                   str(seconds / reps), "--json"], timeout=seconds + 60)
                    ec = run_json([apibench, "echo", "--listen", echo_addr, "--clients", str(n), "--reply-bytes",
                                   str(max(st["status_response_bytes"], 16)), "--seconds", str(seconds / reps),
                                   "--json"], timeout=seconds + 60)
                    sts.append(st)
                    ecs.append(ec)

                def med(runs):
                    m = dict(runs[0])
                    for k in ("p50_us", "p99_us", "max_us", "mean_us", "requests_per_s"):
                        m[k] = statistics.median(r[k] for r in runs)
                    m["slices"] = runs
                    return m
                out["runs"].append({"transport": tname, "clients": n, "status": med(sts), "echo": med(ecs)})
        log("status stream")
        out["stream"] = run_json([apibench, "status", "--connect", d.unix, "--clients", "0", "--subscribers",
                                  "32", "--rate", "200", "--seconds", str(seconds), "--json"], timeout=seconds + 60)
        after = loop_stats(d)
        with d.client() as c:
            s = c.status()
            out["trace_phase_at_end"] = s.phase_name
        out["loop_before"], out["loop_after"] = before, after
        out["overruns_during"] = after["overruns"] - before["overruns"]
        out["cycles_during"] = after["cycles"] - before["cycles"]
    finally:
        d.stop()
    return out


# ------------------------------------------------------------------------------------------------
# 5: simulator


def section_replay_cells(args, build, parts):
    """2b: each part traced continuously in lock-step, then replayed in path mode with each
    shaper, on the nominal and the typical cell (contour-sim replay, the same build)."""
    rows = []
    cells = ["nominal"] if args.smoke else ["nominal", os.path.join(ROOT, "sim", "cells", "typical.json")]
    for part in parts:
        if os.path.basename(part).startswith("calibration"):
            continue
        for cell in cells:
            out = run_json([os.path.join(build, "bin", "contour-sim"), "replay", part, "--cell", cell,
                            "--shapers", "none,zv,zvd", "--json"], timeout=600)
            for r in out["replays"]:
                rows.append({"part": os.path.basename(part)[:-5],
                             "cell": "nominal" if cell == "nominal" else os.path.basename(cell)[:-5],
                             "trace_s": out["trace_s"], **r})
    return rows


def section_sim(args, build):
    secs = "0.2" if args.smoke else ("1" if args.quick else "6")
    vertices = "24,100" if args.smoke else "24,100,400,1600"
    sim = run_json([os.path.join(build, "bin", "contourd-simbench"), "--vertices", vertices, "--seconds", secs,
                    "--json"])
    lock = None
    if not args.smoke:
        lock = run_json([os.path.join(build, "bin", "contour-sim"), "bench", "--seconds",
                         "1" if args.quick else "4", "--json"], timeout=600)
    return {"scaling": sim, "contour_sim_bench": lock}


# ------------------------------------------------------------------------------------------------
# 8: CAN and serial drivers over the emulated links on wall time (the machine's throughput; the
# tests assert the protocols on manual time, this is the one place their real-time rates are
# measured)


def section_can(args, build):
    exe = os.path.join(build, "tests", "test_can_drivers")
    if args.smoke and not os.path.exists(exe):
        return None  # the smoke ctest may run in a build without the test binaries
    if not os.path.exists(exe):
        raise RuntimeError(f"{exe} not built (scripts/bench builds test_can_drivers)")
    filt = "CanDriversRealTime.DISABLED_PdoExchange*" if args.smoke else "CanDriversRealTime.DISABLED_*"
    r = subprocess.run([exe, "--gtest_also_run_disabled_tests", f"--gtest_filter={filt}"], capture_output=True,
                       text=True, timeout=300)
    rows = []
    for line in r.stdout.splitlines():
        if not line.startswith("[ figures ] realtime "):
            continue
        kind, *pairs = line[len("[ figures ] realtime "):].split()
        row = {"kind": kind}
        for p in pairs:
            k, _, v = p.partition("=")
            try:
                row[k] = float(v)
            except ValueError:
                row[k] = v
        rows.append(row)
    if r.returncode != 0 or not rows:
        raise RuntimeError(f"test_can_drivers exited {r.returncode}: {r.stdout[-400:]} {r.stderr[-400:]}")
    if not args.smoke:
        emu = os.path.join(build, "tests", "test_can_emulator")
        r = subprocess.run([emu, "--gtest_also_run_disabled_tests", "--gtest_filter=*DISABLED_Figures*"],
                           capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            raise RuntimeError(f"test_can_emulator exited {r.returncode}: {r.stdout[-400:]}")
        rows += [{"kind": "emulator", "line": line.split("]", 1)[1].strip()}
                 for line in r.stdout.splitlines() if line.startswith("[ figures  ]")]
    # The serial drivers on wall time: the Dynamixel cycle and the FT 300 stream over the paced
    # emulated line, and the stale-command hold on the ODE arm (the tests assert these on given
    # times; here is what this machine keeps up).
    for exe_name, filt in (("serial_link_figures", "SerialLinkFigures.DISABLED_*"),
                           ("test_dynamixel_driver", "DynamixelDriver.DISABLED_*")):
        if args.smoke:
            break
        exe = os.path.join(build, "tests", exe_name)
        if not os.path.exists(exe):
            raise RuntimeError(f"{exe} not built (scripts/bench builds {exe_name})")
        r = subprocess.run([exe, "--gtest_also_run_disabled_tests", f"--gtest_filter={filt}"],
                           capture_output=True, text=True, timeout=300)
        found = False
        for line in r.stdout.splitlines():
            if not line.startswith("[ figures ] realtime "):
                continue
            found = True
            kind, *pairs = line[len("[ figures ] realtime "):].split()
            row = {"kind": kind}
            for p in pairs:
                k, _, v = p.partition("=")
                try:
                    row[k] = float(v)
                except ValueError:
                    row[k] = v
            rows.append(row)
        if r.returncode != 0 or not found:
            raise RuntimeError(f"{exe_name} exited {r.returncode}: {r.stdout[-400:]} {r.stderr[-400:]}")
    return rows


# ------------------------------------------------------------------------------------------------
# 6b: memory with 1000 stored contours


def section_store(args, build, work, part, joints):
    n = 20 if args.smoke else 1000
    db = os.path.join(work, "store-1000", "contours.db")
    os.makedirs(os.path.dirname(db), exist_ok=True)
    fill = run_json([os.path.join(build, "bin", "contourd-store-fill"), db, "--contours", str(n), "--points", "300",
                     "--joints", str(joints), "--json"], timeout=600)
    d = Daemon(build, work, "store-1000", part, "1", db=db)
    try:
        base = d.memory()
        t0 = time.monotonic()
        with d.client() as c:
            listed = 0
            offset = 0
            while True:
                page = c.list_contours(offset=offset, limit=1000)
                listed += len(page.contours)
                offset += len(page.contours)
                if not page.contours or offset >= page.total:
                    break
            ids = [ci.id for ci in c.list_contours(offset=0, limit=50).contours]
            fetched = 0
            for cid in ids:
                fetched += len(c.get_contour(cid, limit=5000).points)
        mem = d.memory()
        return {"fill": fill, "listed": listed, "fetched_points": fetched, "query_s": time.monotonic() - t0,
                "rss_after_start_kb": base.get("VmRSS"), "rss_after_queries_kb": mem.get("VmRSS"),
                "peak_rss_kb": mem.get("VmHWM")}
    finally:
        d.stop()


# ------------------------------------------------------------------------------------------------
# 7: a similar part: locate, contact replay, compare


def _rot(theta_deg, p):
    t = math.radians(theta_deg)
    return (p[0] * math.cos(t) - p[1] * math.sin(t), p[0] * math.sin(t) + p[1] * math.cos(t))


def _apply(pose, p):
    r = _rot(pose[2], p)
    return (r[0] + pose[0], r[1] + pose[1])


def _inverse_apply(pose, p):
    return _rot(-pose[2], (p[0] - pose[0], p[1] - pose[1]))


def with_bump(outline, centre_s_mm, length_mm, height_mm, step_mm=0.5):
    """The outline (counter-clockwise, mm) with a raised-cosine bump of `height_mm` standing out
    of it over `length_mm` of arc centred at arc length `centre_s_mm` from its first vertex (the
    vertices under the bump replaced by samples every `step_mm`, each pushed out along its own
    edge's outward normal). Returns (outline, the bump's peak)."""
    n = len(outline)
    s0, s1 = centre_s_mm - length_mm / 2, centre_s_mm + length_mm / 2
    cum = [0.0]
    for i in range(n):
        cum.append(cum[-1] + math.dist(outline[i], outline[(i + 1) % n]))

    def at(s):
        i = max(k for k in range(n) if cum[k] <= s)
        a, b = outline[i], outline[(i + 1) % n]
        ln = cum[i + 1] - cum[i]
        u = ((b[0] - a[0]) / ln, (b[1] - a[1]) / ln)
        f = s - cum[i]
        return (a[0] + u[0] * f, a[1] + u[1] * f), (u[1], -u[0])

    samples = max(8, int(round(length_mm / step_mm)))
    bump = []
    for k in range(samples + 1):
        s = s0 + length_mm * k / samples
        p, nrm = at(s)
        h = height_mm * (1 - math.cos(2 * math.pi * k / samples)) / 2
        bump.append((p[0] + nrm[0] * h, p[1] + nrm[1] * h))
    p, nrm = at(centre_s_mm)
    peak = (p[0] + nrm[0] * height_mm, p[1] + nrm[1] * height_mm)
    kept_before = [outline[i] for i in range(n) if cum[i] < s0 - 1e-6]
    kept_after = [outline[i] for i in range(n) if cum[i] > s1 + 1e-6]
    return kept_before + bump + kept_after, peak


def distance_to_polygon(p, poly):
    best = math.inf
    for a, b in zip(poly, poly[1:] + poly[:1]):
        dx, dy = b[0] - a[0], b[1] - a[1]
        t = max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy))
    return best


# Moves of the placed copy (SimMovePart: turn about the part's origin, then shift; mm, mm, deg).
SIMILAR_MOVES = [(5, -5, 2), (-12, 8, -7), (18, 12, 12), (-25, -10, -16), (30, -20, 20), (-8, 30, -20)]
SIMILAR_BUMP = {"length_mm": 6.0, "height_mm": 0.5}
# The turn that maps each sample outline onto itself (θ errors are taken modulo it); None: any turn
# does (the disc: its θ is not scored).
SIMILAR_SYMMETRY_DEG = {"square-60": 90.0, "l-bracket": 360.0, "disc-40": None}


def _sample_forces(d, stop, samples):
    """Status pushes at 200 Hz on a connection of its own: (phase, replay_progress, |F|)."""
    from contour.v1 import api_pb2 as api
    try:
        with d.client() as c:
            c.request("subscribe", rate_hz=200.0)
            while not stop.is_set():
                msg = c.next_push(0.2)
                if msg is not None and msg.WhichOneof("kind") == "status_update":
                    s = msg.status_update
                    if s.phase == api.PHASE_REPLAY:
                        samples.append((s.replay_progress, math.hypot(s.force_x_n, s.force_y_n)))
    except Exception as e:  # noqa: BLE001 - the share is then missing, the row stays
        samples.append(("error", str(e)))


def similar_once(d, work, part_path, part, ref, move, band):
    """A bumped copy of `part` placed at its file's pose, moved by `move`, located against `ref`,
    replayed in contact at the location and compared with `ref` by it; everything scored against
    the truth known here (the daemon has its touches and its recording only)."""
    name = part["name"]
    ensure_idle(d)
    scale = {"mm": 1.0, "m": 1000.0}[part.get("units", "mm")]
    outline0 = [(x * scale, y * scale) for x, y in part["outline"]]
    edges = [math.dist(outline0[i], outline0[(i + 1) % len(outline0)]) for i in range(len(outline0))]
    longest = max(range(len(edges)), key=lambda i: edges[i])
    centre_s = sum(edges[:longest]) + 0.6 * edges[longest]  # off the middle: not on a symmetry line
    outline, peak = with_bump(outline0, centre_s, SIMILAR_BUMP["length_mm"], SIMILAR_BUMP["height_mm"])
    bumped_path = os.path.join(d.dir, f"{name}-flash.json")
    with open(bumped_path, "w") as f:
        json.dump(dict(part, name=name + "-flash", units="mm", outline=[list(p) for p in outline]), f)
    pp = part.get("pose", {})
    pose0 = (pp.get("x_mm", 0.0), pp.get("y_mm", 0.0), pp.get("theta_deg", 0.0))
    dx, dy, dth = move
    ro = _rot(dth, pose0[:2])
    truth = (pose0[0] - ro[0] + dx, pose0[1] - ro[1] + dy, dth)
    true_outline = [_apply((pose0[0] + dx, pose0[1] + dy, pose0[2] + dth), p) for p in outline]
    row = {"part": name, "move": list(move), "truth": list(truth)}
    with d.client(timeout=60) as c:
        c.sim_place_part(bumped_path)
        c.sim_move_part(dx, dy, dth)
        t_wall = time.monotonic()
        loc = c.locate(ref["contour_id"], timeout_s=900)
        row["locate_wall_s"] = time.monotonic() - t_wall
        row.update({"located": loc.ok, "location_id": loc.id, "method": loc.method, "message": loc.message,
                    "touches": len(loc.touches), "locate_s": loc.duration_s,
                    "pose": [loc.x_mm, loc.y_mm, loc.theta_deg], "theta_determined": loc.theta_determined,
                    "sigma": [loc.sigma_x_mm, loc.sigma_y_mm, loc.sigma_theta_deg],
                    "residual_rms_mm": loc.residual_rms_mm})
        centroid = (sum(p[0] for p in outline0) / len(outline0), sum(p[1] for p in outline0) / len(outline0))
        c_ref = _apply(pose0, centroid)
        row["pose_err_mm"] = math.dist(_apply(row["pose"], c_ref), _apply(truth, c_ref))
        sym = SIMILAR_SYMMETRY_DEG.get(name, 360.0)
        row["pose_err_deg"] = (abs((loc.theta_deg - truth[2] + sym / 2) % sym - sym / 2)
                               if sym is not None else None)
        if not loc.ok:
            return row
        stop = threading.Event()
        samples = []
        sampler = threading.Thread(target=_sample_forces, args=(d, stop, samples))
        sampler.start()
        try:
            r = c.replay(ref["contour_id"], location=loc.id, mode="contact", timeout_s=900)
        finally:
            stop.set()
            sampler.join(10)
        row["replay"] = {k: r.get(k) for k in ("completed", "fault", "duration_s", "contour_id", "points")}
        row["replay_ratio"] = r["duration_s"] / ref["duration_s"] if r.get("duration_s") else None
        follow = [f for p, f in samples if p != "error" and 0.0 < p < 1.0]
        row["band_samples"] = len(follow)
        row["in_band_share"] = (sum(band[0] <= f <= band[1] for f in follow) / len(follow)) if follow else None
        if not r.get("contour_id"):
            return row
        info, points = c.contour(r["contour_id"])
        row["recording_closed"] = info.closed
        dist = [distance_to_polygon((p.x_mm, p.y_mm), true_outline) for p in points]
        row["rms_mm"] = math.sqrt(sum(x * x for x in dist) / len(dist)) if dist else None
        row["max_mm"] = max(dist) if dist else None
        if not info.closed:
            return row
        cmp = c.compare(ref["contour_id"], info.id, location=loc.id, tolerance_mm=SIMILAR_TOLERANCE_MM)
        row["compare"] = cmp
        # Where the bump should show on the reference: the true peak carried back by the located
        # pose (a square's quarter turns and a disc's any turn fit alike; the pose error is above).
        peak_table = _apply((pose0[0] + dx, pose0[1] + dy, pose0[2] + dth), peak)
        want = _inverse_apply(tuple(row["pose"]), peak_table)
        outs = [f for f in cmp["features"] if f["kind"] == "out"]
        if outs:
            f = min(outs, key=lambda f: math.dist((f["x_mm"], f["y_mm"]), want))
            row["bump_place_err_mm"] = math.dist((f["x_mm"], f["y_mm"]), want)
            row["bump_height_err_mm"] = f["height_mm"] - SIMILAR_BUMP["height_mm"]
            row["bump_length_mm"] = f["length_mm"]
        row["features"] = len(cmp["features"])
        row["features_other"] = len(cmp["features"]) - (1 if outs else 0)
    return row


def section_similar(args, build, work, parts):
    per_part = 1 if args.quick else 3
    out = {"moves_per_part": per_part, "bump": SIMILAR_BUMP, "rows": [], "refs": [], "refusal": None}
    for k, part_path in enumerate(parts):
        with open(part_path) as f:
            part = json.load(f)
        name = part["name"]
        d = Daemon(build, work, f"similar-{name}", part_path, "max")
        try:
            with d.client() as c:
                dp = c.config().default_params
            f_touch = dp.get("f_touch_n", 3.0)
            half = dp.get("f_band_max_n", 4.5) - f_touch
            band = (f_touch - half, f_touch + half)
            log(f"similar {name}: reference trace")
            t = trace_once(d, part_path, "continuous", band)
            with d.client() as c:
                info = c.get_contour(t["contour_id"], limit=1).info
            ref = {"part": name, "contour_id": t["contour_id"], "closed": info.closed,
                   "duration_s": info.duration_s, "trace_s": t["trace_s"]}
            out["refs"].append(ref)
            if not info.closed:
                continue
            # A different selection of moves for each part, all of them over the full run.
            moves = [SIMILAR_MOVES[(k * per_part + j) % len(SIMILAR_MOVES)] for j in range(per_part)]
            for move in moves:
                log(f"similar {name}: move {move}")
                try:
                    row = similar_once(d, work, part_path, part, ref, move, band)
                except Exception as e:  # noqa: BLE001 - reported in the table, the run goes on
                    row = {"part": name, "move": list(move), "error": f"{type(e).__name__}: {e}"}
                out["rows"].append(row)
            if k == 0:
                # A different part on the table: the first reference against the next sample part.
                other = parts[(k + 1) % len(parts)]
                log(f"similar {name}: refusal of {os.path.basename(other)}")
                ensure_idle(d)
                with d.client(timeout=60) as c:
                    c.sim_place_part(other)
                    loc = c.locate(ref["contour_id"], timeout_s=900)
                    refused = None
                    if not loc.ok:
                        try:
                            c.replay(ref["contour_id"], location=loc.id, mode="contact", timeout_s=60)
                        except Exception as e:  # noqa: BLE001 - the refusal is what is measured
                            refused = str(e)
                    out["refusal"] = {"reference": name, "placed": os.path.basename(other)[:-5], "ok": loc.ok,
                                      "touches": len(loc.touches), "method": loc.method,
                                      "locate_s": loc.duration_s, "message": loc.message,
                                      "replay_refused": refused}
        finally:
            d.stop()
    return out


# ------------------------------------------------------------------------------------------------
# 9: the speed sweep (lock-step): set speed -> tracing speed, peak force, faults, RMS

SWEEP_SPEEDS_M_S = (0.04, 0.06, 0.08, 0.10, 0.12)
SWEEP_DEFAULT_M_S = 0.06  # TrackerParams::tangential_speed_m_s
# Generated parts with concave vertices (scripts/make-test-parts CLASS-sSEED), beside the samples.
SWEEP_GENERATED = (("star", 204), ("gear", 3), ("e-slot", 10))


def sweep_trace(build, part, cell, seed, params, mode="continuous"):
    cmd = [os.path.join(build, "bin", "contour-sim"), "trace", part, "--mode", mode, "--cell", cell,
           "--seed", str(seed), "--json"]
    for k, v in params.items():
        cmd += ["--param", f"{k}={v}"]
    return run_json(cmd, timeout=600)


def section_speed_sweep(args, build, work):
    """9: each part traced continuously in lock-step (contour-sim trace, the tracker's search start
    as the daemon's) at each set speed, on the nominal and the typical cell, over seeds (the sim's
    noise); the stepwise trace of each part and cell for the speed-up and the RMS to compare with;
    and the two parts with the hardest impacts on a cell whose probe mount is twice as compliant."""
    gen = os.path.join(work, "sweep-parts")
    os.makedirs(gen, exist_ok=True)
    parts = [os.path.join(ROOT, "sim", "parts", n + ".json") for n in ("square-60", "l-bracket")]
    for cls, seed in SWEEP_GENERATED:
        subprocess.run([os.path.join(ROOT, "scripts", "make-test-parts"), "--out", gen, "--classes", cls,
                        "--seed", str(seed), "--count", "1"], check=True, stdout=subprocess.DEVNULL)
        parts.append(os.path.join(gen, f"{cls}-s{seed}.json"))
    cells = [("nominal", "nominal"), ("typical", os.path.join(ROOT, "sim", "cells", "typical.json"))]
    speeds, seeds = SWEEP_SPEEDS_M_S, (1, 2, 3)
    if args.smoke:
        parts, cells, speeds, seeds = parts[:1], cells[:1], (SWEEP_DEFAULT_M_S,), (1,)
    elif args.quick:
        seeds = (1,)
    soft = os.path.join(work, "soft-probe.json")
    with open(soft, "w") as f:
        json.dump({"name": "soft-probe", "probe_stiffness_scale": 0.5}, f)
    out = {"speeds_m_s": list(speeds), "seeds": list(seeds), "default_m_s": SWEEP_DEFAULT_M_S, "rows": [],
           "stepwise": [], "soft": []}
    for part in parts:
        name = os.path.basename(part)[:-5]
        for cell_name, cell in cells:
            log(f"sweep {name} {cell_name}")
            st = sweep_trace(build, part, cell, 1, {}, mode="stepwise")
            out["stepwise"].append({"part": name, "cell": cell_name, **st})
            for v in speeds:
                runs = [sweep_trace(build, part, cell, seed, {"tangential_speed_m_s": v}) for seed in seeds]
                out["rows"].append({"part": name, "cell": cell_name, "set_m_s": v, "runs": runs})
    if not args.smoke:
        for name in ("l-bracket", "star-s204"):
            part = next(p for p in parts if os.path.basename(p)[:-5] == name)
            for v in (0.10, 0.12):
                r = sweep_trace(build, part, soft, 1, {"tangential_speed_m_s": v})
                out["soft"].append({"part": name, "set_m_s": v, **r})
    return out


def report_speed_sweep(sw, L, summary):
    L.append("## 9. Speed sweep (continuous trace, lock-step)")
    L.append("")
    L.append("`contour-sim trace PART --mode continuous --cell C --seed S --param tangential_speed_m_s=V --json` "
             f"(the tracker searches the table for the part, as the daemon does), seeds {sw['seeds']}; tracing speed = "
             "path along the points / time from the first to the last point; peak = the largest |F| the table "
             f"measured (the cell's safety force is {F_SAFETY_N:.0f} N); impacts = impact reflexes; speed-up = the "
             "stepwise trace's tracing time (seed 1) over the continuous one's (median of the closed runs; none "
             "where the stepwise trace did not close). The tracker's default set "
             f"speed is {sw['default_m_s']} m/s: the issue's targets are checked on that row.")
    L.append("")
    L.append("| part | cell | set mm/s | closed | faults | speed mm/s (median) | peak \\|F\\| N (max) | impacts | "
             "RMS mm (median) | max mm (max) | speed-up over stepwise | stepwise RMS mm |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    step = {(r["part"], r["cell"]): r for r in sw["stepwise"]}
    for r in sw["rows"]:
        runs = r["runs"]
        closed = sum(1 for x in runs if x["closed"] and x["fault"] == "none")
        faults = sorted({x["fault"] for x in runs if x["fault"] != "none"})
        speed = statistics.median(x["speed_mm_s"] for x in runs)
        peak = max(x["max_force_n"] for x in runs)
        rms = statistics.median(x["rms_mm"] for x in runs)
        mx = max(x["max_mm"] for x in runs)
        impacts = sum(x["impacts"] for x in runs)
        st = step.get((r["part"], r["cell"]))
        if st and not (st["closed"] and st["fault"] == "none"):
            st = None  # a stepwise trace that did not close is no baseline
        good = [x["tracing_time_s"] for x in runs if x["closed"] and x["fault"] == "none"]
        t_cont = statistics.median(good) if good else 0.0
        speedup = st["tracing_time_s"] / t_cont if st and t_cont > 0 else None
        L.append(f"| {r['part']} | {r['cell']} | {r['set_m_s'] * 1e3:.0f} | {closed}/{len(runs)} | "
                 f"{', '.join(faults) or '—'} | {speed:.1f} | {peak:.1f} | {impacts} | {rms:.3f} | {mx:.3f} | "
                 f"{fmt(speedup, 1)} | {fmt(st['rms_mm'] if st else None, 3)} |")
        if abs(r["set_m_s"] - sw["default_m_s"]) > 1e-9:
            continue
        concave = not r["part"] in ("square-60", "l-bracket")
        target = TARGET_SWEEP_SPEED_CONCAVE_MM_S if concave else TARGET_SWEEP_SPEED_MM_S
        case = f"{r['part']} {r['cell']}"
        summary.append((f"tracing speed ≥ {target:.0f} mm/s at the default set speed (issue 17)", case,
                        speed >= target, f"{speed:.1f} mm/s"))
        summary.append(("no fault on any seed, peak \\|F\\| below the safety force", case,
                        closed == len(runs) and peak < F_SAFETY_N, f"{closed}/{len(runs)} closed, peak {peak:.1f} N"))
        if speedup is not None:
            summary.append((f"≥ {TARGET_SWEEP_SPEEDUP:.0f}× faster than stepwise (tracing time)", case,
                            speedup >= TARGET_SWEEP_SPEEDUP, f"{speedup:.1f}×"))
        if st:
            ok = rms <= TARGET_SWEEP_RMS_MM and rms <= st["rms_mm"] + TARGET_SWEEP_RMS_OVER_STEPWISE_MM
            summary.append((f"RMS ≤ {TARGET_SWEEP_RMS_MM} mm and ≤ stepwise + {TARGET_SWEEP_RMS_OVER_STEPWISE_MM} mm",
                            case, ok, f"{rms:.3f} vs stepwise {st['rms_mm']:.3f} mm"))
    L.append("")
    if sw.get("soft"):
        L.append("The same parts on a cell whose probe mount is twice as compliant (`probe_stiffness_scale` 0.5, "
                 "nothing else changed; the tracker still compensates with the nominal probe): what a softer mount "
                 "does to the impact at an unseen concave corner.")
        L.append("")
        L.append("| part | set mm/s | end | speed mm/s | peak \\|F\\| N | impacts | RMS mm |")
        L.append("|---|---|---|---|---|---|---|")
        for r in sw["soft"]:
            end = "closed" if r["closed"] and r["fault"] == "none" else r["fault"]
            L.append(f"| {r['part']} | {r['set_m_s'] * 1e3:.0f} | {end} | {r['speed_mm_s']:.1f} | "
                     f"{r['max_force_n']:.1f} | {r['impacts']} | {r['rms_mm']:.3f} |")
        L.append("")


# ------------------------------------------------------------------------------------------------
# The report


def fmt(x, digits=2, unit=""):
    if x is None:
        return "—"
    if isinstance(x, float) and (math.isnan(x) or math.isinf(x)):
        return "—"
    return f"{x:.{digits}f}{unit}"


def mark(ok):
    return "✅" if ok else "❌"


def build_report(R):
    L = []
    m = R["machine"]
    L.append("# contourd benchmark report")
    L.append("")
    L.append(f"- machine: {m['cores']} cores, {m['cpu_model']}, Linux {m['kernel']}")
    L.append(f"- commit: `{m['commit']}`" + (" (working tree has uncommitted changes of other work)" if
                                              m["working_tree_modified"] else ""))
    L.append(f"- date: {m['date_utc']}; variant: {R['variant']}; wall time of the whole run: "
             f"{fmt(R.get('elapsed_s'), 0, ' s')}")
    la0, la1 = R["load_start"], R.get("load_end", R["load_start"])
    L.append(f"- load average (1/5/15 min) at start: {la0[0]:.2f} / {la0[1]:.2f} / {la0[2]:.2f}, at end: "
             f"{la1[0]:.2f} / {la1[1]:.2f} / {la1[2]:.2f} — the machine is shared: wall-clock figures are noisy; "
             f"CPU-time figures and ratios from this one run are the ones to compare")
    L.append(f"- build: `{R['build']}` (scripts/build, {R['build_type']})")
    L.append("")

    # 1
    L.append("## 1. Traces through the daemon (`contourd --sim --sim-speed max`, Python client, "
             "`contour-sim score`)")
    L.append("")
    L.append("One trace per part × mode; *comp off* scores the raw columns (`raw_x_mm, raw_y_mm`: FK + tip "
             "radius), *comp on* the compensated ones (`x_mm, y_mm`) of the same export. Approach = tracker "
             "time from entering *initialise* to entering *acquire*; trace = from entering *trace* to "
             "entering *closed* (or retreat/fault), both from the daemon's phase events (`Event.tracker_time_s`, "
             "simulated time). Path = along the exported points (compensated or raw); v_t = path / trace time. "
             "In band = share of the status samples (200 Hz subscription, wall-clock sampled) taken in the "
             "trace phase whose |F| lies in the force band (number of samples in brackets: at full speed few samples fall "
             "in a short trace, so this column is coarse). Wall = StartTrace to the *done* event; RT factor = "
             "simulated time of the whole trace / wall.")
    L.append("")
    L.append("| part | mode | comp | approach s | trace s | path mm | v_t mm/s | points | RMS mm | max mm | "
             "mean signed mm | in band | closed | wall s | RT × | targets |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = R.get("traces") or []
    by = {(r["part"], r["mode"]): r for r in rows}
    summary = []
    for r in rows:
        step = by.get((r["part"], "stepwise"))
        for comp in ("off", "on"):
            sc = r["score"].get(comp, {})
            rms = sc.get("rms_mm")
            path = sc.get("path_mm")
            vt = path / r["trace_s"] if (path and r["trace_s"]) else None
            rt = r["sim_total_s"] / r["wall_s"] if r["wall_s"] > 0 else None
            targets = "—"
            if comp == "on":
                t = []
                raw_rms = r["score"].get("off", {}).get("rms_mm")
                if rms is not None:
                    t.append(f"RMS≤{TARGET_RMS_MM} {mark(rms <= TARGET_RMS_MM)}")
                    summary.append(("RMS ≤ 0.25 mm", f"{r['part']} {r['mode']}", rms <= TARGET_RMS_MM,
                                    f"{rms:.3f} mm"))
                if rms is not None and raw_rms:
                    ok = rms <= raw_rms * TARGET_COMP_OVER_RAW
                    t.append(f"comp≤raw/3 {mark(ok)}")
                    summary.append(("compensated RMS ≤ raw / 3", f"{r['part']} {r['mode']}", ok,
                                    f"{rms / raw_rms:.2f}"))
                if r["mode"] == "continuous":
                    if vt is not None:
                        t.append(f"v_t≥25 {mark(vt >= TARGET_VT_MM_S)}")
                        summary.append(("continuous v_t ≥ 25 mm/s", r["part"], vt >= TARGET_VT_MM_S,
                                        f"{vt:.1f} mm/s"))
                    if step and step["trace_s"] and r["trace_s"]:
                        sp = step["trace_s"] / r["trace_s"]
                        t.append(f"≥10× {mark(sp >= TARGET_SPEEDUP)}")
                        summary.append(("continuous ≥ 10× faster than stepwise", r["part"], sp >= TARGET_SPEEDUP,
                                        f"{sp:.2f}×"))
                    srms = step["score"].get("on", {}).get("rms_mm") if step else None
                    if srms is not None and rms is not None:
                        t.append(f"RMS≤stepwise {mark(rms <= srms)}")
                        summary.append(("continuous comp RMS ≤ stepwise comp RMS", r["part"], rms <= srms,
                                        f"{rms:.3f} vs {srms:.3f} mm"))
                if not r["closed"]:
                    t.append("closed ❌")
                targets = ", ".join(t)
            L.append(f"| {r['part']} | {r['mode']} | {comp} | {fmt(r['approach_s'], 2)} | {fmt(r['trace_s'], 2)} | "
                     f"{fmt(path, 1)} | {fmt(vt, 1)} | {r['points']} | {fmt(rms, 3)} | {fmt(sc.get('max_mm'), 3)} | "
                     f"{fmt(sc.get('mean_signed_mm'), 3)} | {fmt(r['in_band_share'] * 100 if r['in_band_share'] is not None else None, 0, ' %')} | "
                     f"{'yes' if r['closed'] else 'no (' + r['fault'] + ')'} | {fmt(r['wall_s'], 2)} | {fmt(rt, 0)} | "
                     f"{targets} |")
    L.append("")
    L.append("Ratios:")
    L.append("")
    L.append("| part | trace time continuous / stepwise | speed-up | comp / raw RMS stepwise | "
             "comp / raw RMS continuous |")
    L.append("|---|---|---|---|---|")
    for part in dict.fromkeys(r["part"] for r in rows):
        s, c = by.get((part, "stepwise")), by.get((part, "continuous"))
        ratio = (c["trace_s"] / s["trace_s"]) if (s and c and s["trace_s"] and c["trace_s"]) else None

        def cr(r):
            if not r:
                return None
            on, off = r["score"].get("on", {}).get("rms_mm"), r["score"].get("off", {}).get("rms_mm")
            return on / off if (on is not None and off) else None
        L.append(f"| {part} | {fmt(ratio, 3)} | {fmt(1 / ratio if ratio else None, 2, '×')} | {fmt(cr(s), 2)} | "
                 f"{fmt(cr(c), 2)} |")
    L.append("")

    # 2
    L.append("## 2. Replay (speed scale 1, offset 0, same daemon)")
    L.append("")
    L.append("Replay time = tracker time spent in the replay phase (events, as `contourctl replay --wait`); "
             f"trace time as in table 1. Target ≤ {TARGET_REPLAY_RATIO} (the paper: about 0.5).")
    L.append("")
    L.append("| part | mode traced | replay s | trace s | replay / trace | completed | target |")
    L.append("|---|---|---|---|---|---|---|")
    for r in R.get("replays") or []:
        ratio = r.get("duration_s") / r["trace_s"] if (r.get("duration_s") and r.get("trace_s")) else None
        ok = ratio is not None and ratio <= TARGET_REPLAY_RATIO
        if ratio is not None:
            summary.append(("replay / trace ≤ 0.2", f"{r['part']} {r['mode']}", ok, f"{ratio:.3f}"))
        L.append(f"| {r['part']} | {r['mode']} | {fmt(r.get('duration_s'), 2)} | {fmt(r.get('trace_s'), 2)} | "
                 f"{fmt(ratio, 3)} | {'yes' if r.get('completed') else 'no: ' + (' '.join(r['fault']) if r.get('fault') else r.get('error', '?'))} | {mark(ok) if ratio is not None else '—'} |")
    L.append("")

    # 2b
    rc = R.get("replay_cells")
    if rc:
        L.append("## 2b. Path replay in lock-step, with and without shaping (nominal and typical cell)")
        L.append("")
        L.append("`contour-sim replay PART --cell C --shapers none,zv,zvd --json`: a continuous lock-step trace, then "
                 "path replays of its points (the tracker's default options; the daemon caps their accelerations "
                 "by `[safety] accel_max_m_s2`, this does not). Replay = rise to the end of the follow; trace = "
                 "first to last point; the first replay starts where the trace ended, the others where a replay ended. Off path = the true tip's largest distance across the planned path "
                 f"(the path keeps a 0.5 mm clearance). Target ≤ {TARGET_PATH_REPLAY_RATIO}.")
        L.append("")
        L.append("| part | cell | replay | trace s | replay s | follow s | replay / trace | max \\|F\\| N | off path mm | completed | target |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in rc:
            which = ("first, " if r["first"] else "") + ("unshaped" if r["shaper"] == "none" else r["shaper"].upper())
            ok = r["completed"] and r["ratio"] <= TARGET_PATH_REPLAY_RATIO
            summary.append((f"path replay / trace ≤ {TARGET_PATH_REPLAY_RATIO}, completed",
                            f"{r['part']} {r['cell']} {which}", ok, f"{r['ratio']:.3f}"))
            L.append(f"| {r['part']} | {r['cell']} | {which} | {fmt(r['trace_s'], 2)} | {fmt(r['replay_s'], 2)} | "
                     f"{fmt(r['follow_s'], 2)} | {fmt(r['ratio'], 3)} | {fmt(r['f_max_n'], 2)} | {fmt(r['off_path_mm'], 3)} | "
                     f"{'yes' if r['completed'] else 'no: ' + r['fault']} | {mark(ok)} |")
        L.append("")

    # 3
    lp = R.get("loop")
    L.append("## 3. Tracker loop")
    L.append("")
    if lp:
        L.append(f"`contourd --sim --sim-speed 1` (real time, 1 kHz), {lp['seconds']:.0f} s each, a fresh daemon per "
                 "row; cycle time = read + step + write (+ the simulated world's advance(): on the sim backend the "
                 "physics step is part of the cycle), percentiles over the daemon's whole life (its histogram), "
                 "cycles and overruns counted over the window, from GetStatus `loop`. Each load twice: the tracker "
                 "thread at SCHED_FIFO (the default, `[tracker] realtime = true`, priority 80, with mlockall; "
                 "the SCHED_FIFO column says whether the machine granted it, read from the daemon's log) and with "
                 "normal scheduling (`realtime = false`). On a shared machine a wake-up lateness near 100 ms means "
                 "the process was not scheduled at all for that long, which no code in the loop can cause or cure.")
        L.append("")
        L.append("| load | scheduling | SCHED_FIFO granted | cycles | overruns | per 1000 | cycle p50 µs | p99 µs | "
                 "max µs | max wake-up lateness µs |")
        L.append("|---|---|---|---|---|---|---|---|---|---|")
        for sched in ("fifo", "normal"):
            for key, label in (("idle", "idle"), ("loaded", "API load + traces")):
                x = (lp.get(sched) or {}).get(key)
                if not x:
                    continue
                a = x["after"]
                per = x["overruns"] / x["cycles"] * 1e3 if x["cycles"] else None
                L.append(f"| {label} | {'SCHED_FIFO 80' if sched == 'fifo' else 'normal'} | "
                         f"{'yes' if x.get('fifo') else 'no'} | {x['cycles']} | {x['overruns']} | {fmt(per, 2)} | "
                         f"{fmt(a['p50_us'], 1)} | {fmt(a['p99_us'], 1)} | {fmt(a['max_us'], 0)} | "
                         f"{fmt(a['jitter_max_us'], 0)} |")
        ld = ((lp.get("fifo") or {}).get("loaded") or {}).get("load")
        if ld:
            L.append("")
            L.append(f"API load (each loaded row): 32 subscribers × 100 Hz + 8 clients × 100 GetStatus/s + continuous "
                     f"traces back to back; achieved in the SCHED_FIFO row: {ld['requests_per_s']:.0f} GetStatus/s "
                     f"(p50 {ld['p50_us']:.0f} µs, p99 {ld['p99_us']:.0f} µs), {ld['pushes_per_s']:.0f} status pushes/s "
                     f"({ld['pushes_per_s_per_subscriber']:.1f} per subscriber); traces started in the window: "
                     f"{lp['fifo']['loaded']['traces']}, closed: {lp['fifo']['loaded']['traces_closed']}.")
        L.append("")
    gb = R.get("gbench") or []
    if gb:
        L.append("Tracker step alone (`contourd-bench-tracker`, Google Benchmark: a recorded lock-step trace of each "
                 "part fed to a fresh tracker, step() timed):")
        L.append("")
        L.append("| benchmark | ns per step (wall) | ns per step (CPU) | ticks in the recording |")
        L.append("|---|---|---|---|")
        for b in gb:
            L.append(f"| {b['name']} | {fmt(b['ns_per_step'], 0)} | {fmt(b['cpu_ns_per_step'], 0)} | "
                     f"{fmt(b['ticks_recorded'], 0)} |")
        L.append("")

    # 4
    api = R.get("api")
    L.append("## 4. API round trips")
    L.append("")
    if api:
        L.append(f"`contourd-apibench status`: N clients (a thread and a connection each, `contourd::client`) send "
                 f"GetStatus back to back ({api['seconds_per_run']} s in all per row), against `contourd --sim --sim-speed 1` "
                 f"while a stepwise trace runs in real time (phase at the start of the measurements: "
                 f"{api.get('trace_phase_at_start')}, at the end: {api.get('trace_phase_at_end')}). "
                 "Floor: `contourd-apibench echo`, a minimal server (one Asio I/O thread, no parsing) answering each "
                 "length-prefixed GetStatus frame with a frame of the Status response's size, over the same socket "
                 "type; daemon and echo runs alternate in three slices each and the table gives the median over the slices.")
        L.append("")
        L.append("| socket | clients | GetStatus/s | p50 µs | p99 µs | echo p50 µs | echo p99 µs | p50 / floor | "
                 f"p99 / floor | target p99 ≤ {TARGET_API_FLOOR_RATIO:.0f}× floor |")
        L.append("|---|---|---|---|---|---|---|---|---|---|")
        for r in api["runs"]:
            s, e = r["status"], r["echo"]
            q50 = s["p50_us"] / e["p50_us"] if e["p50_us"] else None
            q99 = s["p99_us"] / e["p99_us"] if e["p99_us"] else None
            tgt = "—"
            if r["clients"] == 32 and q99 is not None:
                tgt = mark(q99 <= TARGET_API_FLOOR_RATIO)
                summary.append(("API p99 ≤ 3× echo floor at 32 clients", r["transport"], q99 <= TARGET_API_FLOOR_RATIO,
                                f"{q99:.1f}×"))
            L.append(f"| {r['transport']} | {r['clients']} | {s['requests_per_s']:.0f} | {fmt(s['p50_us'], 1)} | "
                     f"{fmt(s['p99_us'], 1)} | {fmt(e['p50_us'], 1)} | {fmt(e['p99_us'], 1)} | {fmt(q50, 1)} | "
                     f"{fmt(q99, 1)} | {tgt} |")
        st = api.get("stream")
        if st:
            L.append("")
            L.append(f"Status stream: 32 subscribers asking for 200 Hz (the maximum) over the Unix socket: "
                     f"{st['pushes_per_s']:.0f} pushes/s in total, {st['pushes_per_s_per_subscriber']:.1f} per "
                     "subscriber.")
        rate = api["overruns_during"] / api["cycles_during"] if api["cycles_during"] else 0.0
        idle = ((lp or {}).get("fifo") or {}).get("idle")
        idle_rate = idle["overruns"] / idle["cycles"] if idle and idle["cycles"] else None
        ok = api["overruns_during"] == 0
        summary.append(("no tracker overrun during the API load (strict: zero)", "section 4", ok,
                        f"{api['overruns_during']} overruns in {api['cycles_during']} cycles"))
        if idle_rate is not None:
            summary.append(("overrun rate under API load ≤ the idle daemon's (same machine load)", "section 4",
                            rate <= max(idle_rate, 1e-4), f"{rate * 1e3:.2f} vs {idle_rate * 1e3:.2f} per 1000 cycles"))
        L.append("")
        L.append(f"Tracker loop during section 4: {api['overruns_during']} overruns in {api['cycles_during']} cycles "
                 f"({rate * 1e3:.2f} per 1000; the idle daemon of section 3: "
                 f"{fmt(idle_rate * 1e3 if idle_rate is not None else None, 2)} per 1000), "
                 f"p99 {fmt(api['loop_after']['p99_us'], 1)} µs, max {fmt(api['loop_after']['max_us'], 0)} µs.")
        L.append("")

    # 5
    sim = R.get("sim")
    L.append("## 5. Simulator")
    L.append("")
    if sim:
        L.append("`contourd-simbench`: the ODE cell's advance() alone per simulated ms; circle-ish parts of radius "
                 "40 mm (seeded ±0.3 mm wobble); free space, then pressed 0.8 mm in and sliding at 30 mm/s.")
        L.append("")
        L.append("| vertices | free µs wall | free µs CPU | contact µs wall | contact µs CPU | contact share | "
                 "RT × (contact, CPU) |")
        L.append("|---|---|---|---|---|---|---|")
        for p in sim["scaling"]["parts"]:
            L.append(f"| {p['vertices']} | {fmt(p['free_wall_us_per_sim_ms'], 2)} | {fmt(p['free_cpu_us_per_sim_ms'], 2)} | "
                     f"{fmt(p['contact_wall_us_per_sim_ms'], 2)} | {fmt(p['contact_cpu_us_per_sim_ms'], 2)} | "
                     f"{fmt(p['contact_share'] * 100, 0, ' %')} | {fmt(1000 / p['contact_cpu_us_per_sim_ms'] if p['contact_cpu_us_per_sim_ms'] else None, 0)} |")
        cs = sim.get("contour_sim_bench")
        if cs:
            L.append("")
            L.append(f"`contour-sim bench` (100-vertex part): {cs['contact_us_per_sim_ms']:.2f} µs wall "
                     f"({cs['contact_cpu_us_per_sim_ms']:.2f} µs CPU) per simulated ms in contact, "
                     f"{cs['free_us_per_sim_ms']:.2f} µs wall in free space. Lock-step traces without the daemon "
                     "(tracker + cell in one thread):")
            L.append("")
            L.append(f"| part | mode | simulated s | wall s | CPU s | RT × (wall) | RT × (CPU) | target ≥ {TARGET_LOCKSTEP_RT:.0f}× |")
            L.append("|---|---|---|---|---|---|---|---|")
            for t in cs["traces"]:
                rw = t["sim_time_s"] / t["wall_time_s"] if t["wall_time_s"] else None
                rc = t["sim_time_s"] / t["cpu_time_s"] if t["cpu_time_s"] else None
                ok = rw is not None and rw >= TARGET_LOCKSTEP_RT
                summary.append(("lock-step ≥ 20× real time (wall)", f"{t['part']} {t['mode']}", ok, f"{rw:.0f}×"))
                L.append(f"| {t['part']} | {t['mode']} | {t['sim_time_s']:.1f} | {t['wall_time_s']:.2f} | "
                         f"{t['cpu_time_s']:.2f} | {fmt(rw, 0)} | {fmt(rc, 0)} | {mark(ok)} |")
        L.append("")

    # 6
    L.append("## 6. Memory and store")
    L.append("")
    mem = R.get("memory") or []
    if mem:
        L.append("Daemon (`contourd --sim --sim-speed max`, one per part) RSS from `/proc/PID/status`:")
        L.append("")
        L.append("| part | RSS after start MB | peak RSS (VmHWM) after both traces and replays MB |")
        L.append("|---|---|---|")
        for x in mem:
            L.append(f"| {x['part']} | {fmt((x['rss_after_start_kb'] or 0) / 1024, 1)} | "
                     f"{fmt((x['peak_rss_kb'] or 0) / 1024, 1)} |")
        L.append("")
    dbs = R.get("db_sizes") or []
    if dbs:
        tot_pts = sum(x["points"] for x in dbs)
        tot_b = sum(x["db_bytes"] for x in dbs)
        L.append(f"Store of those real traces: {tot_pts} points in {tot_b / 1e3:.0f} kB over {len(dbs)} databases "
                 f"({tot_b * 1000 / tot_pts / 1e3 if tot_pts else 0:.0f} kB per 1000 points, schema and empty pages "
                 "included: small databases overstate it).")
        L.append("")
    so = R.get("store")
    if so:
        f = so["fill"]
        L.append(f"1000 stored contours: `contourd-store-fill` wrote {f['contours']} synthetic closed contours × "
                 f"{f['points_per_contour']} points ({f['joints']} joints) through the daemon's own `Store` class in "
                 f"{f['seconds']:.1f} s: {f['db_bytes'] / 1e6:.1f} MB, **{f['bytes_per_1000_points'] / 1e3:.1f} kB per "
                 f"1000 points**. A daemon started on it (sim backend, real time) listed all {so['listed']} and read "
                 f"{so['fetched_points']} points of 50 of them in {so['query_s']:.2f} s: RSS "
                 f"{(so['rss_after_start_kb'] or 0) / 1024:.1f} MB after start, {(so['rss_after_queries_kb'] or 0) / 1024:.1f} MB "
                 f"after the queries, peak {(so['peak_rss_kb'] or 0) / 1024:.1f} MB.")
        L.append("")


    # 7
    sp = R.get("similar")
    if sp:
        L.append("## 7. Locate, contact replay, compare")
        L.append("")
        b = sp["bump"]
        L.append(f"One `contourd --sim --sim-speed max` per sample part: a continuous trace from the section-1 start is "
                 f"the reference; then, per move, a copy of the part with a raised-cosine bump (flash, "
                 f"{b['height_mm']} mm high, {b['length_mm']} mm long, at 0.6 of its longest edge) is put on the table "
                 "at the file's pose (SimPlacePart) and moved (SimMovePart: turn about the part's origin, then shift); "
                 "`locate()`, a contact replay at the location (`replay(mode=\"contact\")`), and `compare()` of the "
                 f"recording with the reference by the location (tolerance {SIMILAR_TOLERANCE_MM} mm). The truth (the "
                 "move, the bumped outline) is known to the bench only. Pose error = distance between the located and the "
                 "true pose at the part's vertex centroid, and |Δθ| (modulo 90° for the square; none for the disc, "
                 "whose turn no outline fixes; θ det = the location's theta_determined). Locate "
                 "time = the location's `duration_s` (tracker clock). Replay / trace = the contact replay's whole "
                 "`duration_s` over the reference trace's. In band: share of 200 Hz status samples in the replay phase "
                 "with 0 < progress < 1 whose |F| lies within f_touch ± (f_band_max − f_touch) (samples in brackets; "
                 "wall-clock sampled at full speed: coarse). RMS / max: the recorded points against the true outline of "
                 "the moved bumped copy. Bump: the out feature nearest the true bump's place on the reference (the true "
                 "peak carried back by the located pose), its distance from it and its "
                 "height − the true height; others = the other features above the tolerance.")
        L.append("")
        L.append("| part | move mm, mm, ° | located | method | touches | pose err mm | θ err ° | θ det | locate s | "
                 "replay s | replay / trace | in band | RMS mm | max mm | bump place err mm | bump height err mm | "
                 "others | targets |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        refs = {r["part"]: r for r in sp["refs"]}
        for r in sp["rows"]:
            mv = ",".join(f"{v:+g}" for v in r["move"])
            if "error" in r:
                L.append(f"| {r['part']} | {mv} | error: {r['error']} |" + " |" * 16)
                continue
            t = []
            if r.get("located"):
                ok = (r["pose_err_mm"] <= TARGET_LOCATE_MM and (r["pose_err_deg"] is None or r["pose_err_deg"] <=
                      TARGET_LOCATE_DEG) and r["touches"] <= TARGET_LOCATE_TOUCHES)
                t.append(f"pose {mark(ok)}")
                summary.append((f"located within {TARGET_LOCATE_MM} mm / {TARGET_LOCATE_DEG}° by ≤ "
                                f"{TARGET_LOCATE_TOUCHES} touches", f"{r['part']} {mv}", ok,
                                f"{r['pose_err_mm']:.3f} mm, {fmt(r['pose_err_deg'], 3, '°')}, {r['touches']} touches"))
            else:
                summary.append(("located", f"{r['part']} {mv}", False, r.get("message", "")))
            rr = r.get("replay") or {}
            if r.get("replay_ratio") is not None:
                ok = r["replay_ratio"] <= TARGET_CONTACT_RATIO and rr.get("completed")
                t.append(f"≤0.5× {mark(ok)}")
                summary.append(("contact replay ≤ 0.5 × trace duration_s, completed", f"{r['part']} {mv}", ok,
                                f"{r['replay_ratio']:.3f}"))
            if r.get("rms_mm") is not None:
                ok = r["rms_mm"] <= TARGET_CONTACT_RMS_MM
                t.append(f"RMS {mark(ok)}")
                summary.append((f"contact replay RMS ≤ {TARGET_CONTACT_RMS_MM} mm vs the true outline",
                                f"{r['part']} {mv}", ok, f"{r['rms_mm']:.3f} mm"))
            if "compare" in r:
                pe, he = r.get("bump_place_err_mm"), r.get("bump_height_err_mm")
                ok = pe is not None and pe <= TARGET_BUMP_PLACE_MM and abs(he) <= TARGET_BUMP_HEIGHT_MM
                t.append(f"bump {mark(ok)}")
                summary.append((f"bump found within {TARGET_BUMP_PLACE_MM} mm, height within "
                                f"{TARGET_BUMP_HEIGHT_MM} mm", f"{r['part']} {mv}", ok,
                                "not found" if pe is None else f"{pe:.2f} mm, {he:+.2f} mm"))
                ok = r.get("features_other", 0) == 0
                summary.append((f"no other feature above {SIMILAR_TOLERANCE_MM} mm", f"{r['part']} {mv}", ok,
                                f"{r.get('features_other')}"))
            share = r.get("in_band_share")
            L.append(f"| {r['part']} | {mv} | {'yes' if r.get('located') else 'no: ' + r.get('message', '')} | "
                     f"{r.get('method')} | {r.get('touches')} | {fmt(r.get('pose_err_mm'), 3)} | "
                     f"{fmt(r.get('pose_err_deg'), 3)} | {'yes' if r.get('theta_determined') else 'no'} | "
                     f"{fmt(r.get('locate_s'), 1)} | {fmt(rr.get('duration_s'), 2)} | {fmt(r.get('replay_ratio'), 3)} | "
                     f"{fmt(share * 100 if share is not None else None, 0, ' %')} ({r.get('band_samples', 0)}) | "
                     f"{fmt(r.get('rms_mm'), 3)} | {fmt(r.get('max_mm'), 3)} | {fmt(r.get('bump_place_err_mm'), 2)} | "
                     f"{fmt(r.get('bump_height_err_mm'), 2)} | {r.get('features_other', '—')} | {', '.join(t) or '—'} |")
        L.append("")
        L.append("References: " + "; ".join(f"{r['part']} contour {r['contour_id']} "
                                            f"{'closed' if r['closed'] else 'NOT closed'}, duration_s "
                                            f"{fmt(r['duration_s'], 2)} (trace phase {fmt(r['trace_s'], 2)} s)"
                                            for r in refs.values()) + ".")
        rf = sp.get("refusal")
        if rf:
            ok = not rf["ok"] and rf["replay_refused"] is not None
            summary.append(("a different part refused, nothing replayed on it", f"{rf['placed']} vs {rf['reference']}",
                            ok, f"{rf['touches']} touches, {rf['method']}"))
            L.append("")
            L.append(f"Refusal: {rf['placed']} on the table located against the {rf['reference']} reference: "
                     f"{'LOCATED (wrong)' if rf['ok'] else 'refused'} after {rf['touches']} touches ({rf['method']}, "
                     f"{fmt(rf['locate_s'], 1)} s): \"{rf['message']}\"; a contact replay at that location: "
                     f"{'refused: ' + rf['replay_refused'] if rf['replay_refused'] else 'NOT refused'}.")
        L.append("")

    can = R.get("can") or []
    if can:
        L.append("## 8. CAN and serial drivers over the emulated links, wall time")
        L.append("")
        L.append("`test_can_drivers --gtest_also_run_disabled_tests --gtest_filter='CanDriversRealTime.*'`: the "
                 "arm (5 CiA 402 drives) and the ATI box over the emulator's Unix hub, on this machine's clock and "
                 "load (the tests check the protocol on manual time; these are the rates it keeps up here); "
                 "`serial_link_figures` and `test_dynamixel_driver` with `--gtest_filter='*.DISABLED_*'`: the "
                 "Dynamixel chain and the FT 300 over the paced pty, and the stale-command hold.")
        L.append("")
        for x in can:
            if x["kind"] == "emulator":
                L.append(f"- emulator: {x['line']}")
            else:
                L.append("- " + ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in x.items()))
        L.append("")

    if R.get("sweep"):
        report_speed_sweep(R["sweep"], L, summary)

    if R.get("errors"):
        L.append("## Errors during the run")
        L.append("")
        for e in R["errors"]:
            L.append(f"- {e}")
        L.append("")

    # Summary
    L.append("## Targets")
    L.append("")
    L.append("| target | case | met | value |")
    L.append("|---|---|---|---|")
    for name, case, ok, val in summary:
        L.append(f"| {name} | {case} | {mark(ok)} | {val} |")
    L.append("")
    return "\n".join(L), summary


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--build", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true", help="short variant (a few minutes)")
    ap.add_argument("--smoke", action="store_true", help="seconds: one trace, tiny runs (the ctest)")
    ap.add_argument("--only", choices=["3", "7", "9"],
                    help="run only this section (3: tracker loop, 7: locate, contact replay, compare, 9: speed sweep)")
    args = ap.parse_args()
    build = os.path.abspath(args.build)
    sys.path.insert(0, os.path.join(build, "python"))
    os.makedirs(args.out, exist_ok=True)
    t_start = time.monotonic()
    R = {"machine": machine(), "load_start": loadavg(), "build": build,
         "variant": "smoke" if args.smoke else ("quick" if args.quick else "full"), "errors": []}
    try:
        with open(os.path.join(build, "CMakeCache.txt")) as f:
            R["build_type"] = next((l.split("=", 1)[1].strip() for l in f if l.startswith("CMAKE_BUILD_TYPE:")), "?")
    except OSError:
        R["build_type"] = "?"
    parts = sorted(glob.glob(os.path.join(ROOT, "sim", "parts", "*.json")))
    # The sample parts: one outline each (the calibration plate's solids are the calibration's).
    parts = [p for p in parts if "outline" in json.load(open(p))]
    order = {"square-60": 0, "l-bracket": 1, "disc-40": 2}
    parts.sort(key=lambda p: order.get(os.path.basename(p)[:-5], 9))
    if args.smoke:
        parts = parts[:1]
    square = os.path.join(ROOT, "sim", "parts", "square-60.json")
    work = tempfile.mkdtemp(prefix="contourd-bench-")
    ok = True

    def section(label, fn):
        nonlocal ok
        log(label)
        try:
            return fn()
        except Exception as e:  # noqa: BLE001 - one broken section must not lose the others
            import traceback
            traceback.print_exc()
            R["errors"].append(f"{label}: {type(e).__name__}: {e}")
            ok = False
            return None

    try:
        if args.only == "7":
            R["similar"] = section("7: locate, contact replay, compare",
                                   lambda: section_similar(args, build, work, parts))
        elif args.only == "9":
            R["sweep"] = section("9: speed sweep", lambda: section_speed_sweep(args, build, work))
        elif args.only == "3":
            R["loop"] = section("3: tracker loop", lambda: section_loop(args, build, work, square,
                                                                       15 if args.quick else 62))
        else:
            res = section("1/2/6: traces and replays", lambda: section_traces(args, build, work, parts, R["errors"]))
            if res:
                R["traces"], R["replays"], R["memory"], R["db_sizes"] = res
            if not args.smoke:
                R["loop"] = section("3: tracker loop", lambda: section_loop(args, build, work, square,
                                                                           15 if args.quick else 62))
            R["gbench"] = section("3: tracker step (Google Benchmark)", lambda: section_gbench(args, build))
            R["api"] = section("4: API", lambda: section_api(args, build, work, square,
                                                             0.5 if args.smoke else (1.5 if args.quick else 3.0)))
            R["replay_cells"] = section("2b: path replays in lock-step",
                                        lambda: section_replay_cells(args, build, parts))
            R["sim"] = section("5: simulator", lambda: section_sim(args, build))
            joints = next((t["joints"] for t in R.get("traces") or [] if t.get("joints")), 4)
            R["store"] = section("6: store", lambda: section_store(args, build, work, square, joints))
            if not args.smoke:
                R["similar"] = section("7: locate, contact replay, compare",
                                       lambda: section_similar(args, build, work, parts))
            R["can"] = section("8: CAN drivers, wall time", lambda: section_can(args, build))
            R["sweep"] = section("9: speed sweep", lambda: section_speed_sweep(args, build, work))
    finally:
        R["load_end"] = loadavg()
        R["elapsed_s"] = time.monotonic() - t_start
        md, summary = build_report(R)
        R["targets"] = [{"target": a, "case": b, "met": c, "value": d} for a, b, c, d in summary]
        with open(os.path.join(args.out, "report.md"), "w") as f:
            f.write(md + "\n")
        with open(os.path.join(args.out, "report.json"), "w") as f:
            json.dump(R, f, indent=1, default=str)
        print(md)
        if ok and not R["errors"]:
            shutil.rmtree(work, ignore_errors=True)
        else:
            log(f"failed; daemon logs kept in {work}")
    return 0 if ok and not R["errors"] else 1


if __name__ == "__main__":
    sys.exit(main())
