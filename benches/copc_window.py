#!/usr/bin/env python3
"""Window reads of COPC files (issue 15): how much of the file `convert --bounds` reads.

Makes a synthetic terrain (datasets-tools terrain), writes it as COPC (datasets-tools copc,
one LAZ chunk per octree node), then for windows of 0.25 %, 1 % and 4 % of the xy area at
random positions (seeded) runs `patchdict convert --bounds ... --json` and records the
nodes (chunks) and compressed bytes it read, and its wall time (whole process). The anchor
is laspy's `CopcReader.query` on the same box, timed inside this Python process (open +
query, no process start-up): its points must equal ours exactly, and its time is quoted
beside ours. A plain LAZ window read (every chunk decoded, filtered while streaming) and a
whole-file convert of the COPC file are timed too.

Medians over the windows, and the largest chunk fraction, are reported; the acceptance
point is a 1 % window reading less than 10 % of the chunks.

Usage: benches/copc_window.py --patchdict BIN --datasets-tools BIN [--points 10000000]
         [--depth 6] [--windows 15] [--work target/bench-copc]
"""
import argparse, json, os, shutil, statistics, subprocess, sys, time

import laspy
import numpy as np
import pyarrow.parquet as pq


def run(*cmd):
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{p.stderr}")
    return p, time.perf_counter() - t


def sorted_xyz(a):
    return a[np.lexsort(a.T[::-1])]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--patchdict", required=True)
    ap.add_argument("--datasets-tools", required=True)
    ap.add_argument("--points", type=int, default=10_000_000)
    ap.add_argument("--depth", type=int, default=6)
    ap.add_argument("--windows", type=int, default=15)
    ap.add_argument("--work", default="target/bench-copc")
    ap.add_argument("--keep", action="store_true", help="keep the generated files")
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    laz = os.path.join(a.work, f"terrain-{a.points}.laz")
    copc = os.path.join(a.work, f"terrain-{a.points}-d{a.depth}.copc.laz")
    if not os.path.exists(laz):
        run(a.datasets_tools, "terrain", "--points", str(a.points), "--out", laz)
    if not os.path.exists(copc):
        _, t = run(a.datasets_tools, "copc", laz, "--out", copc, "--depth", str(a.depth))
        print(f"wrote {copc} in {t:.1f} s", file=sys.stderr)
    info = json.loads(run(a.patchdict, "info", copc, "--json")[0].stdout)
    c = info["copc"]
    print(f"COPC: {info['points']} points, {c['nodes']} nodes, levels "
          f"{[(l['level'], l['nodes']) for l in c['levels']]}", file=sys.stderr)
    b = info["bounds"]
    mins, maxs = np.array(b["min"]), np.array(b["max"])
    span = maxs - mins
    out = os.path.join(a.work, "window.parquet")

    _, t_full = run(a.patchdict, "convert", copc, "--out", out, "--quiet")
    rng = np.random.default_rng(15)
    rows = []
    for area in (0.0025, 0.01, 0.04):
        side = np.sqrt(area) * span[:2]
        for w in range(a.windows):
            lo = mins[:2] + rng.random(2) * (span[:2] - side)
            hi = lo + side
            box = ",".join(repr(float(v)) for v in (lo[0], lo[1], hi[0], hi[1]))
            p, t_ours = run(a.patchdict, "convert", copc, "--out", out, "--bounds", box,
                            "--json", "--quiet")
            rep = json.loads(p.stdout)
            t = pq.read_table(out, columns=["x", "y", "z"])
            ours = np.stack([t.column(k).to_numpy() for k in "xyz"], 1)
            t0 = time.perf_counter()
            with laspy.CopcReader.open(copc) as r:
                pts = r.query(bounds=laspy.copc.Bounds(lo, hi))
            t_laspy = time.perf_counter() - t0
            theirs = np.stack([pts.x, pts.y, pts.z], 1)
            same = len(ours) == len(theirs) and np.array_equal(sorted_xyz(ours), sorted_xyz(theirs))
            if not same:
                sys.exit(f"window {box}: {len(ours)} points, laspy {len(theirs)}: not the same")
            row = dict(area=area, box=box, points=len(ours), t_ours=t_ours, t_laspy=t_laspy,
                       **rep["copc"])
            if area == 0.01 and w < 3:
                _, row["t_laz"] = run(a.patchdict, "convert", laz, "--out", out, "--bounds",
                                      box, "--quiet")
            rows.append(row)

    print(f"\n{info['points']:,} points, {c['nodes']} nodes (depth {a.depth}); whole-file "
          f"convert of the COPC file: {t_full:.2f} s\n")
    print("| window | windows | chunks read, median | largest | bytes read, median | "
          "points | patchdict (process) | laspy query (in-process) | equal to laspy |")
    print("|---|---|---|---|---|---|---|---|---|")
    for area in (0.0025, 0.01, 0.04):
        rs = [r for r in rows if r["area"] == area]
        frac = [r["nodes_read"] / r["nodes"] for r in rs]
        byt = [r["bytes_read"] / r["bytes"] for r in rs]
        print(f"| {100 * area:g} % | {len(rs)} | {100 * statistics.median(frac):.2f} % | "
              f"{100 * max(frac):.2f} % | {100 * statistics.median(byt):.2f} % | "
              f"{statistics.median(r['points'] for r in rs):,.0f} | "
              f"{statistics.median(r['t_ours'] for r in rs):.3f} s | "
              f"{statistics.median(r['t_laspy'] for r in rs):.3f} s | all |")
    laz_rows = [r for r in rows if "t_laz" in r]
    print(f"\nThe same 1 % windows on the plain LAZ file (every chunk decoded, filtered while "
          f"streaming): median {statistics.median(r['t_laz'] for r in laz_rows):.2f} s against "
          f"{statistics.median(r['t_ours'] for r in laz_rows):.3f} s on COPC.")
    one = [r["nodes_read"] / r["nodes"] for r in rows if r["area"] == 0.01]
    ok = max(one) < 0.10
    print(f"\nacceptance (1 % window reads < 10 % of the chunks): largest {100 * max(one):.2f} % "
          f"-> {'holds' if ok else 'FAILS'}")
    with open(os.path.join(a.work, "copc_window.json"), "w") as f:
        json.dump(dict(points=info["points"], nodes=c["nodes"], depth=a.depth,
                       t_full=t_full, rows=rows), f, indent=1)
    if not a.keep:
        for p in (laz, copc, out):
            os.remove(p)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
