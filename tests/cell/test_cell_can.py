#!/usr/bin/python3
"""The whole CAN chain: scripts/emulated-cell can (five emulated CiA 402 drives and an ATI Net F/T
box on one emulated CAN bus, backed by the simulated cell, and contourd on its hardware backend
with driver = "canopen" and driver = "ati-can" on that bus), driven with contourctl; the traced
contour is scored with contour-sim score against the part's true outline and held to the
in-process simulator's bounds (tests/sim/test_sim_trace.cpp: closed, no fault, RMS <= 0.25 mm,
max <= 1 mm, coverage >= 90 %). Helpers: cell_harness.py (shared with test_cell_serial.py).

Environment: CONTOURD_BUILD_DIR, CONTOURD_SOURCE_DIR; CELL_TRACE_MODES ("continuous" by default,
"stepwise", or both).
"""
import os
import time
import unittest

from cell_harness import Cell, trace_modes, trace_within_bounds, wait_until


class CanCell(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.cell = Cell("can")

    @classmethod
    def tearDownClass(cls):
        cls.cell.stop()

    def test_1_the_daemon_runs_on_the_hardware_backend_on_the_emulated_can_bus(self):
        cell = self.cell
        st = cell.status()
        self.assertEqual(st["backend"], "hardware")
        self.assertEqual(st["activity"], "idle")
        bus = "unix:" + os.path.join(cell.dir, "can.sock")
        self.assertIn(f"arm: canopen:{bus} (nodes 1-5)", cell.log("emulator.log"))
        log = cell.log()
        self.assertIn(f"canopen arm on {bus}", log)
        self.assertIn("configured 5 nodes", log)
        self.assertIn(f"ati-can force table 0x010 on {bus}", log)

    def test_2_traces_close_within_the_simulator_bounds(self):
        # One trace per mode, no retry; the emulator's stalls during it are printed
        # (cell_harness.py).
        for mode in trace_modes():
            with self.subTest(mode=mode):
                trace_within_bounds(self, self.cell, mode)

    def test_3_a_drive_fault_reaches_the_status_and_reset_recovers_it_without_a_jump(self):
        cell = self.cell
        # A fault a failed trace left (reported by test_2) is not this test's subject.
        if cell.status()["activity"] == "fault":
            cell.ctl("reset", check=False)
        self.assertTrue(wait_until(lambda: cell.status()["activity"] == "idle", 20.0), cell.status())
        q_before = cell.status()["joint_q_rad"]
        cell.fault("can-drive-fault=3:0x8611")
        self.assertTrue(wait_until(lambda: "EMCY 0x8611" in cell.fault_message(), 5.0),
                        f"{cell.status()}\n{cell.log()[-2000:]}")
        msg = cell.fault_message()
        self.assertIn("node 3", msg)
        self.assertIn("canopen arm on", msg)
        # The daemon's device monitor logs the change within its 50 ms poll, after the status
        # already shows it.
        self.assertTrue(wait_until(lambda: "device fault: arm" in cell.log(), 2.0), cell.log()[-2000:])
        r = cell.ctl("reset", check=False)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertTrue(wait_until(lambda: "EMCY" not in cell.fault_message(), 5.0),
                        f"{cell.status()}\n{cell.log()[-2000:]}")
        time.sleep(0.3)
        q_after = cell.status()["joint_q_rad"]
        for a, b in zip(q_before, q_after):
            self.assertAlmostEqual(a, b, delta=0.01)

    def test_4_sigterm_stops_both_and_removes_the_directory(self):
        rc = self.cell.stop()
        self.assertEqual(rc, 0)
        self.assertFalse(os.path.exists(self.cell.dir))
        for pid in (self.cell.emulator_pid, self.cell.contourd_pid):
            with self.assertRaises(ProcessLookupError):
                os.kill(pid, 0)


class CanCellProfilePosition(unittest.TestCase):
    """The drives in profile position (0x6060 = 1, --can-mode pp: set-point handshake, the drive's
    own trapezoid at the profile values the script derives from the servos' limits)."""

    @classmethod
    def setUpClass(cls):
        cls.cell = Cell("can", "--can-mode", "pp")

    @classmethod
    def tearDownClass(cls):
        cls.cell.stop()

    def test_traces_close_within_the_simulator_bounds_in_profile_position(self):
        self.assertIn('mode = "pp"', open(os.path.join(self.cell.dir, "contourd.toml")).read())
        for mode in trace_modes():
            with self.subTest(mode=mode):
                trace_within_bounds(self, self.cell, mode)


if __name__ == "__main__":
    unittest.main(verbosity=2)
