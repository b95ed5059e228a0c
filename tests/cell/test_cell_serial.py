#!/usr/bin/python3
"""The whole serial chain: scripts/emulated-cell serial (the Dynamixel chain and the FT 300 on
serial lines that are Unix sockets, or ptys with CELL_SERIAL_TRANSPORT=pty, backed by the
simulated cell, and contourd on its hardware backend wired to them), driven with contourctl; the traced contour is scored with contour-sim score against the
part's true outline and held to the in-process simulator's bounds (tests/sim/test_sim_trace.cpp:
closed, no fault, RMS <= 0.25 mm, max <= 1 mm, coverage >= 90 %).

Environment: CONTOURD_BUILD_DIR (the build with bin/contourd, bin/contour-sim, bin/contourctl),
CONTOURD_SOURCE_DIR (the repository), CELL_SERIAL_TRANSPORT (cell_harness.py).
"""
import os
import signal
import subprocess
import time
import unittest

from cell_harness import BUILD, SCRIPT, Cell, trace_modes, trace_within_bounds, wait_until


class SerialCell(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.cell = Cell("serial")

    @classmethod
    def tearDownClass(cls):
        cls.cell.stop()

    def test_1_the_daemon_runs_on_the_hardware_backend_wired_to_the_emulators(self):
        st = self.cell.status()
        self.assertEqual(st["backend"], "hardware")
        self.assertEqual(st["activity"], "idle")
        log = self.cell.log()
        self.assertEqual(len(self.cell.serial_lines), 2, self.cell.lines)
        arm_line = self.cell.serial_lines[0]
        self.assertIn(os.path.join(self.cell.dir, "dxl"), arm_line)
        self.assertIn("dynamixel arm on " + arm_line, log)
        self.assertIn("identified: FTS", log)
        # The simulator's part requests are refused: parts on this cell are moved by hand.
        r = self.cell.ctl("sim", "remove", check=False)
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("error SIM_ONLY: SimRemovePart: sim requests need contourd --sim", r.stderr)

    def test_2_traces_close_within_the_simulator_bounds(self):
        # CELL_TRACE_MODES: "continuous" (default; about 20 s), "stepwise" (about 110 s: ctest
        # cell_serial_trace_stepwise), or both. One trace per mode, no retry: the lines are Unix
        # sockets, which load does not stall (cell_harness.py).
        for mode in trace_modes():
            with self.subTest(mode=mode):
                trace_within_bounds(self, self.cell, mode)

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

    def test_3a_a_hung_up_line_is_reconnected_without_a_reset(self):
        # On either transport: the emulator closes the line (a socket: the connection and the
        # listener, the driver reads EOF), the driver reports it and reconnects once it is back.
        cell = self.cell
        self.assertTrue(wait_until(lambda: cell.status()["activity"] in ("idle", "fault"), 20.0))
        for switch, device in (("arm-hangup=0.5", "arm"), ("force-hangup=0.5", "force table")):
            lost, before = cell.log().count("link lost"), cell.log().count("reconnected")
            cell.fault(switch)
            self.assertTrue(wait_until(lambda: cell.log().count("link lost") > lost, 5.0),
                            f"{switch}: {cell.log()[-2000:]}")
            self.assertTrue(wait_until(lambda: cell.log().count("reconnected") > before, 10.0),
                            f"{switch}: {cell.log()[-3000:]}")
            self.assertTrue(wait_until(lambda: device + " (" not in cell.fault_message(), 10.0),
                            f"{switch}: {cell.status()}")
        # Logged by the device monitor's 50 ms poll, after the status has cleared.
        self.assertTrue(wait_until(lambda: "devices ok again" in cell.log(), 2.0), cell.log()[-2000:])

    def test_4_sigterm_stops_both_and_removes_the_directory(self):
        rc = self.cell.stop()
        self.assertEqual(rc, 0)
        self.assertFalse(os.path.exists(self.cell.dir))
        for pid in (self.cell.emulator_pid, self.cell.contourd_pid):
            with self.assertRaises(ProcessLookupError):
                os.kill(pid, 0)


class Script(unittest.TestCase):
    def test_an_unknown_mode_is_refused(self):
        r = subprocess.run([SCRIPT, "rs485"], capture_output=True, text=True, env=dict(os.environ, BUILD_DIR=BUILD))
        self.assertEqual(r.returncode, 2)
        self.assertIn("unknown mode 'rs485'", r.stderr)

    def test_when_contourd_dies_the_emulator_is_stopped_and_the_script_fails_naming_it(self):
        cell = Cell("serial")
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
