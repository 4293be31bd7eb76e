#!/usr/bin/env bash
# Seed corpora for the fuzz targets, from the real files in $PATCHDICT_REAL_DATA and from
# what patchdict itself makes of them (tiles, manifests, a checkpoint). Written to
# fuzz/corpus/TARGET (ignored by git: the real files are never copied into the repo).
# Usage: fuzz/seed-corpus.sh   (after `cargo build`; PATCHDICT_BIN overrides the binary)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
real="${PATCHDICT_REAL_DATA:-$here/../../shared/data/real}"
bin="${PATCHDICT_BIN:-$here/../target/debug/patchdict}"
c="$here/corpus"
[ -d "$real" ] || { echo "error: no real data at $real (set PATCHDICT_REAL_DATA)" >&2; exit 2; }
[ -x "$bin" ] || { echo "error: no patchdict binary at $bin (run cargo build)" >&2; exit 2; }
mkdir -p "$c"/{las,ply,tile_file,checkpoint,manifest,signals}
# Parsers stop at the end of the bytes they get, so a file's first 64 KiB (header, VLRs and
# the first records) seeds as well as the whole file, and keeps the fuzzer's inputs short.
for f in "$real"/*.las "$real"/*.laz; do head -c 65536 "$f" > "$c/las/$(basename "$f")"; done
for f in "$real"/*.ply; do head -c 65536 "$f" > "$c/ply/$(basename "$f")"; done

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# Tiles: an xy tiling of a LAS file and an xyz tiling (with normals) of a PLY mesh, small
# enough that most tile files are a few KiB.
"$bin" tile -q "$real/simple.las" 2>/dev/null --out "$work/t1" --halo 5 --tile-size 60
"$bin" tile -q "$real/bunny.ply" --out "$work/t2" --halo 0.03 --tile-size 0.05
for t in t1 t2; do
  find "$work/$t/tiles" -name '*.pdt' -size -64k | sort | head -n 40 | while read -r f; do
    cp "$f" "$c/tile_file/$t-$(basename "$f")"
  done
  cp "$work/$t/manifest.json" "$c/manifest/$t-manifest.json"
done
# A patch folder's manifest, and a checkpoint of a tiny dictionary (K = 4, n = G² = 4) so
# that the payload mode's K and n match: the target takes K = 1 + b1 % 8, n = 1 + b2 % 8.
"$bin" patches -q "$work/t2" --out "$work/p" --radius 0.004 --grid 2
cp "$work/p/_manifest.json" "$c/manifest/patches-manifest.json"
# Signals: the patch shards themselves (small ones: G = 2), for the direct page decoder.
for f in "$work"/p/*.parquet; do cp "$f" "$c/signals/patches-$(basename "$f")"; done
"$bin" train -q "$work/p" --out "$work/m" --atoms 4 --sparsity 1 --epochs 1
for f in "$work"/m/checkpoints/ckpt-*.bin; do
  { printf '\x00'; cat "$f"; } > "$c/checkpoint/raw-$(basename "$f")"
  len=$(stat -c %s "$f")
  { printf '\x01\x03\x03'; tail -c +25 "$f" | head -c $((len - 32)); } > "$c/checkpoint/payload-$(basename "$f")"
done
for t in las ply tile_file checkpoint manifest; do
  echo "$t: $(ls "$c/$t" | wc -l) seeds"
done
