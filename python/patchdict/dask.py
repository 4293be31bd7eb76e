"""Run a ``patchdict run`` config on a Dask cluster, writing the same bytes.

    python -m patchdict.dask run CONFIG.toml --local 2
    python -m patchdict.dask run CONFIG.toml --scheduler tcp://host:8786 --work /shared/work
    python -m patchdict.dask encode SIGNALS/ --model MODEL --out CODES --local 2

The chain is the library's own (:func:`patchdict.run`, with its manifests, resume and
checks); this module only hands out its units of work:

- tile: pass 1 (the headers) on the client; each input binned by a task into a part
  folder of its own, then each tile assembled by a task from the parts, in input order;
- patches: each fixed group of tiles (one shard) a task, anywhere, in any order, the
  results added up by the client in group order;
- train: each online step's mini-batch coded in parts on the workers, which return their
  sub-batches' statistics, added by the client in sub-batch order before it updates D and
  writes the checkpoints;
- report: on the client.

So the folders equal ``patchdict run``'s byte for byte for any number of workers.
``python -m patchdict.dask encode`` codes Parquet signals one output shard per task, with
``patchdict encode``'s bytes.

Storage: the work folder must be a POSIX folder every worker sees at the same path (NFS,
Lustre, GPFS; on one machine, any folder). This is checked before any work: each worker
must read a token the client writes there. Object stores are not supported.

Faults: a task writes its shard through a temporary file and a rename, and a group run
twice writes the same bytes, so a worker killed mid-task is simply rerun by Dask. A client
killed mid-run resumes on rerun from the stage manifests and training checkpoints. A task
that fails on bad input fails the run with the task's own exception (e.g.
:class:`patchdict.InputError`, whose message names the file).

Importing :mod:`patchdict` never imports Dask; this module does, and needs
``pip install 'dask[distributed]'``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import uuid

from . import _native


def _tile_bin(out: str, plan: str, index: int) -> str:
    """One input's binning, on a worker."""
    return _native.tile_bin(out, plan, index, threads=_worker_threads())


def _tile_assemble(out: str, plan: str, tile: str) -> str:
    """One tile's assembly, on a worker."""
    return _native.tile_assemble(out, plan, tile)


def _encode_shard(out: str, plan: str, shard: int) -> str:
    """One output shard of `encode`, on a worker."""
    return _native.encode_shard(out, plan, shard, threads=_worker_threads())


def _map(client, fn, items, key, *args):
    """`fn(*args, item)` as one task per item (keys `key-<item>`), gathered in order."""
    futures = [client.submit(fn, *args, x, key=f"{key}-{x}", pure=False) for x in items]
    return _gather(client, futures)


def _gather(client, futures):
    """The futures' results in order; the first failure raises the task's own exception,
    and the tasks still queued are cancelled."""
    try:
        return client.gather(futures)
    except BaseException:
        client.cancel(futures)
        raise


def _patch_group(tiles: str, out: str, params: str, plan: str, group: int) -> str:
    """One patch group, on a worker (one thread: see `_worker_threads`)."""
    return _native.patches_group(tiles, out, params, plan, group, threads=_worker_threads())


def _worker_threads():
    # One thread per task: a worker with T threads runs T tasks at once, so the cluster's
    # parallelism is its thread count and nothing is oversubscribed (T tasks of T threads
    # each would be T² threads, and T times the memory of one). No output depends on it.
    return 1


def _cluster_threads(client) -> int:
    """Tasks the cluster runs at once: the sum of its workers' threads."""
    workers = client.scheduler_info().get("workers", {})
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


def _train_part(dictionary, signals, sparsity):
    """One part of a training step's mini-batch, on a worker."""
    import numpy as np

    # Dask's deserialisation hands over arrays that may not be aligned (a view at an odd
    # offset of the message's buffer), which the native side cannot borrow as a slice.
    d = np.require(dictionary, np.float32, ["C_CONTIGUOUS", "ALIGNED"])
    x = np.require(signals, np.float32, ["C_CONTIGUOUS", "ALIGNED"])
    return _native.train_code(d, x, sparsity, threads=_worker_threads())


def _can_see(path: str, token: str) -> str | None:
    """None when `path` holds `token` as this worker sees it, else what went wrong."""
    try:
        with open(path, encoding="utf-8") as f:
            got = f.read()
    except OSError as e:
        return f"cannot read {path}: {e.strerror or e}"
    return None if got == token else f"{path} holds another token"


