#!/usr/bin/env python3
"""Dictionary-learning benchmark: `patchdict train`/`encode` against SPAMS on the same file,
in one run, interleaved (anchor, ours, anchor, ours, ...) so background load hits both alike.

Usage: benches/dict_bench.py [--repeats R] [--bin PATCHDICT] [--data DIR] [--threads T]
                             [--memory] [--memory-data DIR] [--memory-budget 128MiB]
                             [--memory-batch-size B] [--work DIR]

Data: DIR/signals.parquet (column `coeffs`, fixed_size_list<float32, n>) and
DIR/true_dictionary.npy; K=256, L=8 (the signals100k set). Each repeat runs:
  * anchor (in this process, calls copied from ../shared/bench/anchor_dictlearn.py):
    `spams.trainDL` 5 epochs (iter = 5N/512, batchsize 512, SPARSITY mode, lambda1=L), from
    the random-rows initial dictionary, in float64 as anchor_dictlearn.py runs it;
  * ours, whole processes: `patchdict train DATA --out TMP --atoms 256 --sparsity 8 -q --json`
    (defaults otherwise);
  * the coding anchor on equal terms with ours: `spams.omp` on all rows, in memory, with
    *our learned* dictionary (the one encode uses), T threads, on float32 arrays (the goal's
    precision, ours) and, for reference, on float64 arrays (signals/s); eps and lambda1 are
    given as 0 and every code must hold L atoms (see `spams_omp`);
  * ours: `patchdict encode DATA --model TMP --out TMP2 --json`, a whole process, Parquet in
    and out (rows/s = N / wall, and its own coding_signals_per_sec).
RMSE (both): sklearn `sparse_encode` OMP (L=8) of the first 10k rows with the learned
dictionary; recovery: a true atom is found when some learned atom has 1 - |<d,d0>| < 0.01.
Goals: train time / SPAMS 5-epoch time <= 0.2; encode rows/s / SPAMS omp float32 signals/s >= 3.

--memory: also trains on --memory-data (signals1m) with --memory-budget, once with
--batch-size unspecified and once with --batch-size B, and reports peak RSS (wait4
`/usr/bin/time -v`'s figure, for every run of ours) against budget + 32 MiB, seconds, held-out RMSE.
Prints a compact table and a final JSON line. The default binary is a copy
(/tmp/pd-bench/patchdict) so a concurrent `cargo build` does not swap it mid-run.
"""
import argparse, json, os, shutil, statistics, sys, tempfile, time, warnings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchlib import parse_budget, timed  # noqa: E402

warnings.filterwarnings("ignore")
import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

K, L, EPOCHS, BATCH = 256, 8, 5, 512
med = statistics.median


def load(path):
    col = pq.read_table(path, columns=["coeffs"]).column(0).combine_chunks()
    return col.flatten().to_numpy().reshape(len(col), -1).astype(np.float32)


def rmse_omp(Xe, D):
    # anchor_dictlearn.py's rmse_omp, verbatim (D used as given, no renormalisation)
    from sklearn.decomposition import sparse_encode
    C = sparse_encode(Xe, D, algorithm="omp", n_nonzero_coefs=L)
    return float(np.sqrt(np.mean((Xe - C @ D) ** 2)))


def spams_omp(X, D, threads, l=L):
    """spams.omp with L atoms a signal, refusing a result that is not L atoms a signal.

    eps and lambda1 are passed explicitly (0: no early stop). Without them spams-bin 2.6.14's
    float32 path reads an uninitialised tolerance: in 2 of 6 fresh processes every code
    came back empty, in a third of the time, which an earlier version of this script timed
    as coding."""
    import spams
    C = spams.omp(X, D, L=l, eps=0.0, lambda1=0.0, numThreads=threads)
    if C.nnz != l * X.shape[1]:
        sys.exit(f"spams.omp ({X.dtype}) returned {C.nnz} nonzeros for {X.shape[1]} signals, expected {l} each")
    return C


def recovery(D, D0):
    Dn = D / np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
    return float(np.mean((1 - np.abs(Dn @ D0.T)).min(axis=0) < 0.01))


