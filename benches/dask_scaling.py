#!/usr/bin/env python3
"""Speed-up of the Dask runner with the number of workers, per stage, on one machine.

    target/daskenv/bin/python benches/dask_scaling.py --points 10000000 --workers 1 2 --runs 1

Runs `configs/large-scan.toml`'s parameters on a generated terrain of POINTS points with
`python -m patchdict.dask run CFG --local N --threads-per-worker 1` for each N, and
`patchdict run CFG` (every core, one process) as the reference; checks that every folder
is the reference's byte for byte (timings normalised) and prints each stage's seconds and
the speed-up over one worker. The generated scan is shared by all runs (made once, in the
first run's work folder, then linked). Needs a venv with the package and dask[distributed].
"""

import argparse
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def config(points, work):
    text = open(os.path.join(REPO, "configs", "large-scan.toml")).read()
    text = text.replace("points = 60000000", f"points = {points}")
    text = text.replace('work = "target/large-scan"', "")
    path = os.path.join(work, "scaling.toml")
    with open(path, "w") as f:
        f.write(text)
    return path


def stages(summary):
    out = {}
    for s in summary["stages"]:
        out[s["stage"]] = out.get(s["stage"], 0.0) + s["seconds"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=10_000_000)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--runs", type=int, default=1, help="repeats of each (medians)")
    ap.add_argument("--patchdict", default=os.path.join(REPO, "target", "debug", "patchdict"))
    ap.add_argument("--work", default=os.path.join(REPO, "target", "bench", "dask-scaling"))
    a = ap.parse_args()
    spec = importlib.util.spec_from_file_location("digests", os.path.join(REPO, "benches", "digests.py"))
    dig = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dig)

    os.makedirs(a.work, exist_ok=True)
    cfg = config(a.points, a.work)
    results = {}
    reference = None
    for rep in range(a.runs):
        for who in ["cli"] + [f"dask{n}" for n in a.workers]:
            # Each run in its own folder, the work folder named `out` in all: outputs record
            # the work folder's path (train.json, the report), so it must be the same.
            d = os.path.join(a.work, f"{who}-{rep}")
            shutil.rmtree(d, ignore_errors=True)
            w = os.path.join(d, "out")
            os.makedirs(w)
            if reference is not None:
                # The generated scan, made once: `run` skips generating a stamped file.
                os.makedirs(os.path.join(w, "data"))
                for f in os.listdir(os.path.join(reference, "data")):
                    os.link(os.path.join(reference, "data", f), os.path.join(w, "data", f))
            if who == "cli":
                cmd = [a.patchdict, "--quiet", "run", cfg, "--work", "out", "--json"]
            else:
                n = int(who[4:])
                cmd = [sys.executable, "-m", "patchdict.dask", "run", cfg, "--local", str(n),
                       "--threads-per-worker", "1", "--work", "out", "--json"]
            t = time.monotonic()
            r = subprocess.run(cmd, capture_output=True, text=True, cwd=d)
            wall = time.monotonic() - t
            if r.returncode != 0:
                sys.exit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-4000:]}")
            s = stages(json.loads(r.stdout))
            s["wall"] = wall
            results.setdefault(who, []).append(s)
            print(f"# {who} run {rep + 1}: " + ", ".join(f"{k} {v:.1f} s" for k, v in s.items()), flush=True)
            if reference is None:
                reference = w
            else:
                ta, tb = [], []
                dig.walk(reference, "", ta)
                dig.walk(w, "", tb)
                same = sorted(ta) == sorted(tb)
                print(f"#   byte-identical to the reference: {same}", flush=True)
                if not same:
                    sys.exit("outputs differ")
    med = {who: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for who, rs in results.items()}
    one = med.get(f"dask{a.workers[0]}")
    print(f"\n{a.points:,} points; medians of {a.runs}; seconds (speed-up over {a.workers[0]} worker)")
    keys = [k for k in ["tile", "patches", "train", "report", "wall"] if k in med["cli"]]
    print("| | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for who, m in med.items():
        cells = []
        for k in keys:
            c = f"{m.get(k, float('nan')):.1f}"
            if one and who.startswith("dask") and m.get(k, 0) > 0:
                c += f" ({one[k] / m[k]:.2f}×)"
            cells.append(c)
        print(f"| {who} | " + " | ".join(cells) + " |")
    print(json.dumps(med))


if __name__ == "__main__":
    main()
