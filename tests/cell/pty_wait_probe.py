#!/usr/bin/python3
"""Why the serial cell meets stalls that the CAN cell does not: a SCHED_FIFO poller waits, with a
1 ms timeout, on the reading end of a pty (as the emulator waits on its lines) or of a Unix
SOCK_SEQPACKET pair (as on the emulated CAN bus), while a normally scheduled child writes 8 bytes
every millisecond. It prints how late the waits end. On a pty, poll of an empty reading end waits
for the kernel worker that moves the other side's bytes (normal priority), so on a loaded
machine the wait ends late whatever the poller's priority; on the socket it does not.

    sudo tests/cell/pty_wait_probe.py [SECONDS]     (SCHED_FIFO needs the permission)
"""
import os
import select
import socket
import sys
import time
import tty


def probe(kind, seconds):
    if kind == "pty":
        master, slave = os.openpty()
        tty.setraw(slave)
        rd, wr = master, slave
    else:
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        rd, wr = a.fileno(), b.fileno()
    pid = os.fork()
    if pid == 0:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            os.write(wr, b"12345678")
            time.sleep(0.001)
        os._exit(0)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(30))
    p = select.poll()
    p.register(rd, select.POLLIN)
    end = time.monotonic() + seconds
    worst_s, late = 0.0, 0
    while time.monotonic() < end:
        t = time.monotonic()
        if p.poll(1):
            os.read(rd, 4096)
        late_s = time.monotonic() - t - 0.001
        worst_s = max(worst_s, late_s)
        late += late_s >= 0.020
    os.waitpid(pid, 0)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    print(f"{kind}: waits ended up to {worst_s * 1e3:.0f} ms past their 1 ms timeout; "
          f"{late} of them 20 ms or more late", flush=True)


if __name__ == "__main__":
    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    with open("/proc/loadavg") as f:
        print(f"load {f.read().split()[0]}, {secs:.0f} s each")
    probe("pty", secs)
    probe("socket", secs)
