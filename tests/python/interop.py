#!/usr/bin/env python3
"""Reads patchdict's patch shards with DuckDB, Polars and pyarrow, as analysts will.

Usage: tests/python/interop.py --patchdict BIN --work DIR

Makes a 5,500-point Fibonacci sphere (PLY with normals), tiles it with --normalize unit,
extracts patches of radius 0.5 with 2 rotations, then checks:
  * DuckDB: count(*) over DIR/*.parquet equals the manifest's row total, and coeffs casts
    to FLOAT[256];
  * Polars: coeffs is Array(Float32, 256), source is categorical/string, no nulls;
  * pyarrow: the file metadata holds grid, radius, rbf_width, lambda, seed_spacing,
    normals and version.
Exits non-zero with a message on the first failure.
"""
import argparse, json, math, os, shutil, subprocess, sys


def sphere_ply(path, n=5500):
    golden = math.pi * (3 - math.sqrt(5))
    with open(path, "w") as f:
        f.write("ply\nformat ascii 1.0\n")
        f.write(f"element vertex {n}\n")
        for p in ("x", "y", "z", "nx", "ny", "nz"):
            f.write(f"property float {p}\n")
        f.write("end_header\n")
        for i in range(n):
            z = 1 - 2 * (i + 0.5) / n
            r = math.sqrt(1 - z * z)
            t = golden * i
            x, y = r * math.cos(t), r * math.sin(t)
            f.write(f"{x} {y} {z} {x} {y} {z}\n")


def run(*cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return p.stdout


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--patchdict", required=True)
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    shutil.rmtree(a.work, ignore_errors=True)
    os.makedirs(a.work)
    ply = os.path.join(a.work, "sphere.ply")
    sphere_ply(ply)
    tiles = os.path.join(a.work, "tiles")
    out = os.path.join(a.work, "patches")
    run(a.patchdict, "tile", ply, "--out", tiles, "--normalize", "unit", "--halo", "1", "--quiet")
    summary = json.loads(run(a.patchdict, "patches", tiles, "--out", out, "--radius", "0.5",
                             "--rotations", "2", "--quiet", "--json"))
    manifest = json.load(open(os.path.join(out, "_manifest.json")))
    rows = manifest["totals"]["rows"]
    assert rows == summary["totals"]["rows"] and rows > 100, (rows, summary)
    glob = os.path.join(out, "*.parquet")

    import duckdb
    con = duckdb.connect()
    n = con.execute(f"SELECT count(*) FROM '{glob}'").fetchone()[0]
    assert n == rows, f"DuckDB counts {n} rows, the manifest {rows}"
    first = con.execute(f"SELECT coeffs::FLOAT[256] AS c, source FROM '{glob}' LIMIT 1").fetchone()
    assert len(first[0]) == 256 and first[1] == "sphere.ply", first[1]
    print(f"duckdb: {n} rows, coeffs::FLOAT[256] ok, source {first[1]!r}")

    import polars as pl
    df = pl.read_parquet(glob)
    assert df.height == rows
    dt = df.schema["coeffs"]
    assert dt == pl.Array(pl.Float32, 256), dt
    assert df.null_count().sum_horizontal()[0] == 0
    assert set(df["rotation_deg"].unique().to_list()) == {0.0, 180.0}
    print(f"polars: coeffs is {dt}, {df.height} rows, no nulls")

    import pyarrow.parquet as pq
    md = pq.ParquetFile(sorted(os.path.join(out, f) for f in os.listdir(out) if f.endswith(".parquet"))[0]).metadata
    keys = {k.decode() for k in md.metadata}
    want = {f"patchdict.{k}" for k in ("grid", "radius", "rbf_width", "lambda", "seed_spacing", "normals", "version")}
    assert want <= keys, want - keys
    print(f"pyarrow: metadata {sorted(k for k in keys if k.startswith('patchdict.'))}")


if __name__ == "__main__":
    main()
