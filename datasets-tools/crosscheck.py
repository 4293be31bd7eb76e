#!/usr/bin/env python3
"""Cross-check `patchdict convert` against independent readers.

For every .las/.laz/.ply file in --data, runs

    patchdict convert FILE --out WORK/FILE_NAME.parquet

and compares every point of the Parquet output with what laspy (LAS/LAZ) or plyfile (PLY)
reads from the same file:

* x, y, z (float64): LAS within 1e-9 relative (scaled integers, both sides compute
  X * scale + offset); PLY exact (float32 widened to float64 is exact).
* nx, ny, nz (float32), when the file stores normals: exact after rounding to float32.
  For meshes without normals patchdict computes them from the faces; those are checked for
  unit length and compared, for information only, with area-weighted face normals.
* intensity (uint16), classification (uint8; LAS formats 0-5 keep the low 5 bits, as laspy
  does), red, green, blue (uint16; PLY uchar colours are widened as written): exact.

Columns must have the contract's types, and a column that the source lacks must not appear.
Files named in MALFORMED must make patchdict exit with code 2; they are not compared.

Prints one line per file (`ok  NAME  N points`, `skip NAME reason`, `FAIL NAME reason`)
and a final `P passed, F failed, S skipped`. Exits 1 if anything failed or DIR has no files.

Usage:
    python datasets-tools/crosscheck.py --patchdict target/release/patchdict \\
        --data /work/shared/data/real [--work /tmp/crosscheck]

Needs numpy, laspy[lazrs], plyfile, pyarrow.
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pyarrow.parquet as pq

SUFFIXES = {".las", ".laz", ".ply"}

# Broken on purpose (see the data set's README.md): patchdict must reject them with exit 2.
# laspy, for one, silently reads the 1,064 points present in the truncated file.
MALFORMED = {
    "1.2-with-color-clipped.las": "truncated: header says 1065 points, 1064 present",
    "broken_compressor.laz": "invalid LAZ compressor id and cut off at 1000 bytes",
}

# The types `patchdict convert` promises for each column.
COLUMN_TYPES = {
    "x": np.float64,
    "y": np.float64,
    "z": np.float64,
    "nx": np.float32,
    "ny": np.float32,
    "nz": np.float32,
    "intensity": np.uint16,
    "classification": np.uint8,
    "red": np.uint16,
    "green": np.uint16,
    "blue": np.uint16,
}

CONVERT_TIMEOUT_S = 600
LAS_RTOL = 1e-9
# Normals computed from faces, stored as float32, must have |n| within this of 1.
UNIT_TOL = 1e-5


class Skip(Exception):
    """The file cannot be compared; the message says why."""


class Fail(Exception):
    """patchdict disagrees with the reference; the message says where."""


@dataclass
class Reference:
    """What the independent reader found, per point, after dropping non-finite xyz."""

    columns: dict[str, np.ndarray]
    # Face corner lists of a mesh without stored normals (patchdict computes its normals).
    faces: list[np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)
    dropped: int = 0


def read_las(path: Path) -> Reference:
    las = laspy.read(str(path))
    names = set(las.point_format.dimension_names)
    cols = {
        "x": np.asarray(las.x, dtype=np.float64),
        "y": np.asarray(las.y, dtype=np.float64),
        "z": np.asarray(las.z, dtype=np.float64),
        "intensity": np.asarray(las.intensity),
        # laspy: the full byte for formats 6-10, the low 5 bits for formats 0-5.
        "classification": np.asarray(las.classification),
    }
    if {"red", "green", "blue"} <= names:
        for c in ("red", "green", "blue"):
            cols[c] = np.asarray(las[c])
    return Reference(cols)


def read_ply_data(path: Path, notes: list[str]) -> plyfile.PlyData:
    """Reads with plyfile; a `bool` property (not a PLY type) is read as `uchar` instead."""
    data = path.read_bytes()
    end = data.find(b"end_header")
    header = data[: end if end >= 0 else 0]
    if b"property bool " in header:
        notes.append("plyfile rejects `bool`: compared with it read as uchar")
        patched = header.replace(b"property bool ", b"property uchar ")
        return plyfile.PlyData.read(io.BytesIO(patched + data[len(header) :]))
    return plyfile.PlyData.read(str(path))


def read_ply(path: Path) -> Reference:
    notes: list[str] = []
    ply = read_ply_data(path, notes)
    vertex = ply["vertex"].data
    names = set(vertex.dtype.names)
    cols = {c: np.asarray(vertex[c]).astype(np.float64) for c in ("x", "y", "z")}
    if {"nx", "ny", "nz"} <= names:
        for c in ("nx", "ny", "nz"):
            cols[c] = np.asarray(vertex[c])
    for prefix in ("", "diffuse_"):
        rgb = [prefix + c for c in ("red", "green", "blue")]
        if set(rgb) <= names:
            for c, n in zip(("red", "green", "blue"), rgb):
                cols[c] = np.asarray(vertex[n])
            break
    faces = None
    elements = {e.name: e for e in ply.elements}
    if "face" in elements and elements["face"].count > 0 and "nx" not in cols:
        face = elements["face"].data
        key = "vertex_indices" if "vertex_indices" in face.dtype.names else "vertex_index"
        faces = [np.asarray(f, dtype=np.int64) for f in face[key]]
    return Reference(cols, faces=faces, notes=notes)


def drop_non_finite(ref: Reference) -> None:
    """patchdict drops points with NaN or infinite coordinates; do the same."""
    keep = np.isfinite(ref.columns["x"]) & np.isfinite(ref.columns["y"])
    keep &= np.isfinite(ref.columns["z"])
    ref.dropped = int((~keep).sum())
    if ref.dropped:
        ref.columns = {k: v[keep] for k, v in ref.columns.items()}
        if ref.faces is not None:
            ref.notes.append("face normals not compared: points were dropped")
            ref.faces = None


def first_mismatch(name: str, got: np.ndarray, want: np.ndarray, equal: np.ndarray) -> str:
    bad = np.flatnonzero(~equal)
    i = int(bad[0])
    return f"{name}: {len(bad)} points differ, first at {i}: patchdict {got[i].item()!r}, reference {want[i].item()!r}"


def compare_exact(name: str, got: np.ndarray, want: np.ndarray, dtype) -> None:
    if np.issubdtype(want.dtype, np.integer):
        info = np.iinfo(dtype)
        if want.size and (want.min() < info.min or want.max() > info.max):
            raise Skip(f"{name}: reference values outside {np.dtype(dtype).name}")
    elif not np.issubdtype(want.dtype, np.floating):
        raise Skip(f"{name}: reference type {want.dtype} not comparable")
    want = want.astype(dtype)
    equal = got == want
    if not equal.all():
        raise Fail(first_mismatch(name, got, want, equal))


def compare_xyz(got: dict[str, np.ndarray], ref: Reference, is_las: bool) -> str:
    worst = 0.0
    for c in ("x", "y", "z"):
        g, w = got[c], ref.columns[c]
        if is_las:
            equal = np.isclose(g, w, rtol=LAS_RTOL, atol=0.0)
            if not equal.all():
                raise Fail(first_mismatch(c, g, w, equal))
            nz = w != 0
            if nz.any():
                worst = max(worst, float(np.max(np.abs(g[nz] - w[nz]) / np.abs(w[nz]))))
        else:
            equal = g == w
            if not equal.all():
                raise Fail(first_mismatch(c, g, w, equal))
    return "xyz exact" if worst == 0.0 else f"xyz within {worst:.1e} relative"


def area_weighted_normals(xyz: np.ndarray, faces: list[np.ndarray]) -> np.ndarray:
    """Sum over faces of the face's area vector (fan triangulation), per vertex."""
    acc = np.zeros_like(xyz)
    by_len: dict[int, list[np.ndarray]] = {}
    for f in faces:
        if len(f) >= 3:
            by_len.setdefault(len(f), []).append(f)
    for n, group in by_len.items():
        idx = np.stack(group)
        area = np.zeros((len(idx), 3))
        for k in range(1, n - 1):
            a, b, c = xyz[idx[:, 0]], xyz[idx[:, k]], xyz[idx[:, k + 1]]
            area += np.cross(b - a, c - a)
        for k in range(n):
            np.add.at(acc, idx[:, k], area)
    return acc


