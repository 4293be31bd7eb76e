#!/usr/bin/env python3
"""Streaming-read benchmark: patchdict against laspy on the same files, in one run.

Usage: benches/io_bench.py [--points N] [--runs R] [--work DIR]

Makes (once) a N-point LAS 1.4 point-format-6 terrain and its LAZ with
`datasets-tools terrain`, then times, R times each, as whole processes (start-up
included):
  * `patchdict info --verify --quiet FILE`: decodes every point (x, y, z, intensity,
    classification) and computes the real bounds;
  * `../shared/bench/anchor_io.py LAS LAZ`: laspy's full read and lazrs-parallel LAZ
    read (its own in-process timings, which exclude Python start-up: that favours laspy).
Peak RSS is what the kernel reports for the child (wait4 ru_maxrss, the figure
`/usr/bin/time -v` prints), so the pages of a memory-mapped file count.
Prints medians and the ratios as JSON lines. Needs release builds
(`cargo build --release --workspace`) and a venv with laspy[lazrs] (see .ci/run).
"""
import argparse, json, os, statistics, subprocess, sys, time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import timed  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=10_000_000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--work", default=os.path.join(ROOT, "target", "bench"))
    ap.add_argument("--python", default=os.path.join(ROOT, "target", "pyenv", "bin", "python"))
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    rel = os.path.join(ROOT, "target", "release")
    pd, dt = os.path.join(rel, "patchdict"), os.path.join(rel, "datasets-tools")
    anchor = os.path.join(ROOT, "..", "shared", "bench", "anchor_io.py")
    files = {}
    for ext in ("las", "laz"):
        f = os.path.join(a.work, f"terrain{a.points}.{ext}")
        if not os.path.exists(f):
            subprocess.run([dt, "terrain", "--points", str(a.points), "--out", f], check=True)
        files[ext] = f

    results = {}
    for ext, f in files.items():
        walls, rss = [], []
        for _ in range(a.runs):
            w, r, _ = timed([pd, "info", "--verify", "--quiet", "--json", f])
            walls.append(w)
            rss.append(r)
        med = statistics.median(walls)
        results[ext] = a.points / med
        print(json.dumps({"what": f"patchdict info --verify {ext.upper()}", "points": a.points,
                          "median_s": round(med, 3), "points_per_s": round(a.points / med),
                          "peak_rss_mib_median": round(statistics.median(rss), 1),
                          "peak_rss_mib_max": round(max(rss), 1), "runs": a.runs}), flush=True)

    laspy = {"las": [], "laz": []}
    for _ in range(a.runs):
        _, _, out = timed([a.python, anchor, files["las"], files["laz"]])
        for line in out.splitlines():
            rec = json.loads(line)
            if rec.get("what") == "laspy read LAS + scaled xyz":
                laspy["las"].append(rec["points_per_s"])
            elif rec.get("what") == "laspy read LAZ lazrs-parallel":
                laspy["laz"].append(rec["points_per_s"])
    for ext in ("las", "laz"):
        med = statistics.median(laspy[ext])
        print(json.dumps({"what": f"laspy {ext.upper()} (anchor_io.py)", "points_per_s": round(med),
                          "runs": a.runs}))
        print(json.dumps({"what": f"ratio patchdict/laspy {ext.upper()}",
                          "ratio": round(results[ext] / med, 2)}))


if __name__ == "__main__":
    main()
