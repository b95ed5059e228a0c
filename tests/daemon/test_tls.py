#!/usr/bin/python3
"""The Python client over TLS against the built daemon ([tls] with client certificates), and
the lease helpers: take_control() and the session token.

Run with Debian's /usr/bin/python3. Environment: CONTOURD_BIN (the built contourd),
CONTOURD_PYTHON_DIR (the build's python/ directory). The certificates are made here with the
openssl command.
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
from contourd_client import Client, api_pb2, errors  # noqa: E402

CONTOURD_BIN = os.environ.get("CONTOURD_BIN", "")
OPERATOR_TOKEN = "tls-py-operator-token-0123456789"

_dir = None
_proc = None
UNIX = None
TCP = None


def path(name):
    return os.path.join(_dir, name)


def openssl(*args):
    subprocess.run(["openssl", *args], cwd=_dir, check=True, capture_output=True)


def make_pki():
    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl("req", "-x509", *key, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
            "-subj", "/CN=contourd-py-test-ca")
    for name, cn, ext in (("server", "localhost", "subjectAltName=IP:127.0.0.1,DNS:localhost"),
                          ("client", "contourd-py-client", None)):
        openssl("req", *key, "-keyout", name + ".key", "-out", name + ".csr", "-subj", "/CN=" + cn)
        cmd = ["x509", "-req", "-in", name + ".csr", "-CA", "ca.crt", "-CAkey", "ca.key",
               "-CAcreateserial", "-days", "2", "-out", name + ".crt"]
        if ext:
            with open(path(name + ".ext"), "w") as f:
                f.write(ext + "\n")
            cmd += ["-extfile", name + ".ext"]
        openssl(*cmd)
        os.chmod(path(name + ".key"), 0o600)


def free_port():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    return port


def log_text():
    with open(path("contourd.log")) as f:
        return f.read()


def setUpModule():
    global _dir, _proc, UNIX, TCP
    if not CONTOURD_BIN or not os.access(CONTOURD_BIN, os.X_OK):
        raise RuntimeError(f"CONTOURD_BIN does not name the daemon: '{CONTOURD_BIN}'")
    if shutil.which("openssl") is None:
        raise RuntimeError("the openssl command is missing (Debian package openssl)")
    _dir = tempfile.mkdtemp(prefix="contourd-tls-")
    make_pki()
    token = path("operator.token")
    with open(os.open(token, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "w") as f:
        f.write(OPERATOR_TOKEN + "\n")
    UNIX = "unix:" + path("api.sock")
    TCP = "tcp:127.0.0.1:%d" % free_port()
    # Real time, so that a trace lasts long enough to lose its client mid-way; a long lease
    # grace so the test's own pace does not matter.
    with open(path("contourd.log"), "w") as log:
        _proc = subprocess.Popen(
            [CONTOURD_BIN, "--sim", "--sim-speed", "1", "--listen", UNIX, "--listen", TCP,
             "--db", path("contours.db"), "--operator-token-file", token,
             "--lease-grace-s", "60",
             "--tls-cert-file", path("server.crt"), "--tls-key-file", path("server.key"),
             "--tls-client-ca-file", path("ca.crt")],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while True:
        if _proc.poll() is not None:
            raise RuntimeError("contourd exited at start:\n" + log_text())
        try:
            with tls_client() as c:
                c.status()
            break
        except errors.ContourdError:
            if time.monotonic() > deadline:
                raise RuntimeError("contourd did not answer over TLS within 30 s:\n" + log_text())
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


def tls_client(**kwargs):
    kwargs.setdefault("token_file", path("operator.token"))
    return Client(TCP, ca_file=path("ca.crt"), cert_file=path("client.crt"),
                  key_file=path("client.key"), **kwargs)


def wait_activity(c, activity, timeout_s=60):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = c.status()
        if st.activity == activity:
            return st
        time.sleep(0.02)
    raise AssertionError(f"activity {activity} not reached: {c.status()}")


class Tls(unittest.TestCase):
    def test_the_client_with_its_certificate_is_served_and_authenticates(self):
        with tls_client() as c:
            self.assertTrue(c.tls)
            self.assertEqual(c.role, "operator")
            self.assertEqual(c.status().role, "operator")
            self.assertIn(TCP, list(c.config().listen))
        self.assertIn("client certificate /CN=contourd-py-client", log_text())

    def test_a_client_without_a_certificate_is_refused(self):
        with self.assertRaises(errors.ContourdError) as cm:
            with Client(TCP, ca_file=path("ca.crt"), token_file=path("operator.token")) as c:
                c.status()
        self.assertIn("certificate", str(cm.exception))
        with tls_client() as c:  # and the daemon goes on serving
            c.status()

    def test_a_plain_client_on_the_tls_port_gets_no_answer(self):
        with self.assertRaises(errors.ContourdError):
            with Client(TCP, tls=False, token_file=path("operator.token")) as c:
                c.status()

    def test_the_ca_file_from_the_environment_means_tls_and_a_unix_socket_never_uses_it(self):
        os.environ["CONTOURD_CA_FILE"] = path("ca.crt")
        try:
            with Client(TCP, cert_file=path("client.crt"), key_file=path("client.key"),
                        token_file=path("operator.token")) as c:
                self.assertTrue(c.tls)
                c.status()
            with Client(UNIX) as c:
                self.assertFalse(c.tls)
                c.status()
        finally:
            del os.environ["CONTOURD_CA_FILE"]
        with self.assertRaises(ValueError):
            Client(UNIX, tls=True)

    def test_a_wrong_ca_fails_the_handshake_naming_it(self):
        with self.assertRaises(errors.ConnectError) as cm:
            Client(TCP, ca_file=path("client.crt"), cert_file=path("client.crt"),
                   key_file=path("client.key"))
        self.assertIn("TLS handshake failed", str(cm.exception))


class Lease(unittest.TestCase):
    def test_take_control_moves_the_lease_and_the_session_token_takes_a_lost_one_back(self):
        with tls_client() as a, tls_client() as b:
            control = a.acquire_control()
            self.assertTrue(control.holder)
            self.assertTrue(a.session_token)
            self.assertEqual(a.session_token, control.session_token)
            with self.assertRaises(errors.LeaseHeld):
                b.acquire_control()
            taken = b.take_control(reason="py test takes over")
            self.assertTrue(taken.holder)
            self.assertTrue(b.session_token)
            self.assertNotEqual(b.session_token, a.session_token)
            self.assertIn("took over the control lease from client %d" % control.session_id,
                          log_text())
            self.assertIn("py test takes over", log_text())
            b.release_control()
            self.assertEqual(b.session_token, "")
        # A holder whose connection is lost mid-motion comes back with its session token.
        lost = tls_client()
        lost.acquire_control()
        token = lost.session_token
        lost.start_trace(name="lost-client")
        wait_activity(lost, api_pb2.ACTIVITY_TRACING)
        lost.close()
        with tls_client() as back:
            with self.assertRaises(errors.LeaseHeld) as cm:
                back.acquire_control(session_token="0" * len(token))
            self.assertIn("does not match", cm.exception.message)
            control = back.acquire_control(session_token=token)
            self.assertTrue(control.holder)
            self.assertEqual(back.status().activity, api_pb2.ACTIVITY_TRACING)
            back.abort()
            wait_activity(back, api_pb2.ACTIVITY_IDLE)
            back.release_control()
        self.assertIn("came back as client", log_text())


if __name__ == "__main__":
    unittest.main(verbosity=2)
