#!/usr/bin/env python3
"""Patch-stage benchmark: normal estimation against Open3D on the same file in the same
run, and the whole stage's patches/s, points/s and peak RSS.

Usage: benches/patch_bench.py [--points N] [--runs R] [--radius 1] [--budget 1GiB]
                              [--work DIR] [--python PY] [--delete-input]

Makes (once) an N-point terrain (LAS and LAZ) with `datasets-tools terrain`, tiles it
with the halo the radius needs (2R + 7·0.66R, rounded up), then R times, interleaved:
  * `../shared/bench/anchor_io.py LAS LAZ` with PY (a venv with laspy[lazrs] and open3d):
    Open3D `estimate_normals(KNN(16))` on the file's first 2M points, 2 threads;
  * `patchdict patches TILES --radius R --json`: its own timing of normal estimation
    (`timing.normals_per_sec`, PCA over 16 neighbours, grid kNN included) and the whole
    stage (patches/s, tile points/s), with peak RSS (wait4 ru_maxrss, mapped pages count).
Prints JSON lines with medians and the ratio normals/s ÷ Open3D's.

With --baseline BIN (another patchdict build, e.g. an older commit), each run times both
binaries end to end, interleaved: `tile` of the same LAS file into a folder of its own, then
`patches` of those tiles with the same arguments, whole process against whole process. The
last line gives the ratios of the median wall times, tile + patches and patches alone. Both
binaries should come from the same cargo profile (--patchdict picks ours).

With --anchor-data the file is instead the anchor script's own synthetic terrain
(`anchor_io.py DIR N`: N points uniformly random over 1 km², in random order), written
once under WORK/anchor-terrain; Open3D then takes its first 2M points, patchdict all N.
"""
import argparse, json, math, os, shutil, statistics, subprocess, sys, time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import timed  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--radius", type=float, default=1.0)
    ap.add_argument("--budget", default="1GiB")
    ap.add_argument("--work", default=os.path.join(ROOT, "target", "bench"))
    ap.add_argument("--python", default=os.path.join(ROOT, "target", "pyenv", "bin", "python"))
    ap.add_argument("--no-anchor", action="store_true")
    ap.add_argument("--delete-input", action="store_true")
    ap.add_argument("--anchor-data", action="store_true")
    ap.add_argument("--patchdict", help="our binary (default target/release/patchdict)")
    ap.add_argument("--datasets-tools", help="the generator (default target/release/datasets-tools)")
    ap.add_argument("--baseline", help="another patchdict binary to time on the same tiles")
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    rel = os.path.join(ROOT, "target", "release")
    pd = os.path.abspath(a.patchdict or os.path.join(rel, "patchdict"))
    dt = os.path.abspath(a.datasets_tools or os.path.join(rel, "datasets-tools"))
    files = {}
    if a.anchor_data:
        d = os.path.join(a.work, "anchor-terrain")
        files = {"las": os.path.join(d, "scan.las"), "laz": os.path.join(d, "scan.laz")}
        if not os.path.exists(files["las"]):
            subprocess.run([a.python, os.path.join(ROOT, "..", "shared", "bench", "anchor_io.py"), d,
                            str(a.points)], check=True, stdout=subprocess.DEVNULL)
    for ext in ("las", "laz") if not a.anchor_data else ():
        f = os.path.join(a.work, f"terrain{a.points}.{ext}")
        if not os.path.exists(f):
            subprocess.run([dt, "terrain", "--points", str(a.points), "--out", f], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        files[ext] = f
    halo = math.ceil((2 + 7 * 0.66) * a.radius * 10) / 10
    tiles = os.path.join(a.work, f"patch-tiles{a.points}")
    shutil.rmtree(tiles, ignore_errors=True)
    w, r, text = timed([pd, "tile", files["las"], "--out", tiles, "--halo", str(halo), "--quiet", "--json"])
    t = json.loads(text)
    print(json.dumps({"what": "patchdict tile", "points": a.points, "halo": halo, "tiles": t["tiles"],
                      "s": round(w, 2), "peak_rss_mib": round(r, 1)}), flush=True)
    out = os.path.join(a.work, "patch-out")
    anchor = os.path.join(ROOT, "..", "shared", "bench", "anchor_io.py")
    o3d, ours, whole, base, tile_s, base_tile_s = [], [], [], [], [], []
    base_tiles = os.path.join(a.work, f"patch-tiles{a.points}-baseline")

    def tile_into(binary, folder):
        shutil.rmtree(folder, ignore_errors=True)
        tw, _, _ = timed([binary, "tile", files["las"], "--out", folder, "--halo", str(halo), "--quiet", "--json"])
        return tw
    env = dict(os.environ, OMP_NUM_THREADS="2")
    for _ in range(a.runs):
        if not a.no_anchor:
            _, _, text = timed([a.python, anchor, files["las"], files["laz"]], env=env)
            for line in text.splitlines():
                rec = json.loads(line)
                if rec.get("what", "").startswith("open3d estimate_normals"):
                    o3d.append(rec["points_per_s"])
        if a.baseline:
            tile_s.append(tile_into(pd, tiles))
        shutil.rmtree(out, ignore_errors=True)
        w, rss, text = timed([pd, "patches", tiles, "--out", out, "--radius", str(a.radius),
                                  "--memory-budget", a.budget, "--quiet", "--json"])
        s = json.loads(text)
        ours.append(s["timing"]["normals_per_sec"])
        whole.append((w, rss, s))
        if a.baseline:
            base_tile_s.append(tile_into(os.path.abspath(a.baseline), base_tiles))
            shutil.rmtree(out, ignore_errors=True)
            bw, brss, btext = timed([os.path.abspath(a.baseline), "patches", base_tiles, "--out", out,
                                     "--radius", str(a.radius), "--memory-budget", a.budget,
                                     "--quiet", "--json"])
            base.append((bw, brss, json.loads(btext)))
    med = statistics.median
    w, rss, s = sorted(whole, key=lambda x: x[0])[len(whole) // 2]
    print(json.dumps({"what": "patchdict patches", "points": s["totals"]["points"],
                      "patches": s["totals"]["patches"], "median_s": round(med(x[0] for x in whole), 2),
                      "patches_per_s": round(s["totals"]["patches"] / med(x[0] for x in whole)),
                      "tile_points_per_s": round(s["totals"]["points"] / med(x[0] for x in whole)),
                      "timing_of_median_run": s["timing"],
                      "peak_rss_mib_max": round(max(x[1] for x in whole), 1), "budget": a.budget,
                      "runs": a.runs}), flush=True)
    line = {"what": "normal estimation, kNN(16) + PCA", "patchdict_points_per_s_median": round(med(ours))}
    if o3d:
        line.update({"open3d_points_per_s_median": round(med(o3d)), "ratio": round(med(ours) / med(o3d), 2)})
    print(json.dumps(line))
    if base:
        bs = base[0][2]["totals"]
        ends = [t + x[0] for t, x in zip(tile_s, whole)]
        base_ends = [t + x[0] for t, x in zip(base_tile_s, base)]
        print(json.dumps({"what": "tile + patches, ours against --baseline, whole processes, each its own tiles",
                          "ours_tile_median_s": round(med(tile_s), 2),
                          "baseline_tile_median_s": round(med(base_tile_s), 2),
                          "ours_end_to_end_median_s": round(med(ends), 2),
                          "baseline_end_to_end_median_s": round(med(base_ends), 2),
                          "speedup_end_to_end": round(med(base_ends) / med(ends), 2),
                          "ours_median_s": round(med(x[0] for x in whole), 2),
                          "baseline_median_s": round(med(x[0] for x in base), 2),
                          "ratio_ours_over_baseline": round(med(x[0] for x in whole) / med(x[0] for x in base), 2),
                          "speedup_patches": round(med(x[0] for x in base) / med(x[0] for x in whole), 2),
                          "baseline_patches": bs["patches"], "baseline_rows": bs["rows"],
                          "baseline_peak_rss_mib_max": round(max(x[1] for x in base), 1),
                          "baseline_timing_of_first_run": base[0][2]["timing"]}), flush=True)
    shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(tiles, ignore_errors=True)
    shutil.rmtree(base_tiles, ignore_errors=True)
    if a.delete_input:
        for f in files.values():
            os.remove(f)


if __name__ == "__main__":
    main()
