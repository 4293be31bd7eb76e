#!/usr/bin/env python3
"""The Dask runner writes `patchdict run`'s bytes, whatever the cluster, and survives faults.

    python3 tests/python/dask_check.py --patchdict target/debug/patchdict --work target/daskcheck

Makes a venv in WORK/venv with numpy, pyarrow and dask[distributed], `pip install ./python`
into it, and runs itself inside (`--inside`) for the checks:

- `python -m patchdict.dask run CONFIG --local N` for N = 1, 2 and 4 writes the same files
  as `patchdict run CONFIG`, byte for byte (timings normalised as `benches/digests.py`
  does), for `configs/demo.toml`, `configs/paper-scales.toml` and a demo cut into 9 tiles
  and 5 patch groups (so that groups really are spread over workers);
- the same with the groups run by a `concurrent.futures.ProcessPoolExecutor` instead of
  Dask (the hook is engine-agnostic);
- a worker SIGKILLed while it runs a patch group, and one in the middle of a training
  step: Dask reruns the task, same bytes;
- the client (with its local cluster) SIGKILLed during training, then rerun: same bytes;
- a task failing on bad input raises the task's own exception class with the library's
  message, which names the file;
- a worker that cannot read the work folder is refused before any work.
"""

import argparse
import concurrent.futures
import importlib.util
import json
import os
import shutil
import signal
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


def sh(cmd, cwd=None):
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r


