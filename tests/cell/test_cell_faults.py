#!/usr/bin/python3
"""The fault table's link and drive cases (docs/FAULTS.md) on the emulated cells, mid-trace: the
serial cell's Dynamixel arm line and FT 300 force line unplugged and back, and the CAN cell's
lost heartbeat and drive EMCY. Each case starts a continuous trace of the sample part with
contourctl, waits until points are recorded, throws an emulator fault switch (cell.fault) and
checks what the table promises:

1. the arm ends at rest and still (its joints from the status, unchanged over a window): backed
   off and risen to the safe height, with no contact force, where it can still be commanded (the
   force line lost); holding where it was when the arm itself cannot be commanded (its link or a
   drive gone: the drivers refuse commands while the arm is in fault, and the measured joints do
   not move, so no motion reached it);
2. the fault's code and message are in the status and in the stored contour;
3. every point recorded up to the fault is stored: the stored count equals the count the status
   gave at the fault, seq numbered without a gap;
4. the daemon keeps serving: status and the contour list answer;
5. once the cause is gone and the fault reset, no fault is left and a new trace records points:
   it is the next case's trace, faulted in its turn; after the last case of each cell it traces
   to the end, and closes.

Each case prints one "fault-table:" line with what it measured, in wall time (the emulators run
in real time, so these figures vary with the load and none is asserted): detect_s, from the
switch to the daemon's log line of the tracker's fault; safe_s, from there until a status first
showed the arm at rest (sampled every 0.25 s: an upper bound); link back, from the line's return
to the driver's "reconnected" log line; and reset to tracing, from `contourctl reset` to the new
trace's first point (the rise, the transit, the bias and the approach).

Environment: CONTOURD_BUILD_DIR, CONTOURD_SOURCE_DIR (cell_harness.py).
"""
import datetime
import json
import os
import re
import tempfile
import time
import unittest

from cell_harness import Cell, wait_until

# Points recorded before the fault is thrown: the trace is walking along the part.
MIN_POINTS = 20
# And where: on the sample part's (square-60's) top wall, clear of its corners (a trace that goes
# clockwise from the left wall gets there after about 40 mm), so that the fault, not a corner
# the trace was rounding on a loaded machine, is what the case sees.
ON_THE_TOP_WALL = {"y_min_mm": 25.0, "x_min_mm": -22.0, "x_max_mm": 10.0}
# Traces started to get one there (start_tracing).
ATTEMPTS = 3
# The speed along the part of a trace a case faults: at the default 60 mm/s the trace crosses
# that stretch of wall in half a second, less than a loaded machine's contourctl status calls
# can be relied on to catch; at 10 mm/s it takes 3 s. The closing trace goes at the default.
SLOW_SPEED_M_S = 0.01
# Joints that agree this closely are still: below one count of the serial cell's servos geared
# 4:1 (2 pi / 4096 / 4 = 0.38 mrad); a walking or backing-off arm moves far more in 0.25 s.
STILL_TOL_RAD = 3e-4
# How long the arm must stay still once at rest.
STILL_WINDOW_S = 0.6
# Generous guards against a hang, not bounds on how fast anything happens.
GUARD_S = 120.0


def log_time(line):
    """The wall time (seconds since the epoch) of a contourd log line ("2026-12-21 09:25:21.347
    level text"; local time), or None."""
    try:
        return datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S.%f").timestamp()
    except ValueError:
        return None


def log_lines_after(cell, pattern, t0):
    """contourd's log lines matching the regular expression `pattern`, stamped at or after wall
    time t0 (10 ms slack for the log's millisecond stamps), as (time, line)."""
    out = []
    for line in cell.log().splitlines():
        if re.search(pattern, line):
            t = log_time(line)
            if t is not None and t >= t0 - 0.01:
                out.append((t, line))
    return out


def wait_log_after(cell, pattern, t0, timeout_s=GUARD_S):
    """The first log line matching `pattern` after t0, as (time, line); None if none came."""
    found = []
    wait_until(lambda: found.extend(log_lines_after(cell, pattern, t0)[:1]) or found, timeout_s)
    return found[0] if found else None


