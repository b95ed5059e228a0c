"""The Python client (clients/python/contourd_client) against the real daemon.

Run by ctest as ``/usr/bin/python3 -m unittest test_python_client`` with PYTHONPATH holding
<build>/python (the generated contour.v1 modules and the copied package) and CONTOURD_BIN naming
the daemon. Starts one ``contourd --sim --sim-speed max`` on a temporary socket for the module.
"""

import csv
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import unittest

import contourd_client
from contourd_client import Client, api_pb2, errors
from contourd_client.client import encode_varint32, frame

CONTOURD_BIN = os.environ.get("CONTOURD_BIN", "")
EXAMPLE = os.environ.get("CONTOURD_EXAMPLE", "")

_dir = None
_proc = None
ADDRESS = None
TCP_ADDRESS = None
TOKEN_FILE = None


def setUpModule():
    global _dir, _proc, ADDRESS
    if not CONTOURD_BIN or not os.access(CONTOURD_BIN, os.X_OK):
        raise RuntimeError(f"CONTOURD_BIN does not name the daemon: '{CONTOURD_BIN}'")
    _dir = tempfile.mkdtemp(prefix="contourd-py-")
    sock = os.path.join(_dir, "api.sock")
    ADDRESS = "unix:" + sock
    global TCP_ADDRESS
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    TCP_ADDRESS = "tcp:127.0.0.1:%d" % probe.getsockname()[1]
    probe.close()
    # TCP clients need a token (mode 0600: the daemon refuses a token file others can read).
    global TOKEN_FILE
    TOKEN_FILE = os.path.join(_dir, "operator.token")
    with open(os.open(TOKEN_FILE, os.O_WRONLY | os.O_CREAT, 0o600), "w") as f:
        f.write("py-client-operator-token-0123456789\n")
    log = open(os.path.join(_dir, "contourd.log"), "w")
    _proc = subprocess.Popen([CONTOURD_BIN, "--sim", "--sim-speed", "max", "--listen", ADDRESS,
                              "--listen", TCP_ADDRESS, "--operator-token-file", TOKEN_FILE,
                              "--db", os.path.join(_dir, "contours.db")],
                             stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while True:
        if _proc.poll() is not None:
            raise RuntimeError("contourd exited at start:\n" + daemon_log())
        try:
            with Client(ADDRESS, timeout=5) as c:
                c.status()
            break
        except contourd_client.ContourdError:
            if time.monotonic() > deadline:
                raise RuntimeError("contourd did not answer within 30 s:\n" + daemon_log())
            time.sleep(0.02)


def tearDownModule():
    if _proc is not None and _proc.poll() is None:
        _proc.send_signal(signal.SIGTERM)
        try:
            _proc.wait(20)
        except subprocess.TimeoutExpired:
            _proc.kill()
            _proc.wait()
    if _dir:
        shutil.rmtree(_dir, ignore_errors=True)


def daemon_log():
    try:
        with open(os.path.join(_dir, "contourd.log")) as f:
            return f.read()
    except OSError:
        return ""


def wait_idle(c, timeout_s=60):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        s = c.status()
        if s.activity in (api_pb2.ACTIVITY_IDLE, api_pb2.ACTIVITY_FAULT):
            return s
        time.sleep(0.02)
    raise AssertionError("tracker not idle after %.0f s" % timeout_s)


class Connection(unittest.TestCase):
    def test_connect_error_names_the_address(self):
        addr = "unix:" + os.path.join(_dir, "nobody.sock")
        with self.assertRaises(errors.ConnectError) as cm:
            Client(addr)
        self.assertEqual(str(cm.exception), f"cannot connect to {addr}: No such file or directory")

    def test_connects_over_loopback_tcp(self):
        with Client(TCP_ADDRESS, token_file=TOKEN_FILE) as c:
            self.assertEqual(c.role, "operator")
            self.assertEqual(c.status().backend, "sim")
            self.assertEqual(c.status().role, "operator")
            self.assertIn(TCP_ADDRESS, list(c.config().listen))

    def test_tcp_without_a_token_is_unauthenticated_and_the_env_names_the_file(self):
        with Client(TCP_ADDRESS) as c:
            self.assertIsNone(c.role)
            with self.assertRaises(errors.Unauthenticated) as cm:
                c.status()
            self.assertIn("Authenticate", cm.exception.message)
        os.environ["CONTOURD_TOKEN_FILE"] = TOKEN_FILE
        try:
            with Client(TCP_ADDRESS) as c:
                self.assertEqual(c.role, "operator")
        finally:
            del os.environ["CONTOURD_TOKEN_FILE"]

    def test_bad_address_is_a_value_error(self):
        for bad in ["http://x", "tcp:host", "tcp:host:0", "unix:"]:
            with self.assertRaises(ValueError, msg=bad):
                Client(bad)

    def test_default_address_follows_contourd_addr(self):
        old = os.environ.get("CONTOURD_ADDR")
        os.environ["CONTOURD_ADDR"] = ADDRESS
        try:
            with Client() as c:
                self.assertEqual(c.address, ADDRESS)
                self.assertEqual(c.status().backend, "sim")
        finally:
            if old is None:
                del os.environ["CONTOURD_ADDR"]
            else:
                os.environ["CONTOURD_ADDR"] = old

    def test_varint_framing_round_trips(self):
        for n in [0, 1, 127, 128, 300, 16383, 16384, 1 << 20, (1 << 32) - 1]:
            enc = encode_varint32(n)
            self.assertEqual(contourd_client.client.decode_varint32(enc + b"tail"), (n, len(enc)))
        self.assertIsNone(contourd_client.client.decode_varint32(b"\x80\x80"))


class Requests(unittest.TestCase):
    def setUp(self):
        self.c = Client(ADDRESS)

    def tearDown(self):
        self.c.close()

    def test_status_and_config(self):
        s = self.c.status()
        self.assertEqual(s.backend, "sim")
        self.assertGreater(len(s.joint_q_rad), 0)
        cfg = self.c.config()
        self.assertEqual(cfg.backend, "sim")
        self.assertIn(ADDRESS, list(cfg.listen))
        self.assertIn("step_m", cfg.default_params)

    def test_lease_is_exclusive_and_ends_with_the_connection(self):
        self.assertTrue(self.c.acquire_control().holder)
        with Client(ADDRESS) as other:
            with self.assertRaises(errors.LeaseHeld) as cm:
                other.acquire_control()
            self.assertEqual(cm.exception.code_name, "LEASE_HELD")
            with self.assertRaises((errors.NotLeaseHolder, errors.LeaseHeld)):
                other.home()
        self.c.close()
        deadline = time.monotonic() + 5
        with Client(ADDRESS) as other:
            while True:
                try:
                    self.assertTrue(other.acquire_control().holder)
                    break
                except errors.LeaseHeld:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.02)

    def test_missing_contour_is_not_found(self):
        with self.assertRaises(errors.NotFound) as cm:
            self.c.get_contour(987654)
        self.assertIsInstance(cm.exception, errors.ApiError)
        self.assertEqual(cm.exception.code, api_pb2.Error.NOT_FOUND)
        with self.assertRaises(errors.NotFound):
            self.c.delete_contour(987654)

    def test_bad_parameter_is_invalid_argument_naming_it(self):
        self.c.acquire_control()
        with self.assertRaises(errors.InvalidArgument) as cm:
            self.c.start_trace(name="bad", params={"warp_factor": 9})
        self.assertIn("warp_factor", str(cm.exception))
        with self.assertRaises(errors.InvalidArgument) as cm:
            self.c.start_trace(name="bad", params={"step_m": -1})
        self.assertIn("step_m", str(cm.exception))

    def test_calibrations_listed_shown_used_and_cleared(self):
        # Records put in the daemon's database directly (the procedure that makes them is
        # tested on its own); the client reads and switches them through the daemon.
        import sqlite3
        db = sqlite3.connect(os.path.join(_dir, "contours.db"), timeout=10)
        rows = [(1, "calibrated", "[1000, 1000, 800, 500, 300]", "[950, 1040, 810, 505, 300]"),
                (0, "the artefact does not match what was touched", "[]", "[]")]
        ids = []
        for ok, message, nominal, stiffness in rows:
            cur = db.execute(
                "INSERT INTO calibrations (created_unix_ms, done, ok, message, artefact, backend,"
                " nominal_stiffness_json, stiffness_json, residual_after_m)"
                " VALUES (1700000000000, 1, ?, ?, 'plate.json', 'sim', ?, ?, 0.00002)",
                (ok, message, nominal, stiffness))
            ids.append(cur.lastrowid)
        db.commit()
        db.close()
        ok_id, refused_id = ids
        wait_idle(self.c)
        listed = self.c.calibrations()
        self.assertGreaterEqual(listed.total, 2)
        self.assertEqual(listed.calibrations[0].id, refused_id)  # newest first
        shown = self.c.calibration(ok_id)
        self.assertTrue(shown.ok)
        self.assertEqual(list(shown.stiffness_n_m_per_rad), [950, 1040, 810, 505, 300])
        self.assertAlmostEqual(shown.residual_after_mm, 0.02)
        with self.assertRaises(errors.InvalidArgument) as cm:
            self.c.use_calibration(refused_id)
        self.assertIn("does not match", str(cm.exception))
        used = self.c.use_calibration(ok_id)
        self.assertTrue(used.active)
        self.assertEqual(self.c.status().calibration_id, ok_id)
        self.assertEqual(self.c.calibration(0).id, ok_id)  # 0: the active one
        self.assertEqual(self.c.calibrations().active_id, ok_id)
        self.c.clear_calibration()
        self.assertEqual(self.c.status().calibration_id, 0)
        with self.assertRaises(errors.NotFound):
            self.c.calibration(0)
        with self.assertRaises(ValueError):
            self.c.calibrate(os.path.join(_dir, "plate.json"), only="everything")
        with self.assertRaises(FileNotFoundError):
            self.c.calibrate(os.path.join(_dir, "no-such-plate.json"))

    def test_sim_part_requests_place_move_and_remove_without_the_lease(self):
        original = self.c.config().object
        bracket = os.path.join(os.path.dirname(original), "l-bracket.json")
        try:
            placed = self.c.sim_place_part(bracket)
            self.assertEqual(placed.name, "l-bracket")
            self.assertEqual(placed.vertex_count, 6)
            self.assertEqual(self.c.config().object, bracket)
            self.assertIn("turned 10 deg", self.c.sim_move_part(2, -1.5, 10).message)
            self.assertEqual(self.c.sim_remove_part().message, "part taken off the table")
            with self.assertRaises(errors.InvalidArgument) as cm:
                self.c.sim_move_part(dx_mm=float("inf"))
            self.assertEqual(cm.exception.field, "sim_move_part.dx_mm")
            bad = os.path.join(_dir, "two-vertices.json")
            with open(bad, "w") as f:
                json.dump({"units": "mm", "outline": [[0, 0], [10, 0]], "height_mm": 5}, f)
            with self.assertRaises(errors.InvalidArgument) as cm:
                self.c.sim_place_part(bad)
            self.assertEqual(cm.exception.message,
                             bad + ": outline has 2 vertices, needs at least 3")
        finally:
            self.c.sim_place_part(original)
        self.assertEqual(self.c.config().object, original)

    def test_garbage_frame_gets_malformed_frame_and_the_connection_survives(self):
        body = b"\xff\xff\xff\xff garbage"
        self.c.send_bytes(encode_varint32(len(body)) + body)
        deadline = time.monotonic() + 5
        msg = None
        while msg is None and time.monotonic() < deadline:
            m = self.c._read_message(deadline)
            if m is not None and m.WhichOneof("kind") == "response":
                msg = m
        self.assertIsNotNone(msg)
        self.assertEqual(msg.response.error.code, api_pb2.Error.MALFORMED_FRAME)
        self.assertEqual(self.c.status().backend, "sim")

    def test_oversized_frame_is_refused_then_the_connection_closes(self):
        with Client(ADDRESS) as c:
            c.send_bytes(encode_varint32(8 << 20))   # announces 8 MiB, over the 1 MiB limit
            deadline = time.monotonic() + 5
            msg = c._read_message(deadline)
            self.assertIsNotNone(msg)
            self.assertEqual(msg.response.error.code, api_pb2.Error.FRAME_TOO_LARGE)
            with self.assertRaises(errors.ProtocolError):
                c.status()

    def test_request_without_body_is_unknown_request(self):
        req = api_pb2.Request()
        with self.assertRaises(errors.UnknownRequest):
            self.c.call(req)

    def test_subscribe_yields_status_at_the_requested_rate(self):
        t0 = time.monotonic()
        seqs = []
        for s in self.c.subscribe(rate_hz=20):
            self.assertIsInstance(s, api_pb2.Status)
            seqs.append(s.seq)
            if len(seqs) == 10:
                break
        elapsed = time.monotonic() - t0
        self.assertEqual(seqs, sorted(seqs))
        self.assertGreater(elapsed, 0.3)   # 10 updates at 20 Hz take about 0.5 s
        self.assertLess(elapsed, 5.0)
        # Unsubscribed: requests still work and no more pushes pile up.
        self.assertEqual(self.c.status().backend, "sim")

    def test_lease_holder_shows_the_client_name_to_others(self):
        other = Client(ADDRESS)
        try:
            self.c.acquire_control(client_name="py-client test")
            s = other.status()
            self.assertTrue(s.lease_holder.startswith("py-client test ("), s.lease_holder)
            self.assertNotEqual(s.lease_holder_session_id, 0)
            self.c.release_control()
            self.assertEqual(other.status().lease_holder, "")
            with self.assertRaises(errors.InvalidArgument) as cm:
                self.c.acquire_control(client_name="x" * 65)
            self.assertIn("acquire_control.client_name", str(cm.exception))
        finally:
            other.close()