def outside(a):
    work = os.path.abspath(a.work)
    venv = os.path.join(work, "venv")
    py = os.path.join(venv, "bin", "python")
    os.makedirs(work, exist_ok=True)
    if not (a.keep_venv and os.path.exists(py)):
        shutil.rmtree(venv, ignore_errors=True)
        sh([sys.executable, "-m", "venv", venv])
        pip = [py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        sh(pip + ["numpy", "pyarrow", "dask[distributed]"])
        t = time.monotonic()
        r = subprocess.run(pip + ["./python"], cwd=REPO)
        if r.returncode != 0:
            sys.exit(f"pip install ./python failed ({r.returncode})")
        print(f"pip install ./python: {time.monotonic() - t:.0f} s", flush=True)
    r = subprocess.run(
        [py, os.path.abspath(__file__), "--inside", "--patchdict", os.path.abspath(a.patchdict), "--work", work]
    )
    sys.exit(r.returncode)


def digests_module():
    spec = importlib.util.spec_from_file_location("digests", os.path.join(REPO, "benches", "digests.py"))
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


DIG = None


def tree(root):
    out = []
    DIG.walk(root, "", out)
    return sorted(out)


def same_tree(a, b, what):
    ta, tb = tree(a), tree(b)
    if not check([n for n, _ in ta] == [n for n, _ in tb], f"{what}: the same files ({len(ta)})"):
        print("  only in the reference:", sorted({n for n, _ in ta} - {n for n, _ in tb}))
        print("  only here:", sorted({n for n, _ in tb} - {n for n, _ in ta}))
        return False
    differ = [n for (n, x), (_, y) in zip(ta, tb) if x != y]
    for n in differ:
        print("  differs:", n)
    return check(not differ, f"{what}: every file byte-identical (timings normalised)")


def fresh(work, name):
    """A folder with `configs` linked in, so that every side records the same relative paths."""
    d = os.path.join(work, name)
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(d)
    os.symlink(os.path.join(REPO, "configs"), os.path.join(d, "configs"))
    return d


def split_config(work):
    """The demo cut into 9 tiles and about 5 patch groups."""
    text = open(os.path.join(REPO, "configs", "demo.toml")).read()
    text = text.replace('mode = "xy"', 'mode = "xy"\ntile_size = 50.0', 1)
    text = text.replace("seed = 0", "seed = 0\nshard_rows = 400", 1)
    path = os.path.join(work, "split.toml")
    with open(path, "w") as f:
        f.write(text)
    return path


def multi_config(demo_ref, work):
    """The demo's scan dealt into three LAS files, point by point (so every tile holds
    fragments of all three inputs), as one dataset: binning is one task per input."""
    import struct

    src = open(os.path.join(demo_ref, "out", "data", "terrain.las"), "rb").read()
    at = struct.unpack_from("<I", src, 96)[0]
    size = struct.unpack_from("<H", src, 105)[0]
    head, points = bytearray(src[:at]), src[at:]
    total = len(points) // size
    data = os.path.join(work, "multi-data")
    shutil.rmtree(data, ignore_errors=True)
    os.makedirs(data)
    for i in range(3):
        recs = b"".join(points[j * size:(j + 1) * size] for j in range(i, total, 3))
        n = len(recs) // size
        h = bytearray(head)
        struct.pack_into("<I", h, 107, n)  # legacy point count
        struct.pack_into("<5I", h, 111, n, 0, 0, 0, 0)  # legacy by return: all 1 of 1
        struct.pack_into("<Q", h, 247, n)  # LAS 1.4 point count
        struct.pack_into("<15Q", h, 255, n, *([0] * 14))
        with open(os.path.join(data, f"part{i}.las"), "wb") as f:
            f.write(bytes(h) + recs)
    text = open(os.path.join(REPO, "configs", "demo.toml")).read()
    start = text.index("generate = {")
    end = text.index("\n", start)
    text = text[:start] + f'inputs = ["{data}"]' + text[end:]
    text = text.replace('mode = "xy"', 'mode = "xy"\ntile_size = 50.0', 1)
    path = os.path.join(work, "multi.toml")
    with open(path, "w") as f:
        f.write(text)
    return path


def check_tile_kills(ref, config, work):
    """SIGKILL a worker in the middle of binning an input, and one with a tile half
    assembled (`PATCHDICT_TEST_KILL_ONCE`, which the workers inherit): Dask reruns the task,
    which resumes the input's part or rewrites the tile, same bytes."""
    for point in ("bin", "assemble"):
        d = fresh(work, f"multi-kill-{point}")
        shutil.copy(os.path.join(ref, config), os.path.join(d, config))
        marker = os.path.join(d, "killed-once")
        env = dict(os.environ, PATCHDICT_TEST_KILL_ONCE=f"{point}:{marker}")
        r = subprocess.run(
            [sys.executable, "-m", "patchdict.dask", "run", config, "--local", "2", "--work", "out"],
            cwd=d, capture_output=True, text=True, env=env,
        )
        if not check(r.returncode == 0, f"a worker SIGKILLed mid-{point}: the run exits 0"):
            print(r.stdout[-2000:], r.stderr[-4000:])
            continue
        check(os.path.exists(marker), f"a worker did SIGKILL itself mid-{point}")
        same_tree(os.path.join(ref, "out"), os.path.join(d, "out"), f"worker killed mid-{point} vs patchdict run")


def check_encode(exe, ref, work):
    """`python -m patchdict.dask encode` (one task per output shard) writes `patchdict
    encode`'s files, for 1, 2 and 4 workers and with a worker SIGKILLed mid-shard."""
    run = os.path.join(ref, "out", "demo")
    signals, model = os.path.join(run, "patches-terrain"), os.path.join(run, "model")
    want = os.path.join(work, "encode-cli")
    shutil.rmtree(want, ignore_errors=True)
    sh([exe, "--quiet", "encode", signals, "--model", model, "--out", want, "--shard-rows", "1000"])
    shards = sum(1 for f in os.listdir(want) if f.endswith(".parquet"))
    check(shards >= 3, f"encode: {shards} shards of 1000 rows")
    for n, point in ((1, None), (2, None), (4, None), (2, "encode")):
        d = os.path.join(work, f"encode-dask{n}" + (f"-kill" if point else ""))
        shutil.rmtree(d, ignore_errors=True)
        env = dict(os.environ)
        marker = d + ".killed-once"
        if point:
            if os.path.exists(marker):
                os.remove(marker)
            env["PATCHDICT_TEST_KILL_ONCE"] = f"{point}:{marker}"
        r = subprocess.run(
            [sys.executable, "-m", "patchdict.dask", "encode", signals, "--model", model, "--out", d,
             "--shard-rows", "1000", "--local", str(n)],
            capture_output=True, text=True, env=env,
        )
        what = f"encode --local {n}" + (" with a worker SIGKILLed mid-shard" if point else "")
        if not check(r.returncode == 0, f"{what}: exits 0"):
            print(r.stdout[-2000:], r.stderr[-4000:])
            continue
        if point:
            check(os.path.exists(marker), "a worker did SIGKILL itself mid-shard")
        same_tree(want, d, f"{what} vs patchdict encode")
    # A shard damaged after its footer was read: the worker's decoding fails the run with
    # its InputError (exit 2) naming the file, and no manifest is left.
    bad = os.path.join(work, "encode-bad-input")
    shutil.rmtree(bad, ignore_errors=True)
    os.makedirs(bad)
    shard = sorted(f for f in os.listdir(signals) if f.endswith(".parquet"))[0]
    b = bytearray(open(os.path.join(signals, shard), "rb").read())
    for i in range(len(b) // 4, len(b) // 2, 97):
        b[i] ^= 0x5A
    damaged = os.path.join(bad, shard)
    open(damaged, "wb").write(bytes(b))
    d = os.path.join(work, "encode-bad-out")
    shutil.rmtree(d, ignore_errors=True)
    r = subprocess.run(
        [sys.executable, "-m", "patchdict.dask", "encode", damaged, "--model", model, "--out", d,
         "--shard-rows", "1000", "--local", "2"],
        capture_output=True, text=True,
    )
    check(r.returncode == 2 and damaged in r.stderr,
          f"encode of a damaged file fails with the worker's error naming it (exit {r.returncode}): {r.stderr.strip()[-300:]}")
    check(not os.path.exists(os.path.join(d, "_manifest.json")), "and leaves no encode manifest")


def reference(exe, work, name, config):
    d = fresh(work, name)
    if os.path.isabs(config):
        shutil.copy(config, os.path.join(d, os.path.basename(config)))
        config = os.path.basename(config)
    sh([exe, "--quiet", "run", config, "--work", "out"], cwd=d)
    return d, config


def dask_cli(d, config, n):
    return subprocess.run(
        [sys.executable, "-m", "patchdict.dask", "run", config, "--local", str(n), "--work", "out"],
        cwd=d, capture_output=True, text=True,
    )


def check_workers(exe, work, label, config, counts):
    ref, rel = reference(exe, work, f"{label}-cli", config)
    for n in counts:
        d = fresh(work, f"{label}-dask{n}")
        if os.path.isabs(config):
            shutil.copy(config, os.path.join(d, rel))
        t = time.monotonic()
        r = dask_cli(d, rel, n)
        if not check(r.returncode == 0, f"{label}: python -m patchdict.dask run --local {n} exits 0 ({time.monotonic() - t:.1f} s)"):
            print(r.stdout[-2000:], r.stderr[-4000:])
            continue
        same_tree(os.path.join(ref, "out"), os.path.join(d, "out"), f"{label}: --local {n} vs patchdict run")
    return ref, rel


def check_scheduler(ref, config, work):
    """--scheduler ADDRESS: a cluster the runner did not start."""
    from distributed import LocalCluster

    d = fresh(work, "demo-scheduler")
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        r = subprocess.run(
            [sys.executable, "-m", "patchdict.dask", "run", config, "--scheduler", cluster.scheduler_address,
             "--work", "out"], cwd=d, capture_output=True, text=True)
    finally:
        cluster.close()
    if check(r.returncode == 0, "python -m patchdict.dask run --scheduler ADDRESS exits 0"):
        same_tree(os.path.join(ref, "out"), os.path.join(d, "out"), "demo: --scheduler vs patchdict run")
    else:
        print(r.stdout[-2000:], r.stderr[-4000:])


def groups_of(root):
    n = 0
    for dirpath, _, files in os.walk(root):
        n += sum(1 for f in files if f.startswith("part-") and "patches-" in dirpath)
    return n


def check_pool(patchdict, ref, config, work):
    """The hook with a process pool instead of Dask."""
    from patchdict import _native

    d = fresh(work, "split-pool")
    shutil.copy(os.path.join(ref, config), os.path.join(d, config))
    calls = []

    def hook(tiles, out, params, plan, groups):
        calls.append(len(groups))
        with concurrent.futures.ProcessPoolExecutor(2) as pool:
            futs = [pool.submit(_native.patches_group, tiles, out, params, plan, g, threads=1) for g in groups]
            return [f.result() for f in futs]

    cwd = os.getcwd()
    os.chdir(d)
    try:
        _native.run(config, work="out", patch_groups=hook)
    finally:
        os.chdir(cwd)
    check(calls and sum(calls) >= 2, f"process pool: the hook ran {sum(calls)} groups")
    same_tree(os.path.join(ref, "out"), os.path.join(d, "out"), "process pool vs patchdict run")


def check_kill(ref, config, work):
    """SIGKILL a worker while it runs a patch group; Dask reruns it elsewhere."""
    from distributed import Client, LocalCluster
    import patchdict.dask as pdask

    d = fresh(work, "split-kill")
    shutil.copy(os.path.join(ref, config), os.path.join(d, config))
    killed = []

    class Killing(pdask.PatchGroups):
        def __call__(self, tiles, out, params, plan, groups):
            client = self.client
            pids = client.run(os.getpid)

            def killer():
                # The first worker seen processing a group whose shard is not yet written.
                files = [g["file"] for g in json.loads(plan)["groups"]]
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and not killed:
                    for w, keys in client.processing().items():
                        for k in keys:
                            # Keys are patches-<id>-<shard file> (PatchGroups).
                            f = str(k).split("-", 2)[-1]
                            if f in files and not os.path.exists(os.path.join(out, f)) and w in pids:
                                os.kill(pids[w], signal.SIGKILL)
                                killed.append((w, f))
                                return
                    time.sleep(0.005)

            t = threading.Thread(target=killer)
            t.start()
            try:
                return super().__call__(tiles, out, params, plan, groups)
            finally:
                t.join()

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    cwd = os.getcwd()
    try:
        with Client(cluster) as client:
            os.chdir(d)
            pdask.check_storage(client, "out")
            from patchdict import _native
            _native.run(config, work="out", patch_groups=Killing(client))
    finally:
        os.chdir(cwd)
        cluster.close()
    check(bool(killed), f"a worker was SIGKILLed mid-group ({killed[:1]})")
    same_tree(os.path.join(ref, "out"), os.path.join(d, "out"), "worker killed mid-group vs patchdict run")


def killing_part(marker, dictionary, signals, sparsity):
    """A training step's part whose first run SIGKILLs its own worker process mid-task."""
    import patchdict.dask as pdask

    if not os.path.exists(marker):
        open(marker, "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    return pdask._train_part(dictionary, signals, sparsity)


def check_kill_training(ref, config, work):
    """SIGKILL a worker in the middle of a training step; Dask reruns the part."""
    from distributed import Client, LocalCluster
    import patchdict.dask as pdask
    from patchdict import _native

    d = fresh(work, "split-kill-train")
    shutil.copy(os.path.join(ref, config), os.path.join(d, config))
    marker = os.path.join(d, "killed-once")

    class Killing(pdask.TrainSteps):
        def __call__(self, dictionary, signals, sparsity):
            if self.steps != 5:
                return super().__call__(dictionary, signals, sparsity)
            self.steps += 1
            fut = self.client.submit(killing_part, marker, dictionary, signals, sparsity, pure=False)
            return [fut.result()]

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    cwd = os.getcwd()
    try:
        with Client(cluster) as client:
            os.chdir(d)
            _native.run(config, work="out", patch_groups=pdask.PatchGroups(client), train_steps=Killing(client))
    finally:
        os.chdir(cwd)
        cluster.close()
    check(os.path.exists(marker), "a worker SIGKILLed itself in the middle of training step 6")
    same_tree(os.path.join(ref, "out"), os.path.join(d, "out"), "worker killed mid-step vs patchdict run")


def check_kill_client(ref, config, work):
    """SIGKILL the client (and its local cluster) during training, then rerun."""
    d = fresh(work, "split-kill-client")
    shutil.copy(os.path.join(ref, config), os.path.join(d, config))
    cmd = [sys.executable, "-m", "patchdict.dask", "run", config, "--local", "2", "--work", "out"]
    p = subprocess.Popen(cmd, cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    model = os.path.join(d, "out", "demo", "model")
    ckpts = os.path.join(model, "checkpoints")

    def checkpointed():
        try:
            return any(f.startswith("ckpt-") and f.endswith(".bin") for f in os.listdir(ckpts))
        except OSError:
            return False

    # Killed once training has written its first checkpoint.
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None and not checkpointed():
        time.sleep(0.005)
    during = p.poll() is None and not os.path.exists(os.path.join(model, "dictionary.npy"))
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    check(during, "the client was SIGKILLed during training (no dictionary yet)")
    r = dask_cli(d, config, 2)
    if check(r.returncode == 0, "the rerun after the client's death exits 0"):
        # train.json records the step a resumed run continued from (`resumed_from`), as a
        # resumed `patchdict run` does: history, like the timings, so left out here.
        DIG.VOLATILE_KEYS.add("resumed_from")
        try:
            same_tree(os.path.join(ref, "out"), os.path.join(d, "out"),
                      "client killed in training, rerun, vs patchdict run (resumed_from aside)")
        finally:
            DIG.VOLATILE_KEYS.discard("resumed_from")
        t = json.load(open(os.path.join(d, "out", "demo", "model", "train.json")))
        check(t["summary"].get("resumed_from") is not None,
              f"the rerun resumed training from a checkpoint (step {t['summary'].get('resumed_from')})")
    else:
        print(r.stdout[-2000:], r.stderr[-4000:])


def check_errors(ref, work):
    """A failing task raises its own exception; a worker blind to the folder is refused."""
    from distributed import Client, LocalCluster
    import patchdict
    import patchdict.dask as pdask

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        with Client(cluster) as client:
            missing = os.path.join(work, "no-such-tiles")
            fut = client.submit(pdask._patch_group, missing, os.path.join(work, "x"), "{}", "{}", 0, pure=False)
            try:
                fut.result()
                check(False, "a task on a bad input raises")
            except patchdict.PatchdictError as e:
                check(isinstance(e, (patchdict.UsageError, patchdict.InputError)) and "params" in str(e),
                      f"a task on bad input raises {type(e).__name__} with the library's message: {e}")
            # A tiles folder without its manifest: the worker's InputError, naming it.
            os.makedirs(missing, exist_ok=True)
            sub = os.path.join(ref, "out", "demo")
            params = json.load(open(os.path.join(sub, "patches-terrain", "_manifest.json")))["params"]
            fut = client.submit(pdask._patch_group, missing, os.path.join(work, "x"), json.dumps(params),
                                json.dumps({"core_points": 1, "groups": [], "tiles_manifest": ""}), 0, pure=False)
            try:
                fut.result()
                check(False, "a task on a folder without tiles raises")
            except patchdict.InputError as e:
                check(missing in str(e), f"InputError names the folder: {e}")
            # A tile damaged between tiling and patches: the run raises the worker's
            # exception, naming the tile, and leaves no complete patch manifest.
            d = fresh(work, "split-bad")
            shutil.copy(os.path.join(ref, "split.toml"), os.path.join(d, "split.toml"))
            damaged = []

            class Damaging(pdask.PatchGroups):
                def __call__(self, tiles, out, params, plan, groups):
                    tdir = os.path.join(tiles, "tiles")
                    name = sorted(os.listdir(tdir))[len(os.listdir(tdir)) // 2]
                    path = os.path.join(tdir, name)
                    b = bytearray(open(path, "rb").read())
                    b[len(b) // 2] ^= 0xFF
                    open(path, "wb").write(bytes(b))
                    damaged.append(path)
                    return super().__call__(tiles, out, params, plan, groups)

            from patchdict import _native
            cwd = os.getcwd()
            os.chdir(d)
            try:
                _native.run("split.toml", work="out", patch_groups=Damaging(client))
                check(False, "a run with a damaged tile fails")
            except patchdict.PatchdictError as e:
                named = bool(damaged) and os.path.basename(damaged[0]) in str(e)
                check(named, f"the run raises the worker's {type(e).__name__}, naming the tile: {e}")
            finally:
                os.chdir(cwd)
            pm = os.path.join(d, "out", "demo", "patches-terrain", "_manifest.json")
            check(not os.path.exists(pm), "and leaves no patch manifest behind")
            # The storage check, as a worker that cannot see the token sees it.
            why = pdask._can_see(os.path.join(work, "not-there"), "t")
            check(why is not None and "cannot read" in why, f"storage check reports a blind worker: {why}")
    finally:
        cluster.close()


def inside(a):
    global DIG
    DIG = digests_module()
    exe, work = a.patchdict, a.work
    check("dask" not in sys.modules, "patchdict.dask is not imported by the checks' set-up")
    import patchdict  # noqa: F401
    check("dask" not in sys.modules and "distributed" not in sys.modules, "import patchdict imports no Dask")
    demo, _ = check_workers(exe, work, "demo", "configs/demo.toml", [1, 2, 4])
    check_scheduler(demo, "configs/demo.toml", work)
    check_workers(exe, work, "scales", "configs/paper-scales.toml", [1, 2, 4])
    ref, rel = check_workers(exe, work, "split", split_config(work), [1, 2, 4])
    g = groups_of(os.path.join(ref, "out"))
    check(g >= 4, f"the split demo has {g} patch groups (several per worker)")
    mref, mrel = check_workers(exe, work, "multi", multi_config(demo, work), [1, 2, 4])
    check_tile_kills(mref, mrel, work)
    check_encode(exe, demo, work)
    check_pool(patchdict, ref, rel, work)
    check_kill(ref, rel, work)
    check_kill_training(ref, rel, work)
    check_kill_client(ref, rel, work)
    check_errors(ref, work)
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