def check_storage(client, work: str) -> None:
    """Refuses a cluster on which some worker cannot see the work folder `work`."""
    os.makedirs(work, exist_ok=True)
    token = uuid.uuid4().hex
    path = os.path.join(os.path.abspath(work), f".dask-storage-check-{token}")
    with open(path, "w", encoding="utf-8") as f:
        f.write(token)
    try:
        seen = client.run(_can_see, path, token)
    finally:
        os.remove(path)
    if not seen:
        raise RuntimeError("the Dask cluster has no workers")
    bad = {w: why for w, why in seen.items() if why is not None}
    if bad:
        lines = "\n".join(f"  {w}: {why}" for w, why in sorted(bad.items()))
        raise RuntimeError(
            f"{len(bad)} of {len(seen)} Dask workers cannot see the work folder "
            f"{os.path.abspath(work)}, which must be a POSIX folder shared by every "
            f"worker at the same path (NFS, Lustre, GPFS):\n{lines}"
        )


class TileUnits:
    """The ``tile_units`` hook of :func:`patchdict.run`: one Dask task per input to bin,
    then one per tile to assemble. Pass 1 (the headers) and the manifest stay on the
    client."""

    def __init__(self, client):
        self.client = client

    def bin(self, out, plan, inputs):
        # Keys fresh per call: a config tiles one dataset after another.
        key = f"tile-bin-{uuid.uuid4().hex[:8]}"
        return _map(self.client, _tile_bin, inputs, key, os.path.abspath(out), plan)

    def assemble(self, out, plan, tiles):
        out = os.path.abspath(out)
        # A task has its own copy of the plan (it names every input): scattered once.
        [plan_f] = self.client.scatter([plan], broadcast=True)
        run = uuid.uuid4().hex[:8]
        futures = [
            self.client.submit(
                _tile_assemble, out, plan_f, t, key=f"tile-assemble-{run}-{n}", pure=False
            )
            for n, t in enumerate(tiles)
        ]
        return _gather(self.client, futures)


class PatchGroups:
    """The ``patch_groups`` hook of :func:`patchdict.run`: one Dask task per group."""

    def __init__(self, client):
        self.client = client

    def __call__(self, tiles, out, params, plan, groups):
        # Absolute paths: workers may start in other folders.
        tiles, out = os.path.abspath(tiles), os.path.abspath(out)
        files = [g["file"] for g in json.loads(plan)["groups"]]
        futures = [
            self.client.submit(
                _patch_group,
                tiles,
                out,
                params,
                plan,
                g,
                key=f"patches-{uuid.uuid4().hex[:8]}-{files[g]}",
                pure=False,
            )
            for g in groups
        ]
        # In group order (a shard already renamed into place when a run fails is not
        # listed by any manifest, so a rerun removes it).
        return _gather(self.client, futures)


