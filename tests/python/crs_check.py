#!/usr/bin/env python3
"""patchdict's PROJJSON (`info --json` → `crs_projjson`) against pyproj, on every LAS/LAZ file.

The reference is laspy's `header.parse_crs()`: pyproj's `CRS.from_wkt` for a WKT VLR and
`CRS.from_epsg` for GeoTIFF keys, the same priority patchdict's reader uses. For a file with a
CRS, `pyproj.CRS.from_json_dict(crs_projjson).equals(reference)` must hold (exact: axis order
counts, because GeoParquet readers take the CRS as written). For a file without one, ours must
be null too. Files that patchdict refuses (the MALFORMED ones) are listed, and pass only when
laspy finds no CRS in them either. Prints a table; exits 1 on any mismatch.
"""
import argparse
import json
import pathlib
import subprocess
import sys

import laspy
import pyproj


def ours(patchdict, path):
    """(exit code, crs_projjson or None, warnings) from `patchdict info FILE --json`."""
    p = subprocess.run([patchdict, "info", str(path), "--json"], capture_output=True, text=True)
    if p.returncode != 0:
        return p.returncode, None, [p.stderr.strip()]
    out = json.loads(p.stdout)
    return 0, out.get("crs_projjson"), out.get("warnings", [])


def reference(path):
    """laspy's CRS (None when the file has none); raises when laspy cannot read the header."""
    with laspy.open(str(path)) as f:
        return f.header.parse_crs()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patchdict", required=True, help="the patchdict binary")
    ap.add_argument("--data", required=True, help="folder of LAS/LAZ files")
    args = ap.parse_args()

    files = sorted(
        f for f in pathlib.Path(args.data).iterdir() if f.suffix.lower() in (".las", ".laz")
    )
    if not files:
        print(f"no LAS/LAZ files in {args.data}", file=sys.stderr)
        return 1
    rows, bad, with_crs = [], 0, 0
    for f in files:
        code, mine, warnings = ours(args.patchdict, f)
        try:
            ref = reference(f)
            ref_err = None
        except Exception as e:  # laspy's errors on malformed files are of many types
            ref, ref_err = None, f"{type(e).__name__}: {e}"
        ours_type = mine["type"] if mine else "null"
        ref_type = "laspy cannot read" if ref_err else (ref.type_name if ref else "none")
        if ref_err and code != 0:
            verdict, ok = "skipped (unreadable by both)", True
        elif ref_err:
            verdict, ok = f"laspy failed ({ref_err}) but patchdict read it", mine is None
        elif code != 0:
            # A file patchdict refuses (broken_compressor.laz) has no CRS to compare unless
            # laspy finds one in its header.
            verdict, ok = f"patchdict refuses it: {warnings[0]}", ref is None
        elif ref is None:
            verdict, ok = ("null as expected" if mine is None else "ours should be null"), mine is None
        else:
            with_crs += 1
            if mine is None:
                why = "; ".join(w for w in warnings if "PROJJSON" in w) or "no reason given"
                verdict, ok = f"ours is null: {why}", False
            else:
                try:
                    eq = pyproj.CRS.from_json_dict(mine).equals(ref)
                except pyproj.exceptions.CRSError as e:
                    eq = False
                    verdict = f"pyproj rejects ours: {e}"
                else:
                    verdict = "equals" if eq else "NOT equal"
                ok = eq
        bad += not ok
        rows.append((f.name, ref_type, ours_type, verdict if ok else f"MISMATCH: {verdict}"))

    w = [max(len(r[i]) for r in rows + [("file", "laspy", "ours", "")]) for i in range(3)]
    print(f"{'file':{w[0]}}  {'laspy parse_crs':{w[1]}}  {'ours':{w[2]}}  verdict")
    for r in rows:
        print(f"{r[0]:{w[0]}}  {r[1]:{w[1]}}  {r[2]:{w[2]}}  {r[3]}")
    print(f"{len(rows)} files, {with_crs} with a CRS, {bad} mismatches (pyproj {pyproj.__version__}, "
          f"PROJ {pyproj.proj_version_str})")
    if with_crs == 0:
        print("no file with a CRS: nothing was compared", file=sys.stderr)
        return 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
