#!/usr/bin/python3
"""The daemon-wide budget of token guesses, against the built daemon on loopback TCP.

Many connections guessing at once get the budget between them, not five guesses each. The bound
is asserted on counts: the guesses compared are at most the burst plus what came back in the
time the test took, however slow the machine (a slower run only loosens the bound).

Run with Debian's /usr/bin/python3. Environment: CONTOURD_BIN (the built contourd),
CONTOURD_PYTHON_DIR (the build's python/ directory: contour.v1 and contourd_client).
"""
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest

sys.path.insert(0, os.environ.get("CONTOURD_PYTHON_DIR", "build/python"))
from contourd_client import Client, errors  # noqa: E402

CONTOURD_BIN = os.environ.get("CONTOURD_BIN", "")
OPERATOR_TOKEN = "budget-test-operator-token-0123456789"
BURST = 8
PER_MINUTE = 0.6  # one guess back every 100 s: none within a normal run
CONNECTIONS = 30
MAX_FAILURES = 5  # kMaxFailures in daemon/include/contourd/daemon/api/auth.hpp
COMPARED = "wrong token (failure"
SPENT = "too many wrong tokens on all connections together"


class Budget(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        if not CONTOURD_BIN or not os.access(CONTOURD_BIN, os.X_OK):
            raise RuntimeError(f"CONTOURD_BIN does not name the daemon: '{CONTOURD_BIN}'")
        cls.dir = tempfile.mkdtemp(prefix="contourd-budget-")
        token = os.path.join(cls.dir, "operator.token")
        with open(os.open(token, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "w") as f:
            f.write(OPERATOR_TOKEN + "\n")
        probe = socket.socket()
        probe.bind(("127.0.0.1", 0))
        cls.tcp = "tcp:127.0.0.1:%d" % probe.getsockname()[1]
        probe.close()
        cls.unix = "unix:" + os.path.join(cls.dir, "api.sock")
        cls.log = os.path.join(cls.dir, "contourd.log")
        with open(cls.log, "w") as log:
            cls.proc = subprocess.Popen(
                [CONTOURD_BIN, "--sim", "--sim-speed", "max", "--listen", cls.unix,
                 "--listen", cls.tcp, "--db", os.path.join(cls.dir, "contours.db"),
                 "--operator-token-file", token,
                 "--token-failure-burst", str(BURST),
                 "--token-failures-per-minute", str(PER_MINUTE)],
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 30
        while True:
            if cls.proc.poll() is not None:
                raise RuntimeError("contourd exited at start:\n" + cls.log_text())
            try:
                with Client(cls.unix, timeout=5) as c:
                    c.status()
                break
            except errors.ContourdError:
                if time.monotonic() > deadline:
                    raise RuntimeError("contourd did not answer within 30 s:\n" + cls.log_text())
                time.sleep(0.02)

    @classmethod
    def tearDownClass(cls):
        if cls.proc.poll() is None:
            cls.proc.send_signal(signal.SIGTERM)
            try:
                cls.proc.wait(20)
            except subprocess.TimeoutExpired:
                cls.proc.kill()
                cls.proc.wait()
        shutil.rmtree(cls.dir, ignore_errors=True)

    @classmethod
    def log_text(cls):
        with open(cls.log) as f:
            return f.read()

    def test_many_connections_guessing_at_once_share_one_budget(self):
        answers = []
        lock = threading.Lock()
        start = threading.Barrier(CONNECTIONS)

        def guesser(n):
            with Client(self.tcp, timeout=60) as c:
                start.wait()
                for _ in range(MAX_FAILURES):
                    try:
                        c.authenticate("budget-guess-%02d-%s" % (n, "x" * 20))
                        got = "granted"
                    except errors.Unauthenticated as e:
                        got = e.message
                    with lock:
                        answers.append(got)

        began = time.monotonic()
        threads = [threading.Thread(target=guesser, args=(n,)) for n in range(CONNECTIONS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        elapsed = time.monotonic() - began
        self.assertEqual(len(answers), CONNECTIONS * MAX_FAILURES)
        self.assertNotIn("granted", answers)
        compared = sum(COMPARED in a for a in answers)
        spent = sum(SPENT in a for a in answers)
        self.assertEqual(compared + spent, len(answers), answers)
        # The bound: the burst, and one more for each interval the run took.
        self.assertLessEqual(compared, BURST + math.floor(elapsed * PER_MINUTE / 60.0))
        self.assertGreaterEqual(compared, BURST)
        # Per connection alone 150 guesses would have been compared.
        self.assertGreater(spent, 0)

        # While the budget is spent, the right token is not compared either.
        with Client(self.tcp, timeout=30) as c:
            with self.assertRaises(errors.Unauthenticated) as cm:
                c.authenticate(OPERATOR_TOKEN)
            self.assertIn(SPENT, cm.exception.message)
            self.assertIn("use the Unix socket", cm.exception.message)
            c.estop()  # still accepted
        # The Unix socket is not held up by it.
        with Client(self.unix) as op:
            self.assertEqual(op.status().role, "operator")

        # The refusals log at a rate limit, naming the peer and the settings.
        text = self.log_text()
        lines = [ln for ln in text.splitlines() if "Authenticate refused unread" in ln]
        self.assertGreaterEqual(len(lines), 1)
        self.assertLessEqual(len(lines), 1 + math.ceil(time.monotonic() - began) // 10 + 1)
        self.assertIn("(tcp 127.0.0.1:", lines[0])
        self.assertIn("auth.token_failure_burst", lines[0])
        self.assertEqual(text.count("wrong token ("), compared)


if __name__ == "__main__":
    unittest.main(verbosity=2)
