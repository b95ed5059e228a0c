#!/usr/bin/python3
"""A similar part, end to end through the built contourd on the simulated cell: a sample part
traced as the reference; a copy of it with a small bump (flash) put on the table and moved; the
copy located by touches, replayed in contact at that location, and the recording compared with
the reference by the location. A different part is refused and nothing is replayed on it.

The truth (the bump, the move) is known here only: the test writes the bumped part file, moves it
with SimMovePart and works out the pose and the outline the daemon should find; the daemon has
its touches and its recording.

Run with Debian's /usr/bin/python3. Environment: CONTOURD_BIN (the built contourd),
CONTOURD_PYTHON_DIR (the build's python/ directory: contour/v1/api_pb2.py, contourd_client),
CONTOURD_PARTS_DIR (sim/parts).
"""
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest

sys.path.insert(0, os.environ.get("CONTOURD_PYTHON_DIR", "build/python"))
from contour.v1 import api_pb2 as api  # noqa: E402
from contourd_client import Client, errors  # noqa: E402

PARTS = os.environ.get("CONTOURD_PARTS_DIR",
                       os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "sim", "parts"))

# The flash: a raised-cosine bump on the l-bracket's long bottom edge ((0, 0) to (80, 0) in the
# part's frame), centred 50 mm along it. Its curvature (h (2π/L)² / 2 ≈ 0.27 /mm at the foot)
# stays below the 2 mm tip's, so the tip can follow it.
BUMP_EDGE = 0
BUMP_CENTRE_MM = 50.0
BUMP_LENGTH_MM = 6.0
BUMP_HEIGHT_MM = 0.5
# The move of the bumped copy (SimMovePart: turn about the part's own origin, then shift).
MOVE = (14.0, -9.0, 8.0)


def rot(theta_deg, p):
    t = math.radians(theta_deg)
    return (p[0] * math.cos(t) - p[1] * math.sin(t), p[0] * math.sin(t) + p[1] * math.cos(t))


def apply(pose, p):
    """p' = R(theta) p + (x, y); pose = (x_mm, y_mm, theta_deg)."""
    r = rot(pose[2], p)
    return (r[0] + pose[0], r[1] + pose[1])


def inverse_apply(pose, p):
    return rot(-pose[2], (p[0] - pose[0], p[1] - pose[1]))


def with_bump(outline, edge, centre_mm, length_mm, height_mm, samples=13):
    """The outline with a raised-cosine bump standing out of edge `edge` (counter-clockwise
    polygon: outward is the edge direction turned clockwise), and the bump's peak (part frame)."""
    a, b = outline[edge], outline[(edge + 1) % len(outline)]
    ln = math.dist(a, b)
    u = ((b[0] - a[0]) / ln, (b[1] - a[1]) / ln)
    n = (u[1], -u[0])
    bump = []
    for k in range(1, samples - 1):
        s = centre_mm - length_mm / 2 + length_mm * k / (samples - 1)
        h = height_mm * (1 - math.cos(2 * math.pi * k / (samples - 1))) / 2
        bump.append((a[0] + u[0] * s + n[0] * h, a[1] + u[1] * s + n[1] * h))
    peak = (a[0] + u[0] * centre_mm + n[0] * height_mm, a[1] + u[1] * centre_mm + n[1] * height_mm)
    return outline[:edge + 1] + bump + outline[edge + 1:], peak


def truth_pose(part_pose, move):
    """The pose carrying the part as it lay onto it after SimMovePart(move): the move turns about
    the part's own origin o, so t = o - R o + d."""
    o = (part_pose["x_mm"], part_pose["y_mm"])
    ro = rot(move[2], o)
    return (o[0] - ro[0] + move[0], o[1] - ro[1] + move[1], move[2])


def distance_to_polygon(p, poly):
    best = math.inf
    for a, b in zip(poly, poly[1:] + poly[:1]):
        dx, dy = b[0] - a[0], b[1] - a[1]
        t = max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)))
        best = min(best, math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy))
    return best


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


