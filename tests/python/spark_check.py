#!/usr/bin/env python3
"""Spark as a reader (issue 15): PySpark in local mode reads the demo's patch shards as a
table whose `coeffs` is `array<float>` of length G², with the manifest's row count, and
the first rows' coefficients equal to pyarrow's.

Usage: tests/python/spark_check.py --patchdict BIN --work DIR
Needs `pyspark` (pip) and a Java 17 runtime on PATH.
"""
import argparse, glob, json, os, shutil, subprocess, sys

import numpy as np
import pyarrow.parquet as pq


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--patchdict", required=True)
    ap.add_argument("--work", required=True)
    a = ap.parse_args()
    shutil.rmtree(a.work, ignore_errors=True)
    os.makedirs(a.work)
    p = subprocess.run([os.path.abspath(a.patchdict), "run", "--quiet"], cwd=a.work,
                       capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"patchdict run failed:\n{p.stderr}")
    patches = glob.glob(os.path.join(a.work, "patchdict-demo", "*", "patches-*"))[0]
    manifest = json.load(open(os.path.join(patches, "_manifest.json")))
    rows = manifest["totals"]["rows"]
    grid = manifest["params"]["grid"]
    files = sorted(glob.glob(os.path.join(patches, "part-*.parquet")))

    from pyspark.sql import SparkSession
    from pyspark.sql.types import ArrayType, FloatType

    spark = (SparkSession.builder.master("local[2]").appName("patchdict-check")
             .config("spark.ui.enabled", "false").getOrCreate())
    try:
        df = spark.read.parquet(*files)
        t = df.schema["coeffs"].dataType
        assert isinstance(t, ArrayType) and isinstance(t.elementType, FloatType), t
        n = df.count()
        assert n == rows, (n, rows)
        lengths = {r[0] for r in df.selectExpr("size(coeffs)").distinct().collect()}
        assert lengths == {grid * grid}, lengths
        first = [(r["patch_id"], r["coeffs"]) for r in
                 df.select("patch_id", "coeffs").orderBy("patch_id").limit(10).collect()]
        tab = pq.read_table(files, columns=["patch_id", "coeffs"]).to_pandas()
        tab = tab.sort_values("patch_id").head(10)
        for (pid, co), (_, row) in zip(first, tab.iterrows()):
            assert int(pid) == int(row["patch_id"]), (pid, row["patch_id"])
            assert np.array_equal(np.asarray(co, dtype=np.float32),
                                  np.asarray(row["coeffs"], dtype=np.float32)), pid
        print(f"spark {spark.version}: {n} rows (manifest {rows}), coeffs array<float> of "
              f"{grid * grid}, the first 10 by patch_id equal pyarrow's")
    finally:
        spark.stop()


if __name__ == "__main__":
    main()