def run(cmd, work):
    """benchlib.timed through `/usr/bin/time -v`: (wall s, peak RSS MiB, stdout).

    wait4's ru_maxrss for a child of this process is useless here: the forked copy of this
    (~1 GiB, it holds the signals) process is charged to the child's maxrss at exec. The
    grandchild that /usr/bin/time forks starts from a ~2 MiB process, so its figure is clean."""
    f = os.path.join(work, "time-v.txt")
    w, _, out = timed(["/usr/bin/time", "-v", "-o", f] + cmd)
    with open(f) as fh:
        kb = [l for l in fh if "Maximum resident set size" in l][0].split(":")[1]
    return w, int(kb) / 1024.0, out


def norm_dev(D):
    return float(np.max(np.abs(np.linalg.norm(D, axis=1) - 1)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bin", default="/tmp/pd-bench/patchdict")
    ap.add_argument("--data", default=os.path.join(ROOT, "target", "bench", "signals100k"))
    ap.add_argument("--threads", type=int, default=2, help="SPAMS threads (ours: its default, all cores)")
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--memory-only", action="store_true", help="skip the comparison, run only --memory")
    ap.add_argument("--memory-data", default=os.path.join(ROOT, "target", "bench", "signals1m"))
    ap.add_argument("--memory-budget", default="128MiB")
    ap.add_argument("--memory-batch-size", default="1024", help="the explicit --batch-size of the 2nd memory run")
    ap.add_argument("--work", default=None, help="scratch folder (default: a temp dir, removed at the end)")
    a = ap.parse_args()
    if not os.access(a.bin, os.X_OK):
        sys.exit(f"{a.bin}: not found; cp target/release/patchdict /tmp/pd-bench/patchdict first")
    work = a.work or tempfile.mkdtemp(prefix="dict-bench-")
    os.makedirs(work, exist_ok=True)
    load0 = os.getloadavg()
    rows, result = [], {"bin": a.bin, "repeats": a.repeats, "loadavg_start": [round(x, 2) for x in load0]}

    if not a.memory_only:
        sig = os.path.join(a.data, "signals.parquet")
        X = load(sig)
        D0 = np.load(os.path.join(a.data, "true_dictionary.npy"))
        N, n = X.shape
        Xe = X[:10000]
        import spams
        rng = np.random.default_rng(0)
        Dinit = X[rng.choice(N, K, replace=False)].astype(np.float64)
        Dinit /= np.linalg.norm(Dinit, axis=1, keepdims=True)
        Xf = np.asfortranarray(X.T.astype(np.float64)); Df = np.asfortranarray(Dinit.T)
        m = min(N, 100000)
        X32 = np.asfortranarray(X[:m].T)
        r = {k: [] for k in ("sp_omp", "sp_omp64", "sp_dl_s", "sp_dl_rmse", "sp_dl_rec", "tr_s", "tr_rss", "tr_rmse",
                             "tr_rec", "tr_normdev", "tr_heldout", "tr_epochs", "en_s", "en_rows", "en_coding",
                             "en_rss", "en_reported")}
        model, codes = os.path.join(work, "model"), os.path.join(work, "codes")
        for rep in range(a.repeats):
            # anchor
            t = time.perf_counter()
            D = spams.trainDL(Xf, D=Df, mode=spams.spams_wrap.SPARSITY, lambda1=L, iter=EPOCHS * N // BATCH,
                              batchsize=BATCH, numThreads=a.threads, verbose=False).T
            r["sp_dl_s"].append(time.perf_counter() - t)
            r["sp_dl_rmse"].append(rmse_omp(Xe, D)); r["sp_dl_rec"].append(recovery(D, D0))
            # ours
            shutil.rmtree(model, ignore_errors=True)
            w, rss, text = run([a.bin, "train", sig, "--out", model, "--atoms", str(K), "--sparsity", str(L),
                                "-q", "--json"], work)
            s = json.loads(text)
            Dm = np.load(os.path.join(model, "dictionary.npy")).astype(np.float32)
            if Dm.shape != (K, n):
                sys.exit(f"dictionary.npy has shape {Dm.shape}, expected {(K, n)}")
            r["tr_s"].append(w); r["tr_rss"].append(rss)
            r["tr_rmse"].append(rmse_omp(Xe, Dm)); r["tr_rec"].append(recovery(Dm, D0))
            r["tr_normdev"].append(norm_dev(Dm))
            # the coding anchor: the same rows, the same dictionary as our encode below
            D32 = np.asfortranarray(Dm.T)
            t = time.perf_counter(); C = spams_omp(X32, D32, a.threads)
            r["sp_omp"].append(m / (time.perf_counter() - t))
            D64, X64 = np.asfortranarray(D32.astype(np.float64)), np.asfortranarray(X32.astype(np.float64))
            t = time.perf_counter(); C64 = spams_omp(X64, D64, a.threads)
            r["sp_omp64"].append(m / (time.perf_counter() - t))
            if rep == 0:
                e32 = float(np.sqrt(np.mean((X32 - D32 @ C) ** 2)))
                e64 = float(np.sqrt(np.mean((X64 - D64 @ C64) ** 2)))
                result["spams_omp_rmse_f32_f64"] = [e32, e64]
            del D64, X64, C, C64
            r["tr_heldout"].append(s.get("heldout_rmse")); r["tr_epochs"].append(s.get("epochs"))
            if rep == 0:
                result["train_summary_first"] = s
            shutil.rmtree(codes, ignore_errors=True)
            w, rss, text = run([a.bin, "encode", sig, "--model", model, "--out", codes, "--json"], work)
            e = json.loads(text)
            r["en_s"].append(w); r["en_rows"].append(N / w); r["en_rss"].append(rss)
            r["en_coding"].append(e.get("coding_signals_per_sec")); r["en_reported"].append(e.get("signals_per_sec"))
            if rep == 0:
                result["encode_summary_first"] = e
            print(f"# repeat {rep + 1}/{a.repeats}: spams omp f32 {r['sp_omp'][-1]:.0f}/s f64 {r['sp_omp64'][-1]:.0f}/s, trainDL {r['sp_dl_s'][-1]:.2f}s;"
                  f" ours train {r['tr_s'][-1]:.2f}s, encode {r['en_rows'][-1]:.0f} rows/s;"
                  f" load {os.getloadavg()[0]:.2f}", file=sys.stderr, flush=True)

        def m_(k):
            v = [x for x in r[k] if x is not None]
            return med(v) if v else None
        rows += [
            ("spams omp f32 (our D, in memory)", f"{m_('sp_omp'):,.0f} sig/s", "", ""),
            ("spams omp f64 (our D, in memory)", f"{m_('sp_omp64'):,.0f} sig/s", "", ""),
            (f"spams trainDL {EPOCHS} ep", f"{m_('sp_dl_s'):.2f} s", f"{m_('sp_dl_rmse'):.5f}", f"{m_('sp_dl_rec'):.3f}"),
            ("patchdict train (process)", f"{m_('tr_s'):.2f} s", f"{m_('tr_rmse'):.5f}", f"{m_('tr_rec'):.3f}"),
            ("patchdict encode (process)", f"{m_('en_rows'):,.0f} rows/s", "", ""),
            ("  encode coding_signals_per_sec", f"{m_('en_coding'):,.0f} sig/s" if m_('en_coding') else "n/a", "", ""),
        ]
        tr_ratio = m_("tr_s") / m_("sp_dl_s")
        en_ratio = m_("en_rows") / m_("sp_omp")
        en_ratio_coding = m_("en_coding") / m_("sp_omp") if m_("en_coding") else None
        result.update({
            "N": N, "dim": n, "K": K, "L": L, "spams_threads": a.threads,
            "spams_omp_f32_signals_per_s": round(m_("sp_omp")),
            "spams_omp_f64_signals_per_s": round(m_("sp_omp64")),
            "spams_traindl5_s": round(m_("sp_dl_s"), 3), "spams_traindl5_rmse": m_("sp_dl_rmse"),
            "spams_traindl5_recovery": m_("sp_dl_rec"),
            "ours_train_s": round(m_("tr_s"), 3), "ours_train_rmse": m_("tr_rmse"), "ours_train_recovery": m_("tr_rec"),
            "ours_train_heldout_rmse": m_("tr_heldout"), "ours_train_peak_rss_mib": round(m_("tr_rss"), 1),
            "ours_dict_max_norm_dev": max(r["tr_normdev"]), "ours_train_epochs": r["tr_epochs"],
            "ours_encode_s": round(m_("en_s"), 3), "ours_encode_rows_per_s": round(m_("en_rows")),
            "ours_encode_reported_signals_per_sec": m_("en_reported"),
            "ours_encode_coding_signals_per_sec": m_("en_coding"), "ours_encode_peak_rss_mib": round(m_("en_rss"), 1),
            "ratio_train_over_spams5": round(tr_ratio, 3), "goal_train_ratio_max": 0.2,
            "ratio_encode_over_spams_omp_f32": round(en_ratio, 2),
            "ratio_encode_over_spams_omp_f64": round(m_("en_rows") / m_("sp_omp64"), 2), "goal_encode_ratio_min": 3,
            "ratio_encode_coding_over_spams_omp": round(en_ratio_coding, 2) if en_ratio_coding else None,
            "raw": {k: [round(x, 5) if isinstance(x, float) else x for x in v] for k, v in r.items()},
        })
        rows += [
            ("ratio train / spams 5 ep", f"{tr_ratio:.3f}", "goal <= 0.2", "OK" if tr_ratio <= 0.2 else "MISS"),
            ("ratio encode / spams omp f32", f"{en_ratio:.2f}", "goal >= 3", "OK" if en_ratio >= 3 else "MISS"),
        ]
        if en_ratio_coding:
            rows.append(("  (coding-only rate / spams omp)", f"{en_ratio_coding:.2f}", "", ""))

    if a.memory or a.memory_only:
        sig1m = os.path.join(a.memory_data, "signals.parquet")
        limit = parse_budget(a.memory_budget) + 32 * 2**20
        mem = []
        for bs in (None, a.memory_batch_size):
            model = os.path.join(work, "model1m")
            shutil.rmtree(model, ignore_errors=True)
            cmd = [a.bin, "train", sig1m, "--out", model, "--atoms", str(K), "--sparsity", str(L),
                   "--memory-budget", a.memory_budget, "-q", "--json"] + (["--batch-size", bs] if bs else [])
            try:
                w, rss, text = run(cmd, work)
            except SystemExit as e:  # e.g. refused up front: record it, go on
                mem.append({"batch_size_arg": bs, "error": str(e.code)[-400:]})
                rows.append((f"train 1M @{a.memory_budget} bs={bs or 'auto'}", "FAILED", "", ""))
                print(f"# memory run bs={bs or 'auto'} failed: {e.code}", file=sys.stderr, flush=True)
                continue
            s = json.loads(text)
            rec = {"batch_size_arg": bs, "wall_s": round(w, 2), "peak_rss_mib": round(rss, 1),
                   "limit_mib": limit / 2**20, "within_budget_plus_32mib": rss * 2**20 <= limit,
                   "heldout_rmse": s.get("heldout_rmse"), "reported_seconds": s.get("seconds"), "summary": s}
            mem.append(rec)
            rows.append((f"train 1M @{a.memory_budget} bs={bs or 'auto'}", f"{w:.1f} s",
                         f"RSS {rss:.0f}/{limit / 2**20:.0f} MiB",
                         f"heldout {s.get('heldout_rmse')}" + ("" if rec["within_budget_plus_32mib"] else " OVER")))
            print(f"# memory run bs={bs or 'auto'}: {w:.1f}s, peak RSS {rss:.1f} MiB", file=sys.stderr, flush=True)
        result["memory"] = mem

    result["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"{'what':34} {'value':>18} {'rmse / note':>18} {'recovery / ok':>14}")
    for row in rows:
        print(f"{row[0]:34} {row[1]:>18} {row[2]:>18} {row[3]:>14}")
    print(f"load average start {load0[0]:.2f}, end {result['loadavg_end'][0]:.2f} (2 cores)")
    print(json.dumps(result), flush=True)
    if not a.work:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