def on_the_top_wall(s):
    tip, w = s["tip_mm"], ON_THE_TOP_WALL
    return (s["points"] >= MIN_POINTS and tip["y"] > w["y_min_mm"]
            and w["x_min_mm"] < tip["x"] < w["x_max_mm"])


def same_joints(a, b, tol=STILL_TOL_RAD):
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b))


class FaultCase(unittest.TestCase):
    """One emulated cell (MODE) shared by the cases of a subclass, in order."""

    MODE = None
    # A trace a case's recovery left walking, by mode, for the next case.
    carried = {}

    @classmethod
    def setUpClass(cls):
        cls.cell = Cell(cls.MODE)
        cls.rows = []

    @classmethod
    def tearDownClass(cls):
        for row in cls.rows:
            print(row, flush=True)
        cls.cell.stop()

    # ---- helpers ----

    def settle_idle(self):
        cell = self.cell
        self.assertTrue(wait_until(lambda: cell.status()["activity"] in ("idle", "fault"), GUARD_S),
                        cell.status())
        if cell.status()["activity"] == "fault":
            r = cell.ctl("reset", check=False)
            self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertTrue(wait_until(lambda: cell.status()["activity"] == "idle", GUARD_S), cell.status())

    def start_tracing(self):
        """A continuous trace walking along the part's top wall with MIN_POINTS recorded: (id,
        status). The trace the last case's recovery started, if it left one running. A trace that
        ends before it gets there (a loaded machine can stall an emulated device long enough for
        a fault of its own: sim/README.md "Stalls") is not this test's subject: it is printed and
        another started, up to ATTEMPTS in all."""
        cell = self.cell
        cid = FaultCase.carried.pop(self.MODE, None)
        seen = {}

        def tracing(s):
            return s["contour_id"] == cid and s["phase"] == "trace" and on_the_top_wall(s)

        def ended(s):
            return s["contour_id"] == cid and s["activity"] in ("idle", "fault")

        def settled():
            seen["s"] = cell.status()
            return tracing(seen["s"]) or ended(seen["s"])

        for attempt in range(1, ATTEMPTS + 1):
            if cid is None:
                self.settle_idle()
                cid = self.trace()
            self.assertTrue(wait_until(settled, GUARD_S), f"not tracing: {seen.get('s')}\n{cell.log()[-3000:]}")
            s = seen["s"]
            if tracing(s):
                return cid, s
            print(f"\n{self.MODE}: attempt {attempt}: trace {cid} ended before the fault was thrown: "
                  f"{s['activity']}, {s['fault']}; stalls: {cell.stalls()[-5:]}", flush=True)
            cid = None
        self.fail(f"{ATTEMPTS} traces ended before they reached the part's top wall: {seen.get('s')}")

    def trace(self, slow=True):
        """contourctl trace (continuous, not waited for): the new contour's id. slow: at
        SLOW_SPEED_M_S, for a case to throw its fault in."""
        args = ["--param", f"tangential_speed_m_s={SLOW_SPEED_M_S}"] if slow else []
        r = self.cell.ctl("trace", "--mode", "continuous", *args, "--json", check=False)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        return json.loads(r.stdout)["id"]

    def wait_fault(self, cid):
        """Waits until the tracker is in fault for contour cid; the status then."""
        cell = self.cell
        seen = {}

        def faulted():
            s = cell.status()
            seen["s"] = s
            return s["activity"] == "fault" and s["contour_id"] == cid

        self.assertTrue(wait_until(faulted, GUARD_S), f"no fault: {seen.get('s')}\n{cell.log()[-3000:]}")
        return seen["s"]

    def wait_rest(self, what):
        """The arm at rest: in fault and its joints unchanged over 0.25 s; then the joints stay so
        over STILL_WINDOW_S more. Returns (the status at rest, the wall time it was first seen)."""
        cell = self.cell
        end = time.monotonic() + GUARD_S
        while True:
            t1, s1 = time.time(), cell.status()
            time.sleep(0.25)
            s2 = cell.status()
            if s1["activity"] == s2["activity"] == "fault" and same_joints(s1["joint_q_rad"], s2["joint_q_rad"]):
                break
            self.assertLess(time.monotonic(), end, f"{what}: the arm did not come to rest: {s2}")
        window_end = time.monotonic() + STILL_WINDOW_S
        while time.monotonic() < window_end:
            s = cell.status()
            self.assertTrue(same_joints(s1["joint_q_rad"], s["joint_q_rad"]),
                            f"{what}: the arm moved at rest:\n{s1['joint_q_rad']}\n{s['joint_q_rad']}")
            self.assertEqual(s["activity"], "fault", s)
            time.sleep(0.05)
        return s1, t1

    def exported(self, cid):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "c.json")
            self.cell.ctl("export", str(cid), "--format", "json", "-o", path)
            with open(path) as f:
                return json.load(f)

    def expect_recorded(self, what, cid, at_fault, seen_before, code, status_parts, stored_parts):
        """The fault in the status (its message as the first status in fault gave it, while the
        cause was on) and in the stored contour, every point recorded up to the fault stored, and
        the daemon serving another client. Returns the stored contour (export)."""
        cell = self.cell
        s = cell.status()
        self.assertEqual((s["fault"] or {}).get("code"), code, f"{what}: status {s}")
        self.assertEqual((at_fault["fault"] or {}).get("code"), code, f"{what}: status {at_fault}")
        for part in status_parts:
            self.assertIn(part, at_fault["fault"]["message"], f"{what}: status fault message")
        self.assertTrue(wait_until(lambda: not json.loads(cell.ctl("show", str(cid), "--json").stdout)["in_progress"],
                                   GUARD_S), f"{what}: contour {cid} still in progress")
        shown = json.loads(cell.ctl("show", str(cid), "--json").stdout)
        doc = self.exported(cid)
        for stored in (shown, doc):
            self.assertEqual((stored["fault"] or {}).get("code"), code, f"{what}: stored {stored['fault']}")
            for part in stored_parts:
                self.assertIn(part, stored["fault"]["message"], f"{what}: stored fault message")
            self.assertFalse(stored["complete"], what)
            self.assertFalse(stored["closed"], what)
        # Every point the tracker recorded (the status counts them) is in the store, in order.
        seqs = [p["seq"] for p in doc["points"]]
        self.assertEqual(seqs, list(range(len(seqs))), f"{what}: gaps in seq")
        self.assertEqual(len(seqs), shown["points"], what)
        self.assertEqual(len(seqs), doc["point_count"], what)
        self.assertEqual(at_fault["contour_id"], cid, what)
        self.assertEqual(len(seqs), at_fault["points"], f"{what}: stored vs recorded at the fault")
        self.assertEqual(len(seqs), s["points"], f"{what}: stored vs the status now")
        self.assertGreaterEqual(len(seqs), seen_before, what)
        self.expect_serving(what, cid)
        return doc

    def expect_serving(self, what, cid):
        # Each contourctl call is a new client.
        s = self.cell.status()
        self.assertIn(s["activity"], ("idle", "fault", "tracing"), f"{what}: {s}")
        ids = [c["id"] for c in json.loads(self.cell.ctl("list", "--json").stdout)]
        self.assertIn(cid, ids, f"{what}: the list")

    def reset_and_trace(self, what, to_the_end):
        """contourctl reset, then a new trace that records points. to_the_end: it must close;
        else it is left walking for the next case, which faults it in its turn. Returns the wall
        time from the reset to the new trace's first point."""
        cell = self.cell
        t0 = time.monotonic()
        r = cell.ctl("reset", check=False)
        self.assertEqual(r.returncode, 0, f"{what}: reset: {r.stdout}{r.stderr}")
        self.assertTrue(wait_until(lambda: cell.status()["activity"] == "idle", GUARD_S),
                        f"{what}: not idle after the reset: {cell.status()}")
        s = cell.status()
        self.assertIsNone(s["fault"], f"{what}: a fault stayed after the reset: {s}")
        cid = self.trace(slow=not to_the_end)
        seen = {}

        def recording():
            seen["s"] = cell.status()
            return seen["s"]["contour_id"] == cid and seen["s"]["points"] > 0

        self.assertTrue(wait_until(recording, GUARD_S), f"{what}: the new trace recorded nothing: {seen.get('s')}")
        first = time.monotonic()
        if not to_the_end:
            FaultCase.carried[self.MODE] = cid
            return first - t0
        self.assertTrue(wait_until(lambda: not json.loads(cell.ctl("show", str(cid), "--json").stdout)["in_progress"],
                                   GUARD_S), f"{what}: the new trace did not end")
        info = json.loads(cell.ctl("show", str(cid), "--json").stdout)
        self.assertTrue(info["closed"] and info["complete"] and info["fault"] is None,
                        f"{what}: the new trace did not close: {info}\n{cell.log()[-3000:]}")
        return first - t0

    def walked_on(self, before):
        """How far the tip went on tracing after the switch, until the trace stopped (mm, along a
        straight wall: from the tip before the switch to the last tip seen tracing)."""
        last = before
        end = time.monotonic() + GUARD_S
        while time.monotonic() < end:
            s = self.cell.status()
            if s["phase"] != "trace" or s["activity"] != "tracing":
                break
            last = s
            time.sleep(0.01)
        a, b = before["tip_mm"], last["tip_mm"]
        return ((a["x"] - b["x"]) ** 2 + (a["y"] - b["y"]) ** 2) ** 0.5

    def row(self, what, detect_s, walked_mm, safe_s, kept, back, reset_s, doc, end):
        f = doc["fault"]
        self.rows.append(f"fault-table: {what} | detect_s {detect_s:.3f} | walked on {walked_mm:.1f} mm "
                         f"| {end}, safe_s <= {safe_s:.3f} "
                         f"| points kept {kept} | {back} | reset to tracing again {reset_s:.2f} s "
                         f"| {f['code']}: {f['message']}")

    def run_case(self, what, switch, code, status_parts, stored_parts, backs_off, clear=None,
                 back_after_s=None, last=False):
        """The whole case. backs_off: the arm can still be commanded and backs off and rises;
        else it holds where it was. clear: the switch that takes the cause away (None: it goes by
        itself after back_after_s, a line plugged in again). A failure is given with the
        daemon's log lines of the trace and its faults, and leaves the emulator's switches off
        for the next case."""
        self.addCleanup(self.cell.fault, "clear")
        if clear is not None:
            self.addCleanup(self.cell.fault, clear)
        try:
            self._run_case(what, switch, code, status_parts, stored_parts, backs_off, clear, back_after_s, last)
        except AssertionError as e:
            lines = [line for line in self.cell.log().splitlines()
                     if "tracker" in line or "fault" in line or "link" in line or "reset" in line.lower()]
            stalls = self.cell.stalls()
            raise AssertionError(f"{e}\ncontourd log (tracker, faults, links, resets):\n  " + "\n  ".join(lines[-40:])
                                 + f"\nemulator ({self.cell.emulator_scheduling}): {len(stalls)} stalls"
                                 + "".join("\n  " + line for line in stalls[-10:])) from None

    def _run_case(self, what, switch, code, status_parts, stored_parts, backs_off, clear, back_after_s, last):
        cell = self.cell
        cid, before = self.start_tracing()
        t_switch = time.time()
        cell.fault(switch)
        walked_mm = self.walked_on(before)
        fault_line = wait_log_after(cell, r"tracker: \w+ \(fault ", t_switch)
        self.assertIsNotNone(fault_line, f"{what}: no tracker fault logged\n{cell.log()[-3000:]}")
        at_fault = self.wait_fault(cid)
        rest, t_rest = self.wait_rest(what)
        params = self.exported(cid)["params"]
        if backs_off:
            self.assertGreater(rest["tip_mm"]["z"], params["safe_height_m"] * 1e3 - 1.0,
                               f"{what}: the tip did not rise clear: {rest}")
        else:
            # Held where the fault found it: the joints at rest are those of the first status in
            # fault (no back-off, no drift).
            self.assertTrue(same_joints(at_fault["joint_q_rad"], rest["joint_q_rad"], 2e-3),
                            f"{what}: the arm moved after the fault:\n{at_fault}\n{rest}")
            # Holding does not press: the probe keeps about the tracing force, far below a jam.
            self.assertLess(rest["force_n"]["magnitude"], params["f_jam_n"], f"{what}: {rest}")
        doc = self.expect_recorded(what, cid, at_fault, before["points"], code, status_parts, stored_parts)
        # The cause goes: a switch, or the line's own return.
        back = "cause cleared by a switch"
        if clear is not None:
            cell.fault(clear)
        else:
            line = wait_log_after(cell, "reconnected", t_switch)
            self.assertIsNotNone(line, f"{what}: the link did not come back\n{cell.log()[-3000:]}")
            self.assertIsNotNone(wait_log_after(cell, "devices ok again", t_switch),
                                 f"{what}: the devices did not recover\n{cell.log()[-3000:]}")
            back = f"line back to reconnected {line[0] - (t_switch + back_after_s):.2f} s"
            s = cell.status()
            # Still in fault (a reset is the operator's), the arm where it rested.
            self.assertEqual(s["activity"], "fault", s)
            self.assertTrue(same_joints(rest["joint_q_rad"], s["joint_q_rad"]),
                            f"{what}: the arm moved once its link was back:\n{rest}\n{s}")
            if backs_off:
                # The sensor reads again: nothing touches the probe.
                self.assertLess(s["force_n"]["magnitude"], 1.0, f"{what}: {s}")
        reset_s = self.reset_and_trace(what, last)
        end = "backed off and rose" if backs_off else "held"
        # The log's stamps are whole milliseconds: a fault within the switch's millisecond reads
        # as 0.
        self.row(what, max(0.0, fault_line[0] - t_switch), walked_mm, max(0.0, t_rest - fault_line[0]), len(doc["points"]), back,
                 reset_s, doc, end)


