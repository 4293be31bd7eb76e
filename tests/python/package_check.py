#!/usr/bin/env python3
"""The Python package (python/) installs, imports without Dask, and gives the CLI's bytes.

    python3 tests/python/package_check.py --patchdict target/debug/patchdict --work target/pkgcheck

Run with any Python 3.11+: it makes a fresh venv in WORK/venv, installs numpy and pyarrow,
then `pip install ./python` (maturin builds the extension; set CARGO_BUILD_JOBS to bound
the build's cores), timed; then runs itself again inside the venv (`--inside`) for the
checks:

- `import patchdict` works in a venv without Dask, and imports no Dask;
- the `.pyi` stubs list every native function with a docstring, and each stage's keyword
  parameters are exactly the library's parameter names with the library's defaults;
- `patchdict.run("configs/demo.toml")` writes the same files as `patchdict run` of the same
  config, byte for byte (timings and mtimes normalised as `benches/digests.py` does), and
  returns the summary the CLI's `--json` prints;
- `tile`, `patches`, `train`, `encode` and `report` called one by one write the same bytes
  as the CLI commands with the same parameters;
- `read_points` gives the points `patchdict convert` writes (with and without a box);
- `omp_encode` gives exactly `patchdict encode`'s codes, for any thread count;
- bad inputs raise the exception class of their kind, with the CLI's message (which names
  the file); bad keywords raise TypeError or ParamError naming the key;
- the GIL is released while a function works, and functions run inside a
  `concurrent.futures.ProcessPoolExecutor` (spawned and forked workers).

`--keep-venv` reuses WORK/venv and its installed package (for iterating on the checks).
"""

import argparse
import ast
import errno
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import threading
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

failures = []
passed = [0]


def check(ok, what):
    print(("ok    " if ok else "FAIL  ") + what, flush=True)
    if ok:
        passed[0] += 1
    else:
        failures.append(what)
    return ok


def sh(cmd, cwd=None, env=None):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r


# ---------------------------------------------------------------------------------------
# Outside: the venv and the install.


