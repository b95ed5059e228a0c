#!/usr/bin/python3
"""Who may do what, against the built daemon: tokens on loopback TCP, roles, e-stop for all.

Run with Debian's /usr/bin/python3. Environment: CONTOURD_BIN (the built contourd),
CONTOURD_PYTHON_DIR (the build's python/ directory: contour.v1 and contourd_client).
"""
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import unittest

sys.path.insert(0, os.environ.get("CONTOURD_PYTHON_DIR", "build/python"))
from contourd_client import Client, errors  # noqa: E402

CONTOURD_BIN = os.environ.get("CONTOURD_BIN", "")
OPERATOR_TOKEN = "auth-test-operator-token-0123456789"
VIEWER_TOKEN = "auth-test-viewer-token-9876543210"
FAILURE_DELAY_S = 0.25  # kFailureDelay in daemon/include/contourd/daemon/api/auth.hpp
MAX_FAILURES = 5

_dir = None
_proc = None
UNIX = None
TCP = None


def write_token(name, token, mode=0o600):
    path = os.path.join(_dir, name)
    with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode), "w") as f:
        f.write(token + "\n")
    os.chmod(path, mode)
    return path


def free_port():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    return port


def log_text():
    with open(os.path.join(_dir, "contourd.log")) as f:
        return f.read()


