#!/usr/bin/python3
"""The whole serial chain: scripts/emulated-cell serial (the Dynamixel chain and the FT 300 on
pseudo-terminals, backed by the simulated cell, and contourd on its hardware backend wired to
them), driven with contourctl; the traced contour is scored with contour-sim score against the
part's true outline and held to the in-process simulator's bounds (tests/sim/test_sim_trace.cpp:
closed, no fault, RMS <= 0.25 mm, max <= 1 mm, coverage >= 90 %).

Environment: CONTOURD_BUILD_DIR (the build with bin/contourd, bin/contour-sim, bin/contourctl),
CONTOURD_SOURCE_DIR (the repository).
"""
import json
import os
import signal
import subprocess
import tempfile
import time
import unittest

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
    """scripts/emulated-cell serial in the background; its printed lines parsed."""

    def __init__(self, *args):
        env = dict(os.environ, BUILD_DIR=BUILD)
        self.proc = subprocess.Popen([SCRIPT, "serial", "--part", PART, *args], stdout=subprocess.PIPE,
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

    def log(self):
        try:
            with open(os.path.join(self.dir, "contourd.log")) as f:
                return f.read()
        except OSError:
            return ""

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


class SerialCell(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.cell = Cell()

    @classmethod
    def tearDownClass(cls):
        cls.cell.stop()

    def trace_and_score(self, mode):
        cell = self.cell
        t0 = time.monotonic()
        r = cell.ctl("trace", "--mode", mode, "--wait", "--json", check=False, timeout=150)
        wall = time.monotonic() - t0
        self.assertEqual(r.returncode, 0, f"trace {mode}: {r.stdout[-2000:]}\n{r.stderr}\n{cell.log()[-3000:]}")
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
            s = subprocess.run([SIM, "score", PART, csv, "--json"], capture_output=True, text=True, check=True)
        score = json.loads(s.stdout[s.stdout.index("{"):s.stdout.rindex("}") + 1])
        print(f"\n{mode}: {score['points']} points, rms {score['rms_mm']:.3f} mm, max {score['max_mm']:.3f} mm, "
              f"coverage {score['coverage'] * 100:.1f} %, closed {score['closed']}, wall {wall:.1f} s", flush=True)
        return score

    def assert_within_bounds(self, score):
        self.assertTrue(score["closed"], score)
        self.assertLessEqual(score["rms_mm"], MAX_RMS_MM, score)
        self.assertLessEqual(score["max_mm"], MAX_ERROR_MM, score)
        self.assertGreaterEqual(score["coverage"], MIN_COVERAGE, score)

    def test_1_the_daemon_runs_on_the_hardware_backend_wired_to_the_emulators(self):
        st = self.cell.status()
        self.assertEqual(st["backend"], "hardware")
        self.assertEqual(st["activity"], "idle")
        log = self.cell.log()
        self.assertIn("dynamixel arm on " + os.path.join(self.cell.dir, "dxl"), log)
        self.assertIn("identified: FTS", log)

    def test_2_traces_close_within_the_simulator_bounds(self):
        # CELL_TRACE_MODES: "continuous" (default; about 35 s), "stepwise" (about 110 s: ctest
        # cell_serial_trace_stepwise), or both.
        for mode in os.environ.get("CELL_TRACE_MODES", "continuous").split():
            with self.subTest(mode=mode):
                self.assertTrue(wait_until(lambda: self.cell.status()["activity"] == "idle", 20.0))
                self.assert_within_bounds(self.trace_and_score(mode))

    def test_3_a_servo_hardware_error_reaches_the_status_and_reset_reboots_the_servo(self):
        cell = self.cell
        # The trace's retreat ends after `trace --wait` returns.
        self.assertTrue(wait_until(lambda: cell.status()["activity"] == "idle", 20.0), cell.status())
        before = cell.status()
        q_before = before["joint_q_rad"]
        cell.fault("servo-error=3:overload")
        self.assertTrue(wait_until(lambda: "overload" in cell.fault_message(), 5.0),
                        f"{cell.status()}\n{cell.log()[-2000:]}")
        msg = cell.fault_message()
        self.assertIn("servo 3", msg)
        self.assertIn("dynamixel arm on", msg)
        # The daemon's device monitor logs the change within its 50 ms poll.
        self.assertTrue(wait_until(lambda: "device fault: arm" in cell.log(), 2.0), cell.log()[-2000:])
        r = cell.ctl("reset", check=False)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertIn("arm reset: active", r.stdout)
        self.assertTrue(wait_until(lambda: "overload" not in cell.fault_message(), 5.0),
                        f"{cell.status()}\n{cell.log()[-2000:]}")
        time.sleep(0.3)
        q_after = cell.status()["joint_q_rad"]
        # Nothing jumped: the arm holds where it was.
        for a, b in zip(q_before, q_after):
            self.assertAlmostEqual(a, b, delta=0.01)
        self.assertIn("reboot sent to servo 3", cell.log())

    def test_4_sigterm_stops_both_and_removes_the_directory(self):
        rc = self.cell.stop()
        self.assertEqual(rc, 0)
        self.assertFalse(os.path.exists(self.cell.dir))
        for pid in (self.cell.emulator_pid, self.cell.contourd_pid):
            with self.assertRaises(ProcessLookupError):
                os.kill(pid, 0)


class Script(unittest.TestCase):
    def test_can_mode_says_it_is_not_built_yet(self):
        r = subprocess.run([SCRIPT, "can"], capture_output=True, text=True, env=dict(os.environ, BUILD_DIR=BUILD))
        self.assertEqual(r.returncode, 2)
        self.assertIn("not built yet", r.stderr)

    def test_when_contourd_dies_the_emulator_is_stopped_and_the_script_fails_naming_it(self):
        cell = Cell()
        os.kill(cell.contourd_pid, signal.SIGKILL)
        rc = cell.proc.wait(timeout=30)
        err = cell.proc.stderr.read()
        self.assertEqual(rc, 1, err)
        self.assertIn("contourd exited", err)
        self.assertTrue(wait_until(lambda: not os.path.exists(cell.dir), 5.0))
        with self.assertRaises(ProcessLookupError):
            os.kill(cell.emulator_pid, 0)


if __name__ == "__main__":
    unittest.main(verbosity=2)