def check_face_normals(got: dict[str, np.ndarray], ref: Reference) -> str:
    """Normals patchdict computed from faces: unit length where a vertex has a defined normal."""
    n = np.stack([got[c] for c in ("nx", "ny", "nz")], axis=1).astype(np.float64)
    xyz = np.stack([ref.columns[c] for c in ("x", "y", "z")], axis=1)
    valid = all(int(f.min(initial=0)) >= 0 and int(f.max(initial=0)) < len(xyz) for f in ref.faces)
    if not valid:
        raise Skip("face indices out of range for the reference")
    mine = area_weighted_normals(xyz, ref.faces)
    length = np.linalg.norm(mine, axis=1)
    defined = length > 1e-12 * max(1.0, float(np.abs(xyz).max(initial=0.0))) ** 2
    norms = np.linalg.norm(n, axis=1)
    bad = defined & ~(np.abs(norms - 1.0) <= UNIT_TOL)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise Fail(f"normals: {int(bad.sum())} not unit length, first at {i}: {n[i]!r}")
    cos = np.einsum("ij,ij->i", n[defined], mine[defined] / length[defined, None])
    within = float(np.mean(cos > np.cos(np.radians(1.0)))) if defined.any() else 1.0
    text = f"face normals unit, {100 * within:.1f}% within 1 deg of area-weighted"
    if not defined.all():
        rest = n[~defined]
        zero = int(np.all(rest == 0.0, axis=1).sum())
        text += f", {len(rest)} vertices in no face not checked ({zero} with zero normal)"
    return text


