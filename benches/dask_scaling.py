#!/usr/bin/env python3
"""Speed-up of the Dask runner with the number of workers, per stage, on one machine.

    target/daskenv/bin/python benches/dask_scaling.py --points 10000000 --files 4 --workers 1 2 --runs 1

Runs `configs/large-scan.toml`'s parameters on a generated terrain of POINTS points with
`python -m patchdict.dask run CFG --local N --threads-per-worker 1` for each N, and
`patchdict run CFG` (every core, one process) as the reference; then `encode` of the
run's patches with its model (`--shard-rows`), as `python -m patchdict.dask encode` and
`patchdict encode`. Checks that every folder is the reference's byte for byte (timings
normalised) and prints each stage's seconds and the speed-up over one worker.

With `--files K` the scan (generated once with datasets-tools, in scan-line order) is cut
into K files of consecutive points, as a survey is delivered in tiles: binning is one
task per input file, so a single file is one task. Needs a venv with the package and
dask[distributed].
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


def split_las(src, dest, k):
    """Cuts the LAS file `src` into `k` files of consecutive points in the folder `dest`."""
    import struct

    with open(src, "rb") as f:
        head = bytearray(f.read(375))
        at = struct.unpack_from("<I", head, 96)[0]
        size = struct.unpack_from("<H", head, 105)[0]
        f.seek(0)
        head = bytearray(f.read(at))
        total = struct.unpack_from("<Q", head, 247)[0]
        os.makedirs(dest, exist_ok=True)
        for i in range(k):
            lo, hi = total * i // k, total * (i + 1) // k
            n = hi - lo
            h = bytearray(head)
            struct.pack_into("<I", h, 107, n)
            struct.pack_into("<5I", h, 111, n, 0, 0, 0, 0)
            struct.pack_into("<Q", h, 247, n)
            struct.pack_into("<15Q", h, 255, n, *([0] * 14))
            f.seek(at + lo * size)
            with open(os.path.join(dest, f"part{i:03}.las"), "wb") as out:
                out.write(bytes(h))
                left = n * size
                while left:
                    b = f.read(min(left, 64 << 20))
                    out.write(b)
                    left -= len(b)


def config(points, work, files, exe):
    text = open(os.path.join(REPO, "configs", "large-scan.toml")).read()
    text = text.replace("points = 60000000", f"points = {points}")
    text = text.replace('work = "target/large-scan"', "")
    if files > 1:
        scan = os.path.join(work, f"scan-{points}.las")
        parts = os.path.join(work, f"scan-{points}-{files}")
        if not os.path.isdir(parts):
            tools = os.path.join(os.path.dirname(exe), "datasets-tools")
            subprocess.run([tools, "terrain", "--points", str(points), "--seed", "7", "--out", scan],
                           check=True, stderr=subprocess.DEVNULL)
            split_las(scan, parts + ".partial", files)
            os.rename(parts + ".partial", parts)
            os.remove(scan)
        start = text.index("generate = {")
        text = text[:start] + f'inputs = ["{parts}"]' + text[text.index("\n", start):]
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
    ap.add_argument("--files", type=int, default=4, help="input files the scan is cut into")
    ap.add_argument("--shard-rows", type=int, default=100_000, help="encode's rows per shard (task)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--runs", type=int, default=1, help="repeats of each (medians)")
    ap.add_argument("--patchdict", default=os.path.join(REPO, "target", "debug", "patchdict"))
    ap.add_argument("--work", default=os.path.join(REPO, "target", "bench", "dask-scaling"))
    a = ap.parse_args()
    spec = importlib.util.spec_from_file_location("digests", os.path.join(REPO, "benches", "digests.py"))
    dig = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dig)

    os.makedirs(a.work, exist_ok=True)
    cfg = config(a.points, a.work, a.files, a.patchdict)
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
            if reference is not None and os.path.isdir(os.path.join(reference, "data")):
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
            # encode of the run's patches with its model, the same way round.
            # Relative paths, as the manifest records them as given.
            codes = os.path.join(d, "codes")
            shutil.rmtree(codes, ignore_errors=True)
            ecmd = ["encode", "out/large/patches-terrain", "--model", "out/large/model",
                    "--out", "codes", "--shard-rows", str(a.shard_rows)]
            if who == "cli":
                ecmd = [a.patchdict, "--quiet"] + ecmd + ["--json"]
            else:
                ecmd = [sys.executable, "-m", "patchdict.dask"] + ecmd + [
                    "--local", str(n), "--threads-per-worker", "1", "--json"]
            r = subprocess.run(ecmd, capture_output=True, text=True, cwd=d)
            if r.returncode != 0:
                sys.exit(f"{' '.join(ecmd)} failed ({r.returncode}):\n{r.stderr[-4000:]}")
            s["encode"] = json.loads(r.stdout)["seconds"]
            results.setdefault(who, []).append(s)
            print(f"# {who} run {rep + 1}: " + ", ".join(f"{k} {v:.1f} s" for k, v in s.items()), flush=True)
            if reference is None:
                reference = w
            else:
                ta, tb = [], []
                dig.walk(reference, "", ta)
                dig.walk(w, "", tb)
                dig.walk(os.path.join(os.path.dirname(reference), "codes"), "codes", ta)
                dig.walk(codes, "codes", tb)
                same = sorted(ta) == sorted(tb)
                print(f"#   byte-identical to the reference: {same}", flush=True)
                if not same:
                    sys.exit("outputs differ")
    med = {who: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for who, rs in results.items()}
    one = med.get(f"dask{a.workers[0]}")
    print(f"\n{a.points:,} points; medians of {a.runs}; seconds (speed-up over {a.workers[0]} worker)")
    keys = [k for k in ["tile", "patches", "train", "report", "wall", "encode"] if k in med["cli"]]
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