class SimilarPart(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = tempfile.mkdtemp(prefix="cdt-similar-")
        cls.sock = os.path.join(cls.dir, "api.sock")
        cls.log = open(os.path.join(cls.dir, "contourd.log"), "w")
        cls.proc = subprocess.Popen(
            [os.environ["CONTOURD_BIN"], "--sim", "--sim-speed", "max", "--listen", "unix:" + cls.sock,
             "--db", os.path.join(cls.dir, "contours.db")], stdout=cls.log, stderr=cls.log)
        deadline = time.monotonic() + 20
        while True:
            try:
                cls.c = Client("unix:" + cls.sock, timeout=60)
                cls.c.status()
                break
            except errors.ContourdError:
                if time.monotonic() > deadline or cls.proc.poll() is not None:
                    raise RuntimeError("contourd did not start")
                time.sleep(0.05)

    @classmethod
    def tearDownClass(cls):
        cls.c.close()
        cls.proc.send_signal(signal.SIGTERM)
        code = cls.proc.wait(30)
        cls.log.close()
        if code == 0:
            shutil.rmtree(cls.dir, ignore_errors=True)
        assert code == 0, f"contourd exited {code}; log in {cls.dir}"

    def wait_idle(self, timeout_s=120):
        """Until the tracker is idle (a trace's or a locate's retreat ends after its record)."""
        deadline = time.monotonic() + timeout_s
        while self.c.status().activity != api.ACTIVITY_IDLE:
            self.assertLess(time.monotonic(), deadline, f"not idle: {self.c.status()}")
            time.sleep(0.02)

    def trace_reference(self, part_file, name):
        self.wait_idle()
        self.c.sim_place_part(part_file)
        info = self.c.trace(name=name, mode="continuous", timeout_s=300)
        self.assertTrue(info.closed and info.complete, info)
        self.wait_idle()
        return info

    def test_a_bumped_copy_is_located_replayed_in_contact_and_its_bump_found(self):
        c = self.c
        ref_file = os.path.join(PARTS, "l-bracket.json")
        part = json.load(open(ref_file))
        self.assertEqual(part.get("units", "mm"), "mm")
        ref = self.trace_reference(ref_file, "bracket-ref")

        # The bumped copy at the same pose, then moved.
        outline, peak_part = with_bump([tuple(p) for p in part["outline"]], BUMP_EDGE, BUMP_CENTRE_MM,
                                       BUMP_LENGTH_MM, BUMP_HEIGHT_MM)
        bumped = dict(part, name="l-bracket-flash", outline=[list(p) for p in outline])
        bumped_file = os.path.join(self.dir, "l-bracket-flash.json")
        with open(bumped_file, "w") as f:
            json.dump(bumped, f)
        c.sim_place_part(bumped_file)
        c.sim_move_part(*MOVE)
        pose0 = (part["pose"]["x_mm"], part["pose"]["y_mm"], part["pose"]["theta_deg"])
        truth = truth_pose(part["pose"], MOVE)
        moved_pose = (pose0[0] + MOVE[0], pose0[1] + MOVE[1], pose0[2] + MOVE[2])
        true_outline = [apply(moved_pose, p) for p in outline]

        # Locate.
        loc = c.locate(ref.id, timeout_s=300)
        print(f"\nlocated {loc.ok}: ({loc.x_mm:.3f}, {loc.y_mm:.3f}) mm, {loc.theta_deg:.3f} deg; truth "
              f"({truth[0]:.3f}, {truth[1]:.3f}), {truth[2]:.3f}; {len(loc.touches)} touches, "
              f"{loc.duration_s:.1f} s; {loc.message}", file=sys.stderr)
        self.assertTrue(loc.ok, loc.message)
        self.assertEqual(loc.method, "touches")
        self.assertLessEqual(len(loc.touches), 8)
        self.assertTrue(loc.x_determined and loc.y_determined and loc.theta_determined)
        self.assertLessEqual(abs(loc.x_mm - truth[0]), 0.1)
        self.assertLessEqual(abs(loc.y_mm - truth[1]), 0.1)
        self.assertLessEqual(abs(wrap_deg(loc.theta_deg - truth[2])), 0.1)

        # Contact replay at the location.
        self.wait_idle()
        r = c.replay(ref.id, location=loc.id, mode="contact", timeout_s=300)
        print(f"contact replay: {r}; reference trace {ref.duration_s:.2f} s", file=sys.stderr)
        self.assertIsNone(r["fault"], r)
        self.assertTrue(r["completed"], r)
        self.assertIsNotNone(r["contour_id"])
        rec, points = c.contour(r["contour_id"])
        self.assertTrue(rec.closed, rec)
        self.assertEqual(rec.fault, api.FAULT_NONE, rec)
        self.assertEqual(rec.parent_id, ref.id)
        self.assertEqual(rec.location_id, loc.id)
        self.assertGreater(r["duration_s"], 0.0)
        self.assertLessEqual(r["duration_s"], 0.5 * ref.duration_s)
        d = [distance_to_polygon((p.x_mm, p.y_mm), true_outline) for p in points]
        rms = math.sqrt(sum(x * x for x in d) / len(d))
        print(f"recording {rec.id}: {len(points)} points, RMS {rms:.3f} mm, max {max(d):.3f} mm against the "
              "true moved outline", file=sys.stderr)
        self.assertGreater(len(points), 50)
        self.assertLessEqual(rms, 0.15)

        # Compare by the location: the bump, on the reference, where the copy had it.
        cmp = c.compare(ref.id, rec.id, location=loc.id)
        print(f"compare: {json.dumps(cmp)}", file=sys.stderr)
        peak_ref = apply(pose0, peak_part)  # the reference's frame is the part as traced
        outs = [f for f in cmp["features"] if f["kind"] == "out"]
        self.assertEqual(len(cmp["features"]), 1, cmp["features"])
        self.assertEqual(len(outs), 1)
        f = outs[0]
        self.assertLessEqual(math.dist((f["x_mm"], f["y_mm"]), peak_ref), 1.5, (f, peak_ref))
        self.assertLessEqual(abs(f["height_mm"] - BUMP_HEIGHT_MM), 0.1, f)
        self.assertGreater(f["length_mm"], 1.0, f)
        self.assertLess(f["length_mm"], BUMP_LENGTH_MM + 2.0, f)

    def test_a_different_part_is_refused_and_nothing_is_replayed_on_it(self):
        c = self.c
        ref = self.trace_reference(os.path.join(PARTS, "l-bracket.json"), "bracket-ref-2")
        c.sim_place_part(os.path.join(PARTS, "square-60.json"))
        loc = c.locate(ref.id, timeout_s=300)
        print(f"\nsquare against the l-bracket: ok={loc.ok} after {len(loc.touches)} touches: "
              f"{loc.message}", file=sys.stderr)
        self.assertTrue(loc.done)
        self.assertFalse(loc.ok)
        self.assertIn("not part", loc.message)
        self.wait_idle()
        before = [x.id for x in c.contours()]
        q_before = list(c.status().joint_q_rad)
        with self.assertRaises(errors.InvalidArgument) as refused:
            c.replay(ref.id, location=loc.id, mode="contact", timeout_s=60)
        print(f"replay refused: {refused.exception}", file=sys.stderr)
        self.assertIn(str(loc.id), refused.exception.message)
        self.assertEqual([x.id for x in c.contours()], before)
        s = c.status()
        self.assertEqual(s.activity, api.ACTIVITY_IDLE)
        for q, q0 in zip(s.joint_q_rad, q_before):
            self.assertAlmostEqual(q, q0, delta=1e-4)


if __name__ == "__main__":
    unittest.main(verbosity=2)