class SerialCellFaults(FaultCase):
    MODE = "serial"
    # Seconds a hung-up line stays away: long enough to see the arm at rest and the contour stored
    # (after the back-off, about 1 s) while it is gone; the stored message names the device's
    # cause only while the device is down.
    DOWN_S = 3.0

    def test_1_arm_line_unplugged_mid_trace_holds_and_recovers_after_reset(self):
        # The Dynamixel chain's line goes: nothing can command the arm, which holds where it was
        # (its servos keep their last goal; the bus watchdog stops them should the daemon die).
        # Once the line is back the driver reconnects and holds the present position; the joints
        # it then reads are those at the fault, so nothing moved the arm meanwhile.
        self.run_case("serial arm line unplugged and back", f"arm-hangup={self.DOWN_S}", "ARM",
                      ["the arm driver reports a fault in trace", "serial device hung up"],
                      ["the arm driver reports a fault in trace", "serial device hung up"],
                      backs_off=False, back_after_s=self.DOWN_S)

    def test_2_force_line_unplugged_mid_trace_backs_off_and_recovers_after_reset(self):
        # The FT 300's line goes: no new force sample, the trace backs off and rises without the
        # force (the arm can still be commanded); the force reads again once the line is back.
        self.run_case("serial force line unplugged and back", f"force-hangup={self.DOWN_S}", "SENSOR_STALE",
                      ["sensor stale", "serial device hung up"], ["sensor stale", "serial device hung up"],
                      backs_off=True, back_after_s=self.DOWN_S, last=True)


