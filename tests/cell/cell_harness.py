"""Shared by the whole-chain tests (test_cell_serial.py, test_cell_can.py): scripts/emulated-cell
MODE in the background with its printed lines parsed, contourctl calls, a trace exported as CSV
and scored with contour-sim score against the part's true outline, and the in-process
simulator's accuracy bounds (tests/sim/test_sim_trace.cpp).

Environment: CONTOURD_BUILD_DIR (the build with bin/contourd, bin/contour-sim, bin/contourctl),
CONTOURD_SOURCE_DIR (the repository), CELL_SERIAL_TRANSPORT (the serial cell's lines: unix, the
script's default, or pty; scripts/emulated-cell --serial-transport).
"""
import json
import os
import signal
import subprocess
import tempfile
import time

SOURCE = os.environ.get("CONTOURD_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..", ".."))
BUILD = os.environ.get("CONTOURD_BUILD_DIR", os.path.join(SOURCE, "build"))
SCRIPT = os.path.join(SOURCE, "scripts", "emulated-cell")
CTL = os.path.join(BUILD, "bin", "contourctl")
SIM = os.path.join(BUILD, "bin", "contour-sim")
PART = os.path.join(SOURCE, "sim", "parts", "square-60.json")

# The in-process simulator's bounds (tests/sim/test_sim_trace.cpp).
MAX_RMS_MM = 0.25
MAX_ERROR_MM = 1.0
MIN_COVERAGE = 0.9


class Cell:
    """scripts/emulated-cell MODE in the background; its printed lines parsed."""

    def __init__(self, mode, *args, part=PART):
        env = dict(os.environ, BUILD_DIR=BUILD)
        transport = os.environ.get("CELL_SERIAL_TRANSPORT")
        if mode == "serial" and transport:
            args = ("--serial-transport", transport, *args)
        self.proc = subprocess.Popen([SCRIPT, mode, "--part", part, *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=env)
        self.lines = {}
        deadline = time.monotonic() + 60
        while "pids" not in self.lines:
            line = self.proc.stdout.readline()
            if not line:
                err = self.proc.stderr.read()
                raise AssertionError(f"emulated-cell exited ({self.proc.wait()}) before it was ready: {err}")
            key, _, value = line.strip().partition(": ")
            self.lines[key] = value
            if time.monotonic() > deadline:
                raise AssertionError("emulated-cell not ready after 60 s")
        self.api = self.lines["api"]
        self.control = self.lines["control"]
        self.dir = os.path.dirname(self.control)
        pids = self.lines["pids"].split()
        self.emulator_pid = int(pids[1])
        self.contourd_pid = int(pids[3])
        self.emulator_scheduling = self.lines.get("emulator scheduling", "?")
        # The serial cell's arm and force lines, as contourd opens them.
        self.serial_lines = self.lines.get("serial lines", "").split()

    def ctl(self, *args, check=True, timeout=120):
        r = subprocess.run([CTL, "--connect", self.api, *args], capture_output=True, text=True, timeout=timeout)
        if check and r.returncode != 0:
            raise AssertionError(f"contourctl {' '.join(args)} -> {r.returncode}: {r.stdout}\n{r.stderr}")
        return r

    def status(self):
        return json.loads(self.ctl("status", "--json").stdout)

    def fault_message(self):
        return (self.status().get("fault") or {}).get("message", "")

    def fault(self, switch):
        with open(self.control, "w") as f:
            f.write(switch + "\n")

    def log(self, name="contourd.log"):
        try:
            with open(os.path.join(self.dir, name)) as f:
                return f.read()
        except OSError:
            return ""

    def stalls(self):
        """The emulator's stall lines: each time its serving loop woke 20 ms or more late or the
        world fell behind (the devices were silent that long)."""
        return [line for line in self.log("emulator.log").splitlines()
                if ": stall: " in line or ": world: " in line]

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def wait_until(pred, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def trace_and_score(test, cell, mode, part=PART):
    """Traces `mode` through `cell`, exports the contour as CSV and scores it against `part`'s
    true outline; prints the figures and returns the score (dict) with "wall_s" added."""
    t0 = time.monotonic()
    r = cell.ctl("trace", "--mode", mode, "--wait", "--json", check=False, timeout=150)
    wall = time.monotonic() - t0
    test.assertEqual(r.returncode, 0, f"trace {mode}: {r.stdout[-2000:]}\n{r.stderr}\n{cell.log()[-3000:]}")
    contour_id = None
    for line in r.stdout.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            contour_id = doc.get("contour_id", doc.get("id", contour_id))
    if contour_id is None:  # fall back to the newest stored contour
        contour_id = json.loads(cell.ctl("list", "--json").stdout)[0]["id"]
    with tempfile.TemporaryDirectory() as d:
        csv = os.path.join(d, "c.csv")
        cell.ctl("export", str(contour_id), "--format", "csv", "-o", csv)
        s = subprocess.run([SIM, "score", part, csv, "--json"], capture_output=True, text=True, check=True)
    score = json.loads(s.stdout[s.stdout.index("{"):s.stdout.rindex("}") + 1])
    score["wall_s"] = wall
    print(f"\n{mode}: {score['points']} points, rms {score['rms_mm']:.3f} mm, max {score['max_mm']:.3f} mm, "
          f"coverage {score['coverage'] * 100:.1f} %, closed {score['closed']}, wall {wall:.1f} s", flush=True)
    return score


def assert_within_bounds(test, score):
    test.assertTrue(score["closed"], score)
    test.assertLessEqual(score["rms_mm"], MAX_RMS_MM, score)
    test.assertLessEqual(score["max_mm"], MAX_ERROR_MM, score)
    test.assertGreaterEqual(score["coverage"], MIN_COVERAGE, score)


def trace_modes():
    """CELL_TRACE_MODES: "continuous" (default), "stepwise", or both."""
    return os.environ.get("CELL_TRACE_MODES", "continuous").split()


def trace_within_bounds(test, cell, mode, part=PART):
    """Traces `mode` once and holds the contour to the simulator's bounds. The emulator's stalls
    during the trace (its serving loop woke or worked 20 ms or more late: the devices were silent
    that long; sim/README.md "Stalls") are printed, and on a failure given with the fault, so that
    a fault under load names its cause. There is no retry: the serial lines are Unix sockets
    (scripts/emulated-cell --serial-transport unix), which a loaded machine does not stall as it
    does a pty's kernel worker. Returns the score."""
    test.assertTrue(wait_until(lambda: cell.status()["activity"] in ("idle", "fault"), 30.0))
    if cell.status()["activity"] == "fault":
        cell.ctl("reset", check=False)
    test.assertTrue(wait_until(lambda: cell.status()["activity"] == "idle", 20.0))
    before = len(cell.stalls())
    try:
        score = trace_and_score(test, cell, mode, part)
    except AssertionError as e:
        stalls = cell.stalls()[before:]
        raise AssertionError(f"{e}\nemulator ({cell.emulator_scheduling}): {len(stalls)} stalls during the trace"
                             + "".join("\n  " + line for line in stalls[:20])) from None
    stalls = cell.stalls()[before:]
    print(f"{mode}: emulator {cell.emulator_scheduling}, {len(stalls)} stalls during the trace"
          + "".join("\n  " + line for line in stalls[:20]), flush=True)
    assert_within_bounds(test, score)
    return score