def compare(table, ref: Reference, is_las: bool) -> list[str]:
    """Raises Fail on any disagreement; returns notes for the ok line."""
    n_ref = len(ref.columns["x"])
    if table.num_rows != n_ref:
        raise Fail(f"{table.num_rows} points, reference reads {n_ref}")
    for name in table.column_names:
        if name not in COLUMN_TYPES:
            raise Fail(f"unexpected column {name!r}")
    for name, dtype in COLUMN_TYPES.items():
        if name in table.column_names and table.schema.field(name).type.to_pandas_dtype() != dtype:
            raise Fail(f"column {name} is {table.schema.field(name).type}, expected {np.dtype(dtype).name}")
    missing_xyz = [c for c in ("x", "y", "z") if c not in table.column_names]
    if missing_xyz:
        raise Fail(f"missing columns {missing_xyz}")
    got = {name: table.column(name).to_numpy() for name in table.column_names}
    notes = [compare_xyz(got, ref, is_las)]

    has_normals = all(c in got for c in ("nx", "ny", "nz"))
    if any(c in got for c in ("nx", "ny", "nz")) and not has_normals:
        raise Fail("only some of nx, ny, nz present")
    if "nx" in ref.columns:
        if not has_normals:
            raise Fail("file has normals, output has none")
        for c in ("nx", "ny", "nz"):
            compare_exact(c, got[c], ref.columns[c], np.float32)
        notes.append("normals exact")
    elif ref.faces is not None:
        if not has_normals:
            raise Fail("mesh without normals: expected normals computed from faces")
        notes.append(check_face_normals(got, ref))
    elif has_normals:
        raise Fail("normals in output, but the file has neither normals nor faces")

    for name in ("intensity", "classification", "red", "green", "blue"):
        if name in got and name not in ref.columns:
            raise Fail(f"column {name} in output, not in the file")
        if name in got:
            compare_exact(name, got[name], ref.columns[name], COLUMN_TYPES[name])
    compared = [c for c in ("intensity", "classification", "red", "green", "blue") if c in got]
    if compared:
        notes.append("exact " + " ".join(compared))
    unwritten = [c for c in ref.columns if c not in got]
    if unwritten:
        notes.append("not written: " + " ".join(unwritten))
    if ref.dropped:
        notes.append(f"{ref.dropped} non-finite points dropped")
    return notes


