#!/usr/bin/env python3
"""Writes `coeffs` signal files as other writers make them, for
`PATCHDICT_FOREIGN_PARQUET=DIR cargo test --test direct_decoder files_from_other_writers`
and the mutants of `cargo test --test mutants foreign`; `.ci/run` writes 600 rows of 16
and runs both.
Usage: foreign_signals.py OUT_DIR [ROWS=5000] [DIM=64]  (needs numpy, pyarrow; Polars and
DuckDB when present)."""
import os, sys
import numpy as np
import pyarrow as pa, pyarrow.parquet as pq

out = sys.argv[1]
os.makedirs(out, exist_ok=True)
rng = np.random.default_rng(3)
N = int(sys.argv[2]) if len(sys.argv) > 2 else 5000
n = int(sys.argv[3]) if len(sys.argv) > 3 else 64
X = rng.standard_normal((N, n)).astype(np.float32)
Xq = np.round(X * 2) / 2  # few distinct values: dictionaries stay
fixed = lambda A: pa.FixedSizeListArray.from_arrays(pa.array(A.ravel()), n)
lst = lambda A: pa.ListArray.from_arrays(pa.array(np.arange(0, N * n + 1, n, dtype=np.int32)), pa.array(A.ravel()))
for name, arr in [("fixed", fixed(X)), ("fixedq", fixed(Xq)), ("list", lst(X))]:
    t = pa.table({"coeffs": arr})
    pq.write_table(t, f"{out}/pyarrow-{name}-default.parquet")
    pq.write_table(t, f"{out}/pyarrow-{name}-dict.parquet", use_dictionary=True, row_group_size=max(1, (N * 3) // 10), compression="zstd")
    pq.write_table(t, f"{out}/pyarrow-{name}-v2.parquet", data_page_version="2.0", compression="zstd")
    pq.write_table(t, f"{out}/pyarrow-{name}-nodict-none.parquet", use_dictionary=False, compression="none",
                   data_page_size=4000)
    pq.write_table(t, f"{out}/pyarrow-{name}-bss.parquet", use_dictionary=False, use_byte_stream_split=True, compression="zstd")
    pq.write_table(t, f"{out}/pyarrow-{name}-v1-zstd.parquet", compression="zstd", data_page_version="1.0")
try:
    import polars as pl
    df = pl.DataFrame({"coeffs": X.tolist()}, schema={"coeffs": pl.List(pl.Float32)})
    df.write_parquet(f"{out}/polars-list.parquet")
    df.with_columns(pl.col("coeffs").list.to_array(n)).write_parquet(f"{out}/polars-array.parquet")
    df.write_parquet(f"{out}/polars-list-uncompressed.parquet", compression="uncompressed")
except ImportError:
    print("no polars")
try:
    import duckdb
    con = duckdb.connect()
    con.register("t", pa.table({"coeffs": lst(X)}))
    con.execute(f"COPY (SELECT coeffs FROM t) TO '{out}/duckdb-list.parquet' (FORMAT parquet)")
    con.execute(f"COPY (SELECT coeffs FROM t) TO '{out}/duckdb-list-uncompressed.parquet' (FORMAT parquet, COMPRESSION uncompressed)")
    con.execute(f"COPY (SELECT coeffs FROM t) TO '{out}/duckdb-list-zstd.parquet' (FORMAT parquet, COMPRESSION zstd)")
    con.execute(f"COPY (SELECT coeffs::FLOAT[{n}] AS coeffs FROM t) TO '{out}/duckdb-array-zstd.parquet' (FORMAT parquet, COMPRESSION zstd)")
except ImportError:
    print("no duckdb")
print("wrote", len(os.listdir(out)), "files to", out)
