#!/usr/bin/env python3
"""Tiling benchmark: `patchdict tile` against a plain sequential read of the same file and
against `patchdict info --verify`, all in one run, interleaved.

Usage: benches/tile_bench.py [--points N] [--runs R] [--budget 1GiB[,256MiB...]] [--format las|laz]
                             [--halo H] [--tile-size auto|S[,S...]] [--work DIR] [--delete-input]
                             [--patchdict BIN] [--datasets-tools BIN] [--baseline BIN]

Makes (once) an N-point LAS 1.4 point-format-6 terrain with `datasets-tools terrain`
(~30 bytes a point: 200M points is 6 GB), then R times, as whole processes:
  * `cat FILE > /dev/null`: the plain sequential read (page cache permitting);
  * `patchdict info --verify --quiet FILE`: decode every point;
  * `patchdict tile FILE --out WORK/tile-out --halo H --memory-budget B --json` for each
    budget B given: read, bin and write every tile. The output folder is removed and
    `sync` run before each run, so no run pays for the previous one's writeback.
With several tile sizes, each budget is run at each (the realistic range of tile counts,
not only the favourable few). With --baseline BIN, that build is timed on the same file in
the same runs, interleaved, and the ratio of medians is printed.
Peak RSS is the kernel's figure for the child (wait4 ru_maxrss, what `/usr/bin/time -v`
prints; mapped file pages count). The guarantee checked: peak RSS <= budget + 64 MiB.
Prints one JSON line per measurement, medians and ratios. Needs release builds
(`cargo build --release --workspace`). With --delete-input the generated file is removed
at the end (use it for the 200M-point run: keep benchmark data small).
"""
import argparse, json, os, shutil, statistics, subprocess, sys, time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import parse_budget, timed  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=10_000_000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--budget", default="1GiB")
    ap.add_argument("--format", choices=("las", "laz"), default="las")
    ap.add_argument("--halo", default="2")
    ap.add_argument("--tile-size", default="auto")
    ap.add_argument("--patchdict", default=None)
    ap.add_argument("--datasets-tools", default=None)
    ap.add_argument("--baseline", default=None)
    ap.add_argument("--work", default=os.path.join(ROOT, "target", "bench"))
    ap.add_argument("--delete-input", action="store_true")
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    rel = os.path.join(ROOT, "target", "release")
    pd = a.patchdict or os.path.join(rel, "patchdict")
    dt = a.datasets_tools or os.path.join(rel, "datasets-tools")
    bins = {"patchdict": pd} | ({"baseline": a.baseline} if a.baseline else {})
    sizes = a.tile_size.split(",")
    f = os.path.join(a.work, f"terrain{a.points}.{a.format}")
    if not os.path.exists(f):
        w, r, _ = timed([dt, "terrain", "--points", str(a.points), "--out", f])
        print(json.dumps({"what": "datasets-tools terrain", "points": a.points, "s": round(w, 1),
                          "peak_rss_mib": round(r, 1), "bytes": os.path.getsize(f)}), flush=True)
    out = os.path.join(a.work, "tile-out")
    budgets = a.budget.split(",")
    subprocess.run(["sync"], check=True)

    cat, verify = [], []
    cases = [(name, b, s) for b in budgets for s in sizes for name in bins]
    tile = {c: [] for c in cases}
    rss = {c: [] for c in cases}
    passes = {c: [] for c in cases}
    summary = {}
    with open(os.devnull, "wb") as null:
        for _ in range(a.runs):
            w, _, _ = timed(["cat", f], stdout=null)
            cat.append(w)
            w, _, _ = timed([pd, "info", "--verify", "--quiet", f])
            verify.append(w)
            for c in cases:
                name, b, s = c
                cmd = [bins[name], "tile", f, "--out", out, "--halo", a.halo, "--memory-budget",
                       b, "--quiet", "--json"]
                if s != "auto":
                    cmd += ["--tile-size", s]
                shutil.rmtree(out, ignore_errors=True)
                subprocess.run(["sync"], check=True)
                w, r, text = timed(cmd)
                tile[c].append(w)
                rss[c].append(r)
                summary[c] = json.loads(text)
                passes[c].append((summary[c]["bin_seconds"], summary[c]["assemble_seconds"]))
    n = a.points
    med = statistics.median
    print(json.dumps({"what": f"cat {a.format.upper()} (plain sequential read)", "median_s": round(med(cat), 3),
                      "points_per_s": round(n / med(cat)), "runs": a.runs}))
    print(json.dumps({"what": f"patchdict info --verify {a.format.upper()}", "median_s": round(med(verify), 3),
                      "points_per_s": round(n / med(verify)), "runs": a.runs}))
    for c in cases:
        name, b, s = c
        t, sm = tile[c], summary[c]
        print(json.dumps({"what": f"{name} tile {a.format.upper()}", "points": n, "budget": b,
                          "tiles": sm["tiles"], "tile_size": sm["tile_size"],
                          "halo_points": sm["halo_points"],
                          "median_s": round(med(t), 3), "min_s": round(min(t), 3),
                          "max_s": round(max(t), 3), "points_per_s": round(n / med(t)),
                          "bin_s_median": round(med(p[0] for p in passes[c]), 3),
                          "assemble_s_median": round(med(p[1] for p in passes[c]), 3),
                          "peak_rss_mib_median": round(med(rss[c]), 1),
                          "peak_rss_mib_max": round(max(rss[c]), 1),
                          "within_budget_plus_64mib": max(rss[c]) * 2**20 <= parse_budget(b) + 64 * 2**20,
                          "runs": a.runs}))
        print(json.dumps({"what": f"{name} ratios at {b}, tile size {s} (time / time)",
                          "tile_over_cat": round(med(t) / med(cat), 2),
                          "tile_over_info_verify": round(med(t) / med(verify), 2)}))
        if name == "baseline":
            ours = tile[("patchdict", b, s)]
            print(json.dumps({"what": f"speed-up over the baseline at {b}, tile size {s} "
                              "(baseline median time / ours)",
                              "ratio": round(med(t) / med(ours), 2)}))
    shutil.rmtree(out, ignore_errors=True)
    if a.delete_input:
        os.remove(f)


if __name__ == "__main__":
    main()
