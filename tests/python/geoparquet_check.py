#!/usr/bin/env python3
"""GeoParquet as GIS readers see it (issue 15): every real LAS/LAZ file that patchdict reads
goes through `convert --geoparquet` and `tile` + `patches`, and each output is checked with

  * GeoPandas `read_parquet`: the geometry column is Point Z at the right coordinates
    (`x y z` for convert; `center_*` for the shards) and the CRS equals the input's as
    laspy reads it (`header.parse_crs()`, pyproj `CRS.equals`), or is None when it has none;
  * DuckDB with the spatial extension: `geometry` is GEOMETRY and `ST_X(geometry)` equals
    `center_x` within 1e-9 relative;
  * geoparquet-validator: no failed check.

Plus a normalised tiling (`--normalize unit`): the geometry is in input coordinates.

Usage: tests/python/geoparquet_check.py --patchdict BIN --data DIR --work DIR
Prints one line per file and output; exits 1 on any failure.
"""
import argparse, glob, json, math, os, shutil, subprocess, sys

import duckdb
import geopandas
import geoparquet_validator as gpv
import laspy
import numpy as np
from duckdb_extensions import import_extension


def run(*cmd, ok=True):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if ok and p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return p


def laspy_crs(path):
    try:
        with laspy.open(path) as f:
            return f.header.parse_crs()
    except Exception:
        return None


failures = []


def check(label, cond, detail=""):
    print(f"  {'ok  ' if cond else 'FAIL'} {label}{': ' + detail if detail and not cond else ''}")
    if not cond:
        failures.append(f"{label}: {detail}")


def check_file(path, x, ref_crs, con, label, denorm=None):
    """`path` (one Parquet file): geometry vs. the column `x` (a name) de-normalised by
    `denorm` (scale, offset) when given, CRS vs. `ref_crs`, DuckDB and the validator."""
    gdf = geopandas.read_parquet(path)
    g = gdf.geometry
    col = {"x": ("x", "y", "z"), "center_x": ("center_x", "center_y", "center_z")}[x]
    want = [gdf[c].to_numpy() for c in col]
    if denorm:
        scale, offset = denorm
        want = [w / scale + o for w, o in zip(want, offset)]
    geom_ok = bool(g.has_z.all()) and all(
        np.allclose(got, w, rtol=1e-12, atol=0) for got, w in zip((g.x, g.y, g.z), want)
    )
    check(f"{label}: GeoPandas geometry is Point Z at {col[0]}..", geom_ok)
    if ref_crs is None:
        check(f"{label}: no CRS, and GeoPandas says none", gdf.crs is None, f"{gdf.crs}")
    else:
        eq = gdf.crs is not None and gdf.crs.equals(ref_crs)
        check(f"{label}: CRS equals the input's ({ref_crs.name})", eq, f"{gdf.crs}")
    t = con.execute(f"SELECT column_type FROM (DESCRIBE SELECT * FROM '{path}') WHERE column_name = 'geometry'").fetchone()
    check(f"{label}: DuckDB reads geometry as GEOMETRY", t is not None and t[0].startswith("GEOMETRY"), f"{t}")
    # The plain column, de-normalised where the tiling was normalised.
    want_x = col[0] if denorm is None else f"({col[0]} / {denorm[0]!r} + {denorm[1][0]!r})"
    d = con.execute(
        f"SELECT max(abs(ST_X(geometry) - {want_x}) / greatest(abs({want_x}), 1e-300)) FROM '{path}'"
    ).fetchone()[0]
    check(f"{label}: DuckDB ST_X(geometry) = {want_x} (rel. {d:.1e})", d is not None and d <= 1e-9, f"{d}")
    rep = gpv.check(path)
    bad = [(o["id"], o["message"][:120]) for o in rep["outcomes"] if o["status"] == "fail"]
    check(f"{label}: geoparquet-validator", not gpv.failed(rep), f"{bad}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--patchdict", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    shutil.rmtree(a.work, ignore_errors=True)
    os.makedirs(a.work)
    import_extension("spatial")
    con = duckdb.connect()
    con.execute("LOAD spatial")
    files = sorted(glob.glob(os.path.join(a.data, "*.la[sz]")))
    seen = 0
    for f in files:
        name = os.path.basename(f)
        info = run(a.patchdict, "info", f, "--json", ok=False)
        if info.returncode != 0:
            print(f"{name}: skipped (patchdict refuses it: broken on purpose)")
            continue
        meta = json.loads(info.stdout)
        if meta.get("points", 0) < 200:
            print(f"{name}: skipped ({meta.get('points')} points)")
            continue
        work = os.path.join(a.work, name)
        os.makedirs(work)
        conv = os.path.join(work, "points.parquet")
        c = run(a.patchdict, "convert", f, "--out", conv, "--geoparquet", "--quiet", ok=False)
        if c.returncode != 0:
            print(f"{name}: skipped (convert refuses it: {c.stderr.strip().splitlines()[-1][:100]})")
            continue
        seen += 1
        ref = laspy_crs(f)
        print(f"{name}: {meta['points']} points, CRS {'none' if ref is None else ref.name}")
        check_file(conv, "x", ref, con, f"{name} convert")
        # A radius of a tenth of the extent, the halo it needs (2R + 7 * 0.66R), few points.
        b = meta["bounds"]
        r = max(b["max"][0] - b["min"][0], b["max"][1] - b["min"][1], 1e-9) / 10
        tiles, patches = os.path.join(work, "tiles"), os.path.join(work, "patches")
        run(a.patchdict, "tile", f, "--out", tiles, "--halo", repr(6.7 * r), "--quiet")
        run(a.patchdict, "patches", tiles, "--out", patches, "--radius", repr(r),
            "--min-points", "3", "--quiet")
        for shard in sorted(glob.glob(os.path.join(patches, "part-*.parquet"))):
            check_file(shard, "center_x", ref, con, f"{name} {os.path.basename(shard)}")
    check("real files read", seen >= 5, f"only {seen}")
    # A normalised tiling: geometry in input coordinates, not in [-1, 1].
    ply = os.path.join(a.work, "sphere.ply")
    n = 3000
    with open(ply, "w") as fh:
        fh.write(f"ply\nformat ascii 1.0\nelement vertex {n}\n")
        fh.write("".join(f"property float {p}\n" for p in ("x", "y", "z")) + "end_header\n")
        golden = math.pi * (3 - math.sqrt(5))
        for i in range(n):
            z = 1 - 2 * (i + 0.5) / n
            r, t = math.sqrt(1 - z * z), golden * i
            fh.write(f"{100 + 5 * r * math.cos(t)} {200 + 5 * r * math.sin(t)} {300 + 5 * z}\n")
    tiles, patches = os.path.join(a.work, "n-tiles"), os.path.join(a.work, "n-patches")
    run(a.patchdict, "tile", ply, "--out", tiles, "--normalize", "unit", "--halo", "1", "--quiet")
    run(a.patchdict, "patches", tiles, "--out", patches, "--radius", "0.5", "--quiet")
    nm = json.load(open(os.path.join(tiles, "manifest.json")))["normalize"]
    print(f"normalised sphere: scale {nm['scale']}, offset {nm['offset']}")
    for shard in sorted(glob.glob(os.path.join(patches, "part-*.parquet"))):
        check_file(shard, "center_x", None, con, f"normalised {os.path.basename(shard)}",
                   denorm=(nm["scale"], nm["offset"]))
    if failures:
        print(f"{len(failures)} failure(s)")
        sys.exit(1)
    print("all GeoParquet checks passed")


if __name__ == "__main__":
    main()
