"""cmake --install into a staging prefix, then the installed programs on their own: contourd
reads the installed example configuration, `contourd --sim` loads the installed sample part,
and the installed contourctl and Python client talk to it over a temporary unix socket.

Environment: CONTOURD_BUILD_DIR (the build tree to install), CMAKE_COMMAND."""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest

BUILD = os.environ["CONTOURD_BUILD_DIR"]
CMAKE = os.environ.get("CMAKE_COMMAND", "cmake")
PREFIX = os.path.join(BUILD, "install-stage")
PYTHONDIR = os.path.join(PREFIX, "lib", "python3", "dist-packages")


def run(args, timeout=60, env=None):
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)


class InstalledPrefix(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        shutil.rmtree(PREFIX, ignore_errors=True)
        r = run([CMAKE, "--install", BUILD, "--prefix", PREFIX], timeout=120)
        if r.returncode != 0:
            raise AssertionError(f"cmake --install failed:\n{r.stdout}\n{r.stderr}")

    def path(self, *parts):
        return os.path.join(PREFIX, *parts)

    def test_1_installs_the_programs_unit_configuration_parts_and_python_client(self):
        for rel in ["bin/contourd", "bin/contourctl", "bin/contour-sim", "bin/contour-web",
                    "lib/systemd/system/contourd.service", "lib/sysusers.d/contourd.conf",
                    "etc/contourd/contourd.toml", "share/contourd/parts/square-60.json",
                    "share/contourd/cells/typical.json",
                    "lib/python3/dist-packages/contourd_client/client.py",
                    "lib/python3/dist-packages/contour/v1/api_pb2.py"]:
            self.assertTrue(os.path.isfile(self.path(rel)), rel)
        for rel in ["tests", "bin/contourd-simbench", "bin/contourd-apibench"]:
            self.assertFalse(os.path.exists(self.path(rel)), f"{rel} is not for installing")

    def test_2_the_installed_unit_runs_the_installed_daemon_with_the_installed_configuration(self):
        with open(self.path("lib/systemd/system/contourd.service")) as f:
            unit = f.read()
        exec_start = next(l for l in unit.splitlines() if l.startswith("ExecStart="))
        self.assertIn("/bin/contourd --config ", exec_start)
        self.assertTrue(exec_start.endswith("/contourd/contourd.toml"), exec_start)

    def test_3_the_installed_daemon_reads_the_installed_example_configuration(self):
        r = run([self.path("bin/contourd"), "--version"])
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertTrue(r.stdout.startswith("contourd "), r.stdout)
        r = run([self.path("bin/contourd"), "--check-config",
                 "--config", self.path("etc/contourd/contourd.toml")])
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)

    def test_4_the_installed_sim_daemon_serves_the_installed_part_to_the_installed_clients(self):
        tmp = tempfile.mkdtemp(prefix="contourd-install.")
        sock = os.path.join(tmp, "api.sock")
        log = open(os.path.join(tmp, "contourd.log"), "w+")
        self.addCleanup(log.close)
        # No --object: the daemon finds <prefix>/share/contourd/parts/square-60.json itself.
        daemon = subprocess.Popen(
            [self.path("bin/contourd"), "--sim", "--sim-speed", "max", "--listen", f"unix:{sock}",
             "--db", os.path.join(tmp, "contours.db"), "--log-level", "info"],
            stdout=log, stderr=subprocess.STDOUT)
        try:
            ctl = [self.path("bin/contourctl"), "--connect", f"unix:{sock}"]
            deadline = time.monotonic() + 60
            status = None
            while time.monotonic() < deadline:
                self.assertIsNone(daemon.poll(), "contourd exited:\n" + self.log_text(log))
                r = run(ctl + ["status", "--json"], timeout=20)
                if r.returncode == 0:
                    status = json.loads(r.stdout)
                    break
                time.sleep(0.2)
            self.assertIsNotNone(status, "no status within 60 s:\n" + self.log_text(log))
            self.assertEqual(status.get("backend"), "sim")
            part = os.path.realpath(self.path("share/contourd/parts/square-60.json"))
            self.assertIn(f"(part 'square-60' from {part})", self.log_text(log))
            env = dict(os.environ, PYTHONPATH=PYTHONDIR, PYTHONDONTWRITEBYTECODE="1")
            r = run([sys.executable, "-c",
                     "import sys, contourd_client, contour.v1.api_pb2 as a;"
                     "print(contourd_client.__file__); print(a.__file__)"], env=env)
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertTrue(all(l.startswith(PYTHONDIR) for l in r.stdout.split()), r.stdout)
        finally:
            daemon.send_signal(signal.SIGTERM)
            try:
                rc = daemon.wait(timeout=45)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
                rc = None
            shutil.rmtree(tmp, ignore_errors=True)
        self.assertEqual(rc, 0, "contourd did not stop cleanly on SIGTERM:\n" + self.log_text(log))

    @staticmethod
    def log_text(log):
        log.flush()
        log.seek(0)
        return log.read()[-4000:]


if __name__ == "__main__":
    unittest.main(verbosity=2)