def outside(a):
    work = os.path.abspath(a.work)
    venv = os.path.join(work, "venv")
    py = os.path.join(venv, "bin", "python")
    os.makedirs(work, exist_ok=True)
    if not (a.keep_venv and os.path.exists(py)):
        shutil.rmtree(venv, ignore_errors=True)
        sh([sys.executable, "-m", "venv", venv])
        pip = [py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        sh(pip + ["numpy", "pyarrow"])
        t = time.monotonic()
        # Built in place, so cargo reuses python/target between runs; `pip install ./python`
        # exactly as a user types it.
        r = subprocess.run(pip + ["./python"], cwd=REPO)
        if r.returncode != 0:
            sys.exit(f"pip install ./python failed ({r.returncode})")
        print(
            f"pip install ./python: {time.monotonic() - t:.0f} s "
            f"(CARGO_BUILD_JOBS={os.environ.get('CARGO_BUILD_JOBS', 'unset')})",
            flush=True,
        )
    r = subprocess.run(
        [py, os.path.abspath(__file__), "--inside", "--patchdict", os.path.abspath(a.patchdict),
         "--work", work]
    )
    sys.exit(r.returncode)


# ---------------------------------------------------------------------------------------
# Inside the venv.


def digests_module():
    spec = importlib.util.spec_from_file_location("digests", os.path.join(REPO, "benches", "digests.py"))
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def tree(dig, root):
    out = []
    dig.walk(root, "", out)
    return sorted(out)


def same_tree(dig, a, b, what):
    ta, tb = tree(dig, a), tree(dig, b)
    names_a, names_b = [n for n, _ in ta], [n for n, _ in tb]
    if not check(names_a == names_b, f"{what}: the same files ({len(ta)})"):
        print("  only CLI:", sorted(set(names_a) - set(names_b)))
        print("  only Python:", sorted(set(names_b) - set(names_a)))
        return
    differ = [n for (n, x), (_, y) in zip(ta, tb) if x != y]
    check(not differ, f"{what}: every file byte-identical (timings normalised)")
    for n in differ:
        print("  differs:", n)


def check_import():
    check(importlib.util.find_spec("dask") is None, "the venv has no Dask")
    import patchdict

    check("dask" not in sys.modules, "import patchdict imports no Dask")
    check(isinstance(patchdict.__version__, str), f"patchdict {patchdict.__version__} imports")
    return patchdict


def stub_functions(path):
    tree_ = ast.parse(open(path).read())
    funcs, classes = {}, {}
    for node in tree_.body:
        if isinstance(node, ast.FunctionDef):
            funcs[node.name] = node
        elif isinstance(node, ast.ClassDef):
            classes[node.name] = node
    return funcs, classes


# Keyword parameters of each stage that are not its parameter type's (resources and
# modes of the call), with their defaults in the stub.
EXTRAS = {
    "tile": {"force"},
    "patches": {"memory_budget", "threads"},
    "train": {"resume"},
    # The runner hook of a distributed front end (patchdict.dask), not a stage parameter.
    "encode": {"shards"},
    "report": set(),
}
REQUIRED = {"tile": {"halo"}, "patches": {"radius"}, "train": {"atoms", "sparsity"}}


def check_stubs(patchdict):
    from patchdict import _native

    stub = os.path.join(os.path.dirname(patchdict.__file__), "_native.pyi")
    check(os.path.exists(stub), "the stubs are installed (_native.pyi)")
    check(os.path.exists(os.path.join(os.path.dirname(patchdict.__file__), "py.typed")), "py.typed is installed")
    funcs, classes = stub_functions(stub)
    native = {n for n in dir(_native) if not n.startswith("__") and callable(getattr(_native, n))}
    check(set(funcs) | set(classes) == native,
          f"the stubs name exactly the native functions and classes ({sorted(native)})")
    for name, f in funcs.items():
        check(ast.get_docstring(f) is not None, f"stub {name}() has a docstring")
        obj = getattr(_native, name, None)
        check(bool(getattr(obj, "__doc__", None)), f"native {name}() has a docstring")
    for name, c in classes.items():
        check(ast.get_docstring(c) is not None, f"stub class {name} has a docstring")
        for f in c.body:
            if isinstance(f, ast.FunctionDef) and not f.name.startswith("__iter"):
                check(ast.get_docstring(f) is not None, f"stub {name}.{f.name} has a docstring")
    # Positional parameters as the native signatures declare them.
    import inspect
    for name, f in funcs.items():
        try:
            sig = inspect.signature(getattr(_native, name))
        except (TypeError, ValueError):
            check(False, f"native {name}() has a signature")
            continue
        pos_native = [p.name for p in sig.parameters.values()
                      if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        pos_stub = [x.arg for x in f.args.posonlyargs + f.args.args]
        check(pos_native == pos_stub, f"{name}(): positional parameters {pos_stub} match the native ones")
    # Each stage's keywords are its parameter type's, with its defaults.
    for stage in EXTRAS:
        f = funcs[stage]
        kw = {}
        for arg, default in zip(f.args.kwonlyargs, f.args.kw_defaults):
            name = "lambda" if arg.arg == "lambda_" else arg.arg
            kw[name] = default
        want = _native._param_defaults(stage)
        declared = set(kw) - EXTRAS[stage]
        check(declared == set(want),
              f"{stage}(): the stub's keywords are the library's parameters "
              f"(missing {sorted(set(want) - declared)}, extra {sorted(declared - set(want))})")
        for k, node in kw.items():
            if k in EXTRAS[stage] or k not in want:
                continue
            if k in REQUIRED.get(stage, set()):
                check(node is None, f"{stage}(): {k} is required, as on the command line")
                continue
            got = ast.literal_eval(node) if node is not None else "(required)"
            check(got == want[k], f"{stage}(): default {k} = {got!r} is the library's {want[k]!r}")


def check_run(patchdict, dig, exe, work):
    cli, py = os.path.join(work, "run-cli"), os.path.join(work, "run-py")
    for d in (cli, py):
        shutil.rmtree(d, ignore_errors=True)
        os.makedirs(d)
        # The same relative paths on both sides: manifests and checkpoints record them.
        os.symlink(os.path.join(REPO, "configs"), os.path.join(d, "configs"))
    r = sh([exe, "--quiet", "run", "configs/demo.toml", "--work", "out", "--json"], cwd=cli)
    cli_summary = json.loads(r.stdout)
    code = ("import json, logging, sys, patchdict\n"
            "logging.basicConfig(level=logging.INFO, format='%(name)s: %(message)s')\n"
            "s = patchdict.run('configs/demo.toml', work='out')\n"
            "json.dump(s, sys.stdout)\n")
    r = sh([sys.executable, "-c", code], cwd=py)
    py_summary = json.loads(r.stdout)
    logged = [l for l in r.stderr.splitlines() if l.startswith("patchdict: [")]
    check(len(logged) == 4 and "tile terrain" in logged[0],
          f"run() logs each stage's line to the patchdict logger ({logged[:1]} ...)")
    same_tree(dig, os.path.join(cli, "out"), os.path.join(py, "out"), "run(configs/demo.toml) vs patchdict run")
    check(dig.scrub(cli_summary) == dig.scrub(py_summary),
          "run() returns the summary `patchdict run --json` prints (timings aside)")
    return os.path.join(py, "out")


def check_stages(patchdict, dig, exe, work, las):
    cli, py = os.path.join(work, "stages-cli"), os.path.join(work, "stages-py")
    for d in (cli, py):
        shutil.rmtree(d, ignore_errors=True)
        os.makedirs(d)
        os.symlink(las, os.path.join(d, "terrain.las"))
    # Non-default values wherever a keyword could be dropped on the way.
    for cmd in (
        ["tile", "terrain.las", "--out", "tiles", "--halo", "13.5", "--tile-size", "60"],
        ["patches", "tiles", "--out", "patches", "--radius", "2", "--grid", "12",
         "--smoothness", "1e-3", "--lambda", "0.002", "--memory-budget", "256MiB"],
        ["train", "patches", "--out", "model", "--atoms", "24", "--sparsity", "3",
         "--seed", "7", "--epochs", "3", "--checkpoint-every", "5"],
        ["encode", "patches", "--model", "model", "--out", "codes", "--sparsity", "2"],
        ["report", "model", "--out", "report", "--coefficients"],
    ):
        sh([exe, "--quiet", *cmd], cwd=cli)
    here = os.getcwd()
    os.chdir(py)
    try:
        s = patchdict.tile("terrain.las", "tiles", halo=13.5, tile_size=60.0)
        check(s["tiles"] > 1 and s["points"] > 0, f"tile() returns its summary ({s['tiles']} tiles)")
        s = patchdict.patches("tiles", "patches", radius=2, grid=12, smoothness=1e-3,
                              lambda_=0.002, memory_budget="256MiB")
        check(s["totals"]["rows"] > 0, f"patches() returns its summary ({s['totals']['rows']} rows)")
        s = patchdict.train(["patches"], "model", atoms=24, sparsity=3, seed=7, epochs=3,
                            checkpoint_every=5)
        check(s["atoms"] == 24, "train() returns its summary")
        s = patchdict.encode("patches", "model", "codes", sparsity=2)
        check(s["rows"] > 0 and s["sparsity"] == 2, "encode() returns its summary")
        s = patchdict.report("model", "report", coefficients=True)
        check("atoms.png" in s["files"], "report() returns its summary")
    finally:
        os.chdir(here)
    same_tree(dig, cli, py, "tile/patches/train/encode/report vs the CLI commands")
    return cli, py


def check_points(patchdict, exe, work, las):
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = patchdict.info(las)
    check(info["format"] == "las" and info["points"] > 0, f"info() reads the header ({info['points']} points)")
    out = os.path.join(work, "points.parquet")
    sh([exe, "--quiet", "convert", las, "--out", out])
    want = pq.read_table(out)
    reader = patchdict.read_points(las, chunk_points=50_000)
    check(isinstance(reader.schema, pa.Schema), "PointReader.schema is a pyarrow.Schema")
    batches = list(reader)
    check(all(isinstance(b, pa.RecordBatch) for b in batches), f"read_points yields {len(batches)} RecordBatches")
    check(all(b.num_rows <= 50_000 for b in batches) and len(batches) > 1, "no batch exceeds chunk_points")
    got = pa.Table.from_batches(batches)
    check(got.schema.names == want.schema.names, f"read_points' columns are convert's {want.schema.names}")
    check(got.select(want.schema.names).equals(want.select(want.schema.names)) if got.schema.names == want.schema.names else False,
          f"read_points gives convert's points, value for value ({got.num_rows})")
    meta = {k.decode(): v.decode() for k, v in (reader.schema.metadata or {}).items()}
    # convert writes its keys as Parquet file metadata, beside pyarrow's ARROW:schema.
    wmeta = {k.decode(): v.decode() for k, v in (pq.ParquetFile(out).metadata.metadata or {}).items()
             if k.decode().startswith("patchdict.")}
    check(meta == wmeta and "patchdict.source" in meta,
          f"read_points' metadata is convert's ({sorted(meta)})")
    check(reader.points_read == info["points"] and reader.dropped == 0, "points_read counts the file")
    b = info["bounds"]
    mid_x, mid_y = (b["min"][0] + b["max"][0]) / 2, (b["min"][1] + b["max"][1]) / 2
    box = [b["min"][0], b["min"][1], mid_x, mid_y]
    box_s = ",".join(map(str, box))
    out_b = os.path.join(work, "points-box.parquet")
    sh([exe, "--quiet", "convert", las, "--out", out_b, "--bounds", box_s])
    want_b = pq.read_table(out_b)
    r2 = patchdict.read_points(las, bounds=box)
    got_b = pa.Table.from_batches(list(r2), schema=r2.schema)
    check(got_b.num_rows == want_b.num_rows and got_b.column("x").equals(want_b.column("x")),
          f"read_points(bounds=...) keeps convert --bounds' points ({got_b.num_rows}, {r2.outside} outside)")


def check_omp(patchdict, stages_py):
    import numpy as np
    import pyarrow.parquet as pq

    model = os.path.join(stages_py, "model")
    D = np.load(os.path.join(model, "dictionary.npy"))
    shards = sorted(f for f in os.listdir(os.path.join(stages_py, "patches")) if f.endswith(".parquet"))
    X = np.concatenate([
        np.stack(pq.read_table(os.path.join(stages_py, "patches", f), columns=["coeffs"])
                 .column("coeffs").to_numpy(zero_copy_only=False)).astype(np.float32)
        for f in shards
    ])
    codes = patchdict.omp_encode(D, X, 2)
    enc = pq.read_table(os.path.join(stages_py, "codes")).sort_by([("source", "ascending"), ("row", "ascending")])
    atoms = enc.column("atoms").to_pylist()
    values = enc.column("values").to_pylist()
    same = len(atoms) == X.shape[0]
    for i in range(min(len(atoms), X.shape[0])):
        k = int(codes["nnz"][i])
        if (list(codes["atoms"][i, :k]) != atoms[i]
                or not np.array_equal(codes["values"][i, :k], np.array(values[i], dtype=np.float32))):
            same = False
            break
    check(same, f"omp_encode gives encode's codes, bit for bit ({X.shape[0]} rows)")
    check(np.array_equal(codes["residual_norm"], enc.column("residual_norm").to_numpy()),
          "omp_encode's residual_norm is encode's")
    one = patchdict.omp_encode(D, X, 2, threads=1)
    check(all(np.array_equal(one[k], codes[k]) for k in codes), "omp_encode's codes do not depend on threads")
    return D, X, codes


def check_errors(patchdict, exe, work, las):
    import warnings

    d = os.path.join(work, "errors")
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(d)

    def cli_message(*args):
        r = subprocess.run([exe, "--quiet", *args], cwd=d, capture_output=True, text=True)
        lines = [l for l in r.stderr.splitlines() if l.startswith("error: ")]
        return r.returncode, (lines[0][len("error: "):] if lines else r.stderr)

    def raises(fn, cls, what):
        try:
            fn()
        except cls as e:
            check(True, f"{what}: raises {type(e).__name__}")
            return e
        except Exception as e:  # noqa: BLE001 - the wrong class is what is reported
            check(False, f"{what}: raised {type(e).__name__} ({e}), not {cls.__name__}")
            return None
        check(False, f"{what}: raised nothing")
        return None

    here = os.getcwd()
    os.chdir(d)
    try:
        with open("bad.las", "wb") as f:
            f.write(b"LASF" + bytes(60))
        e = raises(lambda: patchdict.info("bad.las"), patchdict.InputError, "a malformed LAS header")
        if e:
            code, msg = cli_message("info", "bad.las")
            check(str(e) == msg, f"  with the CLI's message: {msg!r}")
            check("bad.las" in str(e) and e.path.endswith("bad.las") and e.input_error and code == 2,
                  "  naming the file; input_error, as the CLI's exit status 2")
        e = raises(lambda: patchdict.read_points("missing.las"), patchdict.IoError, "a missing file")
        if e:
            code, msg = cli_message("info", "missing.las")
            check(str(e) == msg and isinstance(e, OSError) and e.errno == errno.ENOENT,
                  f"  an OSError with errno ENOENT and the CLI's message {msg!r}")
        data = open(las, "rb").read()
        with open("cut.las", "wb") as f:
            f.write(data[: len(data) // 2])
        e = raises(lambda: list(patchdict.read_points("cut.las")), patchdict.TruncatedError, "a truncated LAS")
        if e:
            check("cut.las" in str(e) and 0 < e.read < e.expected, f"  naming the file and the counts: {e}")
        e = raises(lambda: patchdict.tile("cut.las", "t", halo=-1.0), patchdict.ParamError, "halo=-1")
        if e:
            check(e.key == "halo" and isinstance(e, ValueError) and str(e).startswith("halo = -1"),
                  f"  naming the key, as a ValueError: {e}")
        e = raises(lambda: patchdict.patches("t", "p", radius=1, grid="big"), patchdict.ParamError, "grid='big'")
        if e:
            check(e.key == "grid" and str(e).startswith("grid = 'big': "), f"  naming the key: {e}")
        raises(lambda: patchdict.tile("cut.las", "t", halo=1, colour=True), TypeError, "an unknown keyword")
        with open("bad.toml", "w") as f:
            f.write('[[dataset]]\nname = "d"\ninputs = ["bad.las"]\n\n'
                    '[[run]]\nname = "r"\ndatasets = ["d"]\nradius = 1.0\natoms = 8\nsparsity = 2\n')
        e = raises(lambda: patchdict.run("bad.toml", work="w"), patchdict.InputError, "run() over a bad input")
        if e:
            code, msg = cli_message("run", "bad.toml", "--work", "w2")
            check(e.run == "r" and e.stage == "tile" and str(e) == msg,
                  f"  with the run and stage, and the CLI's message {msg!r}")
        with open("typo.toml", "w") as f:
            f.write('[[dataset]]\nname = "d"\ninputs = ["bad.las"]\n\n'
                    '[[run]]\nname = "r"\ndatasets = ["d"]\nradius = 1.0\natoms = 8\nsparsity = 2\ngird = 3\n')
        e = raises(lambda: patchdict.run("typo.toml", work="w"), patchdict.UsageError, "a config with an unknown key")
        if e:
            check("gird" in str(e) and "typo.toml" in str(e), f"  naming the key and the file: {e}")
        os.symlink(las, "terrain.las")
        patchdict.tile("terrain.las", "tiles", halo=10)
        patchdict.patches("tiles", "patches", radius=1.5)
        e = raises(lambda: patchdict.patches("tiles", "patches", radius=1.5, grid=8), patchdict.MismatchError,
                   "patches into a folder made with another grid")
        if e:
            check(any(k == "grid" for k, _, _ in e.differences), f"  listing the difference: {e.differences}")
        os.makedirs("empty")
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            patchdict.tile(["terrain.las", "empty"], "tiles2", halo=10)
        msgs = [str(x.message) for x in w if issubclass(x.category, patchdict.PatchdictWarning)]
        check(any("empty" in m and "holds no" in m for m in msgs), f"a library warning is a PatchdictWarning: {msgs}")
    finally:
        os.chdir(here)


def check_gil(patchdict, D, X):
    import numpy as np

    # Enough rows that one single-threaded call takes a while.
    big = np.ascontiguousarray(np.tile(X, (max(1, 400_000 // X.shape[0]), 1)))
    started, done = threading.Event(), threading.Event()
    span = []

    def work():
        started.set()
        t = time.monotonic()
        patchdict.omp_encode(D, big, 3, threads=1)
        span.extend([t, time.monotonic()])
        done.set()

    th = threading.Thread(target=work)
    th.start()
    started.wait()
    # Holding the GIL, the call would freeze this thread from its start to its end (a
    # native call is never preempted): the loop would first run after it, or wait through
    # it. Released, the loop runs all along, waiting only for the OS scheduler.
    first, gap, last = None, 0.0, time.monotonic()
    while not done.is_set():
        now = time.monotonic()
        first = now if first is None else first
        gap, last = max(gap, now - last), now
    th.join()
    t0, t1 = span if span else (0.0, 0.0)
    took = t1 - t0
    check(took > 0.2, f"omp_encode on {big.shape[0]} rows takes {took:.2f} s")
    check(first is not None and first < t0 + took / 2 and gap < took / 2,
          f"the GIL is released: this thread ran during the call, never waiting more than "
          f"{gap * 1e3:.0f} ms")


def check_processes(patchdict, D, X, codes):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    import numpy as np

    parts = np.array_split(X, 4)
    for method in ("spawn", "fork"):
        # fork after this process has run rayon pools: the functions use pools of their
        # own, so a forked worker must not wait on threads it does not have.
        with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context(method)) as ex:
            futs = [ex.submit(patchdict.omp_encode, D, p, 2) for p in parts]
            try:
                got = [f.result(timeout=300) for f in futs]
            except Exception as e:  # noqa: BLE001 - any failure or hang is the finding
                check(False, f"omp_encode in a ProcessPoolExecutor ({method}): {type(e).__name__}: {e}")
                continue
        atoms = np.concatenate([g["atoms"] for g in got])
        values = np.concatenate([g["values"] for g in got])
        check(np.array_equal(atoms, codes["atoms"]) and np.array_equal(values, codes["values"]),
              f"omp_encode in a ProcessPoolExecutor ({method}) gives the in-process codes")


def inside(a):
    exe, work = a.patchdict, a.work
    os.environ.setdefault("RUST_BACKTRACE", "1")
    patchdict = check_import()
    dig = digests_module()
    check_stubs(patchdict)
    out = check_run(patchdict, dig, exe, work)
    las = os.path.join(out, "data", "terrain.las")
    _, stages_py = check_stages(patchdict, dig, exe, work, las)
    check_points(patchdict, exe, work, las)
    D, X, codes = check_omp(patchdict, stages_py)
    check_errors(patchdict, exe, work, las)
    check_gil(patchdict, D, X)
    check_processes(patchdict, D, X, codes)
    for f in failures:
        print("failed:", f)
    print(f"{passed[0]} passed, {len(failures)} failed")
    sys.exit(1 if failures else 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patchdict", required=True, help="the CLI binary to compare with")
    ap.add_argument("--work", required=True, help="scratch folder (the venv goes in WORK/venv)")
    ap.add_argument("--keep-venv", action="store_true", help="reuse WORK/venv and its installed package")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.inside:
        inside(a)
    else:
        outside(a)


if __name__ == "__main__":
    main()
