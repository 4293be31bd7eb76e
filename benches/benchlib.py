"""Shared helpers for the benchmark scripts in this folder."""
import os, subprocess, sys, time


def timed(cmd, stdout=subprocess.PIPE, env=None):
    """Runs cmd as a child process; returns (wall seconds, peak RSS MiB, stdout text).

    Peak RSS is the kernel's figure for the child (wait4 ru_maxrss, what
    `/usr/bin/time -v` prints), so the pages of memory-mapped files count. Exits with the
    child's stderr when it fails."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=stdout, stderr=subprocess.PIPE, env=env)
    out = p.stdout.read() if p.stdout else b""
    err = p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"{' '.join(cmd)} failed: {err.decode(errors='replace')}")
    return wall, ru.ru_maxrss / 1024.0, out.decode()


def parse_budget(s):
    """`512MiB`, `1GiB`, `64KiB` or plain bytes, as patchdict's --memory-budget reads them."""
    units = {"kib": 1 << 10, "mib": 1 << 20, "gib": 1 << 30}
    for u, m in units.items():
        if s.lower().endswith(u):
            return int(float(s[: -len(u)]) * m)
    return int(s)