class CanCellFaults(FaultCase):
    MODE = "can"

    def test_1_lost_heartbeat_mid_trace_holds_and_reset_boots_the_node_again(self):
        # Node 3 stops its heartbeat (it keeps working): after heartbeat_timeout_s the master
        # calls it lost, the arm faults and holds (the driver refuses commands in fault).
        self.run_case("CAN heartbeat lost (node 3)", "can-heartbeat-stop=3", "ARM",
                      ["the arm driver reports a fault in trace", "node 3 (joint 3): heartbeat lost"],
                      ["the arm driver reports a fault in trace", "node 3 (joint 3): heartbeat lost"],
                      backs_off=False, clear="can-heartbeat-stop=off")

    def test_2_drive_emcy_mid_trace_holds_and_reset_clears_it(self):
        # Node 3 enters Fault and sends EMCY 0x8611 (following error): the arm faults and holds.
        # The drive's fault stays until the reset's fault reset ("clear" leaves it).
        self.run_case("drive EMCY 0x8611 (node 3)", "can-drive-fault=3:0x8611", "ARM",
                      ["the arm driver reports a fault in trace", "node 3 (joint 3): EMCY 0x8611"],
                      ["the arm driver reports a fault in trace", "node 3 (joint 3): EMCY 0x8611"],
                      backs_off=False, clear="clear", last=True)


if __name__ == "__main__":
    unittest.main(verbosity=2)