class TraceReplayExport(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.c = Client(ADDRESS)
        wait_idle(cls.c)
        cls.statuses = []
        cls.info = cls.c.trace(name="py-trace", timeout_s=300, on_status=cls.statuses.append)

    @classmethod
    def tearDownClass(cls):
        cls.c.close()

    def test_trace_closes_and_is_stored(self):
        self.assertTrue(self.info.closed, daemon_log())
        self.assertFalse(self.info.in_progress)
        self.assertEqual(self.info.name, "py-trace")
        self.assertGreater(self.info.point_count, 20)
        self.assertIn(self.info.id, [i.id for i in self.c.contours()])
        self.assertTrue(self.statuses, "on_status was never called")

    def test_contour_pages_hold_every_point_in_order(self):
        info, points = self.c.contour(self.info.id)
        self.assertEqual(len(points), info.point_count)
        self.assertEqual([p.seq for p in points], list(range(len(points))))
        page = self.c.get_contour(self.info.id, offset=5, limit=7)
        self.assertEqual([p.seq for p in page.points], list(range(5, 12)))
        self.assertTrue(page.more)

    def test_csv_export_matches_contourctl_format(self):
        out = io.StringIO()
        n = self.c.export_csv(self.info.id, out)
        rows = list(csv.reader(io.StringIO(out.getvalue())))
        self.assertEqual(rows[0][:8], ["seq", "t_s", "x_mm", "y_mm", "raw_x_mm", "raw_y_mm", "fx_n", "fy_n"])
        self.assertTrue(all(h == f"q{i + 1}_rad" for i, h in enumerate(rows[0][8:])))
        self.assertEqual(len(rows) - 1, n)
        self.assertTrue(all(len(r) == len(rows[0]) for r in rows))
        _, points = self.c.contour(self.info.id)
        for r, p in zip(rows[1:], points):
            self.assertEqual(int(r[0]), p.seq)
            self.assertAlmostEqual(float(r[2]), p.x_mm, delta=0.5e-4)
            self.assertAlmostEqual(float(r[3]), p.y_mm, delta=0.5e-4)

    def test_json_export_holds_metadata_and_points(self):
        out = io.StringIO()
        n = self.c.export_json(self.info.id, out)
        doc = json.loads(out.getvalue())
        for k in ["id", "name", "mode", "params", "closed", "complete", "perimeter_mm", "duration_s", "fault"]:
            self.assertIn(k, doc)
        self.assertEqual(doc["id"], self.info.id)
        self.assertEqual(len(doc["points"]), n)
        self.assertIsNone(doc["fault"])

    def test_points_subscription_yields_the_last_contour_from_its_first_point(self):
        wait_idle(self.c)
        cid = self.c.status().contour_id
        _, stored = self.c.contour(cid)
        got = []
        statuses = 0
        for m in self.c.subscribe(rate_hz=20, points=True):
            if isinstance(m, api_pb2.Status):
                statuses += 1
                # Each push carries the next page: a few pushes bring them all.
                self.assertLess(statuses, 100, f"{len(got)} of {len(stored)} points came")
            if isinstance(m, api_pb2.PointsUpdate):
                self.assertEqual(m.contour_id, cid)
                self.assertEqual(m.offset, len(got))
                got.extend(m.points)
                if len(got) >= len(stored):
                    break
        self.assertEqual([p.seq for p in got], [p.seq for p in stored])

    def test_replay_completes(self):
        wait_idle(self.c)
        r = self.c.replay(self.info.id, speed_scale=0.8, offset_mm=0.5, timeout_s=300)
        self.assertTrue(r["completed"], (r, daemon_log()))
        self.assertIsNone(r["fault"])
        self.assertGreater(r["path_length_mm"], 0.0)
        self.assertGreater(r["duration_s"], 0.0)

    def test_replay_with_bad_speed_is_invalid_argument(self):
        wait_idle(self.c)
        self.c.acquire_control()
        try:
            with self.assertRaises(errors.InvalidArgument) as cm:
                self.c.start_replay(self.info.id, speed_scale=7.0)
            self.assertIn("speed_scale", str(cm.exception))
        finally:
            self.c.release_control()

    def test_example_traces_and_plots(self):
        if not EXAMPLE:
            self.skipTest("CONTOURD_EXAMPLE not set")
        wait_idle(self.c)
        out = tempfile.mkdtemp(dir=_dir)
        r = subprocess.run([sys.executable, EXAMPLE, "--connect", ADDRESS, "--name", "py-example",
                            "--out-dir", out], capture_output=True, text=True, timeout=300)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertTrue(os.path.getsize(os.path.join(out, "py-example.csv")) > 0)
        import xml.etree.ElementTree as ET
        root = ET.parse(os.path.join(out, "py-example.svg")).getroot()
        self.assertTrue(root.tag.endswith("svg"))


if __name__ == "__main__":
    unittest.main()