def convert(patchdict: Path, src: Path, out: Path) -> subprocess.CompletedProcess:
    if out.exists():
        out.unlink()
    try:
        return subprocess.run(
            [str(patchdict), "convert", str(src), "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=CONVERT_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as e:
        raise Fail(f"patchdict convert timed out after {e.timeout} s") from None


def last_line(text: str) -> str:
    lines = [l for l in text.strip().splitlines() if l.strip()]
    return lines[-1] if lines else "(no output)"


def read_reference(src: Path, is_las: bool) -> tuple[Reference | None, str]:
    """The reference reading, or None and why the reader failed."""
    try:
        return (read_las(src) if is_las else read_ply(src)), ""
    except Exception as e:  # any reader failure means: no independent reference
        return None, f"reference reader failed: {type(e).__name__}: {e}"


def check_file(patchdict: Path, src: Path, work: Path) -> tuple[str, str]:
    """Returns (status, detail) with status ok, skip or FAIL."""
    out = work / (src.name + ".parquet")
    result = convert(patchdict, src, out)
    if src.name in MALFORMED:
        if result.returncode != 2:
            raise Fail(f"malformed ({MALFORMED[src.name]}): expected exit 2, got {result.returncode}")
        return "ok", f"rejected with exit 2 as it should ({MALFORMED[src.name]})"
    is_las = src.suffix.lower() in {".las", ".laz"}
    ref, why = read_reference(src, is_las)
    if ref is None:
        # Both readers refusing a file is consistent; patchdict crashing on it is not.
        if result.returncode == 0:
            raise Skip(why)
        if result.returncode == 2:
            raise Skip(f"{why}; patchdict rejects it too (exit 2: {last_line(result.stderr)})")
    if result.returncode != 0:
        raise Fail(f"patchdict convert exit {result.returncode}: {last_line(result.stderr)}")
    if not out.exists():
        raise Fail("patchdict convert exited 0 but wrote no output")
    drop_non_finite(ref)
    table = pq.read_table(out)
    notes = ref.notes + compare(table, ref, is_las)
    return "ok", f"{table.num_rows} points  ({'; '.join(notes)})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--patchdict", type=Path, required=True, help="the patchdict binary")
    parser.add_argument("--data", type=Path, required=True, help="directory of .las/.laz/.ply")
    parser.add_argument("--work", type=Path, help="where Parquet outputs go (default: a temp dir)")
    args = parser.parse_args()

    if not args.patchdict.is_file():
        print(f"error: {args.patchdict}: no such binary", file=sys.stderr)
        return 2
    if not args.data.is_dir():
        print(f"error: {args.data}: not a directory", file=sys.stderr)
        return 2
    files = sorted(p for p in args.data.iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
    if not files:
        print(f"error: {args.data}: no .las, .laz or .ply files", file=sys.stderr)
        return 1

    with tempfile.TemporaryDirectory(prefix="crosscheck-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        counts = {"ok": 0, "FAIL": 0, "skip": 0}
        for src in files:
            try:
                status, detail = check_file(args.patchdict, src, work)
            except Skip as e:
                status, detail = "skip", str(e)
            except Fail as e:
                status, detail = "FAIL", str(e)
            counts[status] += 1
            sep = "  " if status == "ok" else " "
            print(f"{status}{sep}{src.name}  {detail}", flush=True)
    print(f"{counts['ok']} passed, {counts['FAIL']} failed, {counts['skip']} skipped")
    return 1 if counts["FAIL"] else 0


if __name__ == "__main__":
    sys.exit(main())
