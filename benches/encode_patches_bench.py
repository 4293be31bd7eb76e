#!/usr/bin/env python3
"""`patchdict encode` on real patch rows against `spams.omp`, in one run, interleaved.

Usage: benches/encode_patches_bench.py --patches DIR --model MODEL [--bin PATCHDICT]
                                       [--baseline OLD_PATCHDICT] [--repeats R]
                                       [--threads T] [--work DIR]

dict_bench.py times encode on make_signals.py's synthetic set, whose file says nothing of
a basis, so encode there skips the surface error. On a patch folder the error is part of
every encode (`surface_error`, ‖Φ(x − x̂)‖/‖Φx‖ over the disc), and this measures that
case: the rows of DIR's shards (column `coeffs`, float32), MODEL's dictionary.npy.
Each repeat runs
  * `spams.omp` on all rows in memory, float32 arrays, L = the model's sparsity, T threads
    (dict_bench.spams_omp: eps = lambda1 = 0, every code must hold L atoms);
  * `patchdict encode DIR --model MODEL --out TMP --json` with --bin, a whole process,
    Parquet in and out, surface error included (rows/s = rows / wall);
  * the same with --baseline, when given (an older build, on the same rows).
Prints medians and the ratios, then one JSON line.
"""
import argparse, glob, json, os, shutil, statistics, sys, tempfile, time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from benchlib import timed  # noqa: E402
import dict_bench  # noqa: E402

med = statistics.median


def rows_of(patches):
    parts = sorted(glob.glob(os.path.join(patches, "part-*.parquet")))
    if not parts:
        sys.exit(f"{patches}: no part-*.parquet")
    xs = [dict_bench.load(p) for p in parts]
    return np.ascontiguousarray(np.concatenate(xs))


def encode(binary, patches, model, work, threads):
    out = os.path.join(work, "codes")
    shutil.rmtree(out, ignore_errors=True)
    cmd = [binary, "encode", patches, "--model", model, "--out", out, "--threads", str(threads), "-q", "--json"]
    w, _, text = timed(cmd)
    return w, json.loads(text)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patches", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--bin", default="target/release/patchdict")
    ap.add_argument("--baseline")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work")
    a = ap.parse_args()
    work = a.work or tempfile.mkdtemp(prefix="encode-patches-")
    os.makedirs(work, exist_ok=True)
    X = rows_of(a.patches)
    D = np.load(os.path.join(a.model, "dictionary.npy")).astype(np.float32)
    with open(os.path.join(a.model, "train.json")) as f:
        L = json.load(f)["params"]["sparsity"]
    # SPAMS takes signals and atoms as columns, Fortran order.
    Xs = np.asfortranarray(X.T)
    Ds = np.asfortranarray(D.T)
    rows = X.shape[0]
    print(f"{rows} rows of {X.shape[1]}, K = {D.shape[0]}, L = {L}, {a.threads} threads", flush=True)
    spams_s, ours_s, base_s, summary = [], [], [], None
    for r in range(a.repeats):
        t = time.perf_counter()
        dict_bench.spams_omp(Xs, Ds, a.threads, L)
        spams_s.append(time.perf_counter() - t)
        w, summary = encode(a.bin, a.patches, a.model, work, a.threads)
        ours_s.append(w)
        line = f"repeat {r + 1}: spams.omp f32 {spams_s[-1]:.2f} s, encode {w:.2f} s"
        if a.baseline:
            wb, _ = encode(a.baseline, a.patches, a.model, work, a.threads)
            base_s.append(wb)
            line += f", baseline encode {wb:.2f} s"
        print(line, flush=True)
    res = {
        "rows": rows,
        "spams_omp_f32_signals_per_s": rows / med(spams_s),
        "encode_rows_per_s": rows / med(ours_s),
        "ratio_encode_over_spams_f32": med(spams_s) / med(ours_s),
        "surface_error": summary.get("surface_error"),
        "rmse": summary.get("rmse"),
    }
    if base_s:
        res["baseline_encode_rows_per_s"] = rows / med(base_s)
        res["speedup_over_baseline"] = med(base_s) / med(ours_s)
    print(
        f"medians of {a.repeats}: spams.omp f32 {res['spams_omp_f32_signals_per_s'] / 1e3:.1f}k signals/s, "
        f"encode {res['encode_rows_per_s'] / 1e3:.1f}k rows/s (whole process, surface error included): "
        f"{res['ratio_encode_over_spams_f32']:.2f}x"
        + (f"; baseline encode {res['baseline_encode_rows_per_s'] / 1e3:.1f}k rows/s, "
           f"{res['speedup_over_baseline']:.2f}x faster now" if base_s else "")
    )
    print(json.dumps(res))
    if not a.work:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
