#!/usr/bin/env python3
"""Digests of every output patchdict writes, for byte-identity checks across refactors.

Runs three workloads with one binary and prints one line per output file,
`sha256  workload/relative/path`, sorted:

- `demo`: `patchdict run` (the built-in demo config);
- `scales`: `patchdict run configs/paper-scales.toml`;
- `autzen`: `tile → patches → train → encode → report` on `autzen_trim.laz`, the stages
  of the README's tour at R = 5 (the tour itself now uses R = 10; this workload keeps
  R = 5, where many patches fall under `--min-points`, so that path is pinned too).

What is not an output, or varies from run to run by design, is normalised before hashing
(the same things the kill harness in `tests/crash.rs` leaves out):
- timings: `seconds`-like members of JSON files, the `signals_per_s` column of
  `metrics.csv`, and lines of `report.md` that quote seconds;
- modification times of inputs recorded in tile manifests (generated data gets a new mtime
  each run), and the hashes that cover them (the seal, and the patch manifest's record of
  the tile manifest's hash);
- where the inputs are: tile manifests record them by resolved path, reduced to the file
  name here;
- locks and the tiler's resume journal.

Everything else, every tile, shard, checkpoint, dictionary and PNG, is hashed as bytes.

    python3 benches/digests.py --patchdict target/debug/patchdict --work target/digests > now.txt
    diff benches/digests.expected now.txt

`tests/digests.rs` runs this against the committed `benches/digests.expected`.
"""

import argparse
import csv
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys

TIMING_KEYS = {
    "seconds", "signals_per_sec", "signals_per_s", "coding_signals_per_sec",
    "patches_per_sec", "points_per_sec", "elapsed", "timing",
}
VOLATILE_KEYS = {"mtime", "mtime_ns", "modified", "xxh64", "tiles_manifest"}


def scrub(v):
    if isinstance(v, dict):
        return {
            # Tile manifests record inputs by resolved path: keep only the file name.
            # So do patch manifests their tiles folder.
            k: os.path.basename(x) if k in ("path", "tiles_dir") and isinstance(x, str) else scrub(x)
            for k, x in v.items()
            if k not in TIMING_KEYS | VOLATILE_KEYS
        }
    if isinstance(v, list):
        return [scrub(x) for x in v]
    return v


def digest(path):
    name = os.path.basename(path)
    data = open(path, "rb").read()
    if name.endswith(".json"):
        data = json.dumps(scrub(json.loads(data)), sort_keys=True).encode()
    elif name == "metrics.csv":
        rows = list(csv.reader(io.StringIO(data.decode())))
        keep = [i for i, h in enumerate(rows[0]) if h != "signals_per_s"]
        data = "\n".join(",".join(r[i] for i in keep) for r in rows).encode()
    elif name == "report.md":
        data = "\n".join(
            l for l in data.decode().splitlines() if not re.search(r"\d\s*s\b|seconds|/s\b", l)
        ).encode()
    return hashlib.sha256(data).hexdigest()


def walk(root, label, out):
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != ".work")
        for f in sorted(filenames):
            if f == ".lock" or ".partial" in f:
                continue
            p = os.path.join(dirpath, f)
            out.append((f"{label}/{os.path.relpath(p, root)}", digest(p)))


def sh(cmd, cwd):
    r = subprocess.run(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--patchdict", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--data", default=os.environ.get("PATCHDICT_REAL_DATA", "../shared/data/real"))
    ap.add_argument("--repo", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    a = ap.parse_args()
    exe = os.path.abspath(a.patchdict)
    work = os.path.abspath(a.work)
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    q = ["--quiet"]

    # Every command runs inside the work folder with paths relative to it, through links:
    # manifests, checkpoints and dictionaries record their inputs' paths as given, so the
    # digests do not depend on where the repository or the data is.
    os.symlink(os.path.abspath(a.data), f"{work}/real")
    os.symlink(os.path.join(a.repo, "configs"), f"{work}/configs")
    sh([exe, *q, "run", "--work", "demo"], work)
    sh([exe, *q, "run", "configs/paper-scales.toml", "--work", "scales"], work)
    laz = "real/autzen_trim.laz"
    for cmd in (
        ["tile", laz, "--out", "autzen/tiles", "--halo", "33.2"],
        ["patches", "autzen/tiles", "--out", "autzen/patches", "--radius", "5"],
        ["train", "autzen/patches", "--out", "autzen/model", "--atoms", "64", "--sparsity", "4"],
        ["encode", "autzen/patches", "--model", "autzen/model", "--out", "autzen/codes"],
        ["report", "autzen/model"],
    ):
        sh([exe, *q, *cmd], work)

    out = []
    for label in ("demo", "scales", "autzen"):
        walk(f"{work}/{label}", label, out)
    for rel, d in sorted(out):
        print(f"{d}  {rel}")


if __name__ == "__main__":
    main()