def setUpModule():
    global _dir, _proc, UNIX, TCP
    if not CONTOURD_BIN or not os.access(CONTOURD_BIN, os.X_OK):
        raise RuntimeError(f"CONTOURD_BIN does not name the daemon: '{CONTOURD_BIN}'")
    _dir = tempfile.mkdtemp(prefix="contourd-auth-")
    UNIX = "unix:" + os.path.join(_dir, "api.sock")
    TCP = "tcp:127.0.0.1:%d" % free_port()
    with open(os.path.join(_dir, "contourd.log"), "w") as log:
        _proc = subprocess.Popen(
            [CONTOURD_BIN, "--sim", "--sim-speed", "max", "--listen", UNIX, "--listen", TCP,
             "--db", os.path.join(_dir, "contours.db"),
             "--operator-token-file", write_token("operator.token", OPERATOR_TOKEN),
             "--viewer-token-file", write_token("viewer.token", VIEWER_TOKEN)],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while True:
        if _proc.poll() is not None:
            raise RuntimeError("contourd exited at start:\n" + log_text())
        try:
            with Client(UNIX, timeout=5) as c:
                c.status()
            break
        except errors.ContourdError:
            if time.monotonic() > deadline:
                raise RuntimeError("contourd did not answer within 30 s:\n" + log_text())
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


def wait_activity(c, activity, timeout_s=30):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = c.status()
        if st.activity == activity:
            return st
        time.sleep(0.02)
    raise AssertionError(f"activity {activity} not reached: {c.status()}")


class Auth(unittest.TestCase):
    def test_the_daemons_own_user_on_the_unix_socket_is_an_operator(self):
        with Client(UNIX) as c:
            self.assertEqual(c.status().role, "operator")
            self.assertIsNone(c.role)

    def test_an_unauthenticated_tcp_client_may_only_estop(self):
        from contourd_client import api_pb2
        with Client(TCP) as c:
            for call in (c.status, c.contours, c.config, c.acquire_control):
                with self.assertRaises(errors.Unauthenticated, msg=call.__name__) as cm:
                    call()
                self.assertIn("Authenticate", cm.exception.message)
            c.estop()  # no role needed
        with Client(UNIX) as op:
            st = wait_activity(op, api_pb2.ACTIVITY_FAULT)
            self.assertEqual(st.fault, api_pb2.FAULT_ESTOP)
            op.acquire_control()
            op.reset_fault()
            op.release_control()
            wait_activity(op, api_pb2.ACTIVITY_IDLE)

    def test_a_viewer_reads_but_cannot_move_the_arm_or_delete(self):
        with Client(TCP) as c:
            self.assertEqual(c.authenticate(VIEWER_TOKEN), "viewer")
            self.assertEqual(c.status().role, "viewer")
            c.contours()
            c.config()
            c.calibrations()
            for name, call in (("StartTrace", lambda: c.start_trace(name="viewer")),
                               ("AcquireControl", c.acquire_control),
                               ("Home", c.home),
                               ("DeleteContour", lambda: c.delete_contour(1))):
                with self.assertRaises(errors.PermissionDenied, msg=name) as cm:
                    call()
                self.assertIn(f"{name} needs the operator role; this connection is a viewer",
                              cm.exception.message)

    def test_the_operator_token_grants_the_operator_role_on_tcp(self):
        with Client(TCP, token_file=os.path.join(_dir, "operator.token")) as c:
            self.assertEqual(c.role, "operator")
            self.assertEqual(c.status().role, "operator")
            c.acquire_control()
            c.release_control()

    def test_wrong_tokens_are_refused_slower_each_time_logged_and_lock_the_connection(self):
        before = log_text().count("wrong token")
        with Client(TCP, timeout=30) as c:
            started = time.monotonic()
            for n in range(1, MAX_FAILURES + 1):
                with self.assertRaises(errors.Unauthenticated) as cm:
                    c.authenticate(OPERATOR_TOKEN[:-1] + "X")
                self.assertIn(f"failure {n} of {MAX_FAILURES}", cm.exception.message)
            elapsed = time.monotonic() - started
            # Each answer waited n delays: a lower bound, whatever the machine's load.
            self.assertGreaterEqual(elapsed, FAILURE_DELAY_S * sum(range(1, MAX_FAILURES + 1)))
            self.assertIn("no more are taken", cm.exception.message)
            # Locked: even the right token is no longer compared on this connection.
            with self.assertRaises(errors.Unauthenticated) as cm:
                c.authenticate(OPERATOR_TOKEN)
            self.assertIn("takes no more", cm.exception.message)
            c.estop()  # still accepted
        self.assertEqual(log_text().count("wrong token") - before, MAX_FAILURES)
        # A new connection starts afresh.
        from contourd_client import api_pb2
        with Client(TCP) as c:
            self.assertEqual(c.authenticate(OPERATOR_TOKEN), "operator")
            wait_activity(c, api_pb2.ACTIVITY_FAULT)
            c.acquire_control()
            c.reset_fault()
            c.release_control()
            wait_activity(c, api_pb2.ACTIVITY_IDLE)


class StartChecks(unittest.TestCase):
    def run_daemon(self, *args):
        d = tempfile.mkdtemp(prefix="contourd-auth-start-", dir=_dir)
        p = subprocess.run([CONTOURD_BIN, "--sim", "--listen", "unix:" + os.path.join(d, "s"),
                            "--db", os.path.join(d, "c.db"), *args],
                           capture_output=True, text=True, timeout=30)
        return p.returncode, p.stdout + p.stderr

    def test_a_group_readable_token_file_stops_the_start_naming_path_and_mode(self):
        path = write_token("loose.token", "loose-token-0123456789abc", 0o640)
        code, out = self.run_daemon("--operator-token-file", path)
        self.assertEqual(code, 2, out)
        self.assertIn(f"auth.operator_token_file {path}: mode 0640", out)

    def test_tcp_without_a_token_file_stops_the_start(self):
        code, out = self.run_daemon("--listen", "tcp:127.0.0.1:%d" % free_port())
        self.assertEqual(code, 2, out)
        self.assertIn("no token is configured", out)

    def test_non_loopback_tcp_stops_the_start_naming_tls(self):
        code, out = self.run_daemon("--listen", "tcp:0.0.0.0:7450")
        self.assertEqual(code, 2, out)
        self.assertIn("needs the authenticated transport (TLS)", out)


if __name__ == "__main__":
    unittest.main(verbosity=2)