class TrainSteps:
    """The ``train_steps`` hook of :func:`patchdict.run`: each online training step's
    mini-batch cut into one part per worker thread, at sub-batch boundaries, coded as Dask
    tasks.
    What travels per step: D (K·n float32) and the part's signals to each worker, and back
    the part's codes and one ΔA, ΔB (K² + K·n float64) per sub-batch."""

    def __init__(self, client):
        self.client = client
        self.steps = 0

    def __call__(self, dictionary, signals, sparsity):
        sub = _native.TRAIN_SUB_BATCH
        subs = -(-len(signals) // sub)
        per = -(-subs // _cluster_threads(self.client)) * sub
        futures = [
            self.client.submit(
                _train_part,
                dictionary,
                signals[lo : lo + per],
                sparsity,
                key=f"train-{self.steps}-{uuid.uuid4().hex[:8]}-{lo // sub}",
                pure=False,
            )
            for lo in range(0, len(signals), per)
        ]
        self.steps += 1
        return _gather(self.client, futures)


class EncodeShards:
    """The ``shards`` hook of :func:`patchdict.encode`: one Dask task per output shard
    (a fixed range of rows: shard j holds rows j·shard_rows onwards)."""

    def __init__(self, client):
        self.client = client

    def __call__(self, out, plan, shards):
        key = f"encode-{uuid.uuid4().hex[:8]}"
        return _map(self.client, _encode_shard, shards, key, os.path.abspath(out), plan)


def encode(inputs, model, out, *, client, **params):
    """:func:`patchdict.encode` on the cluster of `client`: the same files, timings aside."""
    check_storage(client, os.fspath(out))
    return _native.encode(inputs, model, out, shards=EncodeShards(client), **params)


def run(config, *, client, work=None, from_stage="tile", force=False):
    """:func:`patchdict.run` on the cluster of `client` (a ``distributed.Client``)."""
    check_storage(client, os.fspath(_native._work_folder(config, work)))
    return _native.run(
        config,
        work=work,
        from_stage=from_stage,
        force=force,
        tile_units=TileUnits(client),
        patch_groups=PatchGroups(client),
        train_steps=TrainSteps(client),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m patchdict.dask",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="The outputs equal `patchdict run CONFIG` byte for byte, for any number of workers.",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a `patchdict run` config on a Dask cluster")
    r.add_argument("config", nargs="?", help="the TOML config (default: the built-in demo)")
    where = r.add_mutually_exclusive_group(required=True)
    where.add_argument("--scheduler", metavar="ADDRESS", help="a running scheduler, e.g. tcp://host:8786")
    where.add_argument("--local", metavar="N", type=int, help="start a LocalCluster of N worker processes")
    r.add_argument("--threads-per-worker", type=int, default=1, metavar="T", help="with --local: threads of each worker (default 1)")
    r.add_argument("--work", help="the work folder (default: the config's, else patchdict-work); shared by every worker")
    r.add_argument("--from", dest="from_stage", default="tile", choices=["tile", "patches", "train", "report"], help="skip the stages before this one")
    r.add_argument("--force", action="store_true", help="discard each run's earlier outputs first")
    r.add_argument("--json", action="store_true", help="print the summary as JSON")
    e = sub.add_parser("encode", help="sparse-code Parquet signals with a trained dictionary, one task per output shard")
    e.add_argument("inputs", nargs="+", help="Parquet files or folders of signals")
    e.add_argument("--model", required=True, help="the model folder (dictionary.npy, train.json)")
    e.add_argument("--out", required=True, help="the output folder; shared by every worker")
    where = e.add_mutually_exclusive_group(required=True)
    where.add_argument("--scheduler", metavar="ADDRESS", help="a running scheduler, e.g. tcp://host:8786")
    where.add_argument("--local", metavar="N", type=int, help="start a LocalCluster of N worker processes")
    e.add_argument("--threads-per-worker", type=int, default=1, metavar="T", help="with --local: threads of each worker (default 1)")
    e.add_argument("--sparsity", type=int, help="the most atoms per code (default: the training sparsity)")
    e.add_argument("--column", help="the signal column (default: the training column)")
    e.add_argument("--shard-rows", type=int, help="rows per output shard, hence per task (default 4000000)")
    e.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = ap.parse_args(argv)

    try:
        from distributed import Client, LocalCluster
    except ImportError:
        print("error: patchdict.dask needs Dask: pip install 'dask[distributed]'", file=sys.stderr)
        return 2
    from .errors import PatchdictError

    cluster = None
    try:
        if a.local is not None:
            if a.local < 1:
                print("error: --local needs at least 1 worker", file=sys.stderr)
                return 2
            cluster = LocalCluster(
                n_workers=a.local,
                threads_per_worker=a.threads_per_worker,
                processes=True,
                dashboard_address=None,
            )
            client = Client(cluster)
        else:
            client = Client(a.scheduler)
        with client:
            if a.command == "encode":
                params = {k: v for k, v in (("sparsity", a.sparsity), ("column", a.column),
                                            ("shard_rows", a.shard_rows)) if v is not None}
                summary = encode(a.inputs, a.model, a.out, client=client, **params)
            else:
                summary = run(a.config, client=client, work=a.work, from_stage=a.from_stage, force=a.force)
    except PatchdictError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2 if e.input_error or isinstance(e, (ValueError,)) else 1
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        if cluster is not None:
            cluster.close()
    if a.json:
        print(json.dumps(summary, indent=2))
    elif a.command == "encode":
        print(f"encode: {summary['rows']} rows in {len(summary['shards'])} shards, "
              f"RMSE {summary['rmse']:.5f} ({summary['seconds']:.1f} s)")
    else:
        for s in summary["stages"]:
            where = f" {s['dataset']}" if s.get("dataset") else ""
            print(f"{s['run']}: {s['stage']}{where}: {s['detail']} ({s['seconds']:.1f} s)")
        print(f"work folder: {summary['work']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
