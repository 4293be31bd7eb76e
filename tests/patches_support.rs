//! The patch support (the signals issue): every written patch is fitted from at least
//! `--min-points` points, the others are counted by reason in the manifest, and a sparse
//! support is warned about with a radius to try.

use arrow_array::{Array, UInt32Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::Path;
use std::process::Command;

mod common;
use common::{ok, s};

/// Every `support_points` value in the shards of `dir`.
fn support_points(dir: &Path) -> Vec<u32> {
    let mut out = Vec::new();
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    files.sort();
    for f in files {
        let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&f).unwrap())
            .unwrap()
            .build()
            .unwrap();
        for b in reader {
            let b = b.unwrap();
            let c = b
                .column_by_name("support_points")
                .unwrap()
                .as_any()
                .downcast_ref::<UInt32Array>()
                .unwrap()
                .clone();
            out.extend((0..c.len()).map(|i| c.value(i)));
        }
    }
    out
}

#[test]
fn no_written_patch_has_fewer_support_points_than_the_minimum() {
    let dir = tempfile::tempdir().unwrap();
    // 1 point per m² of terrain, trees and roofs: R = 3 m holds ~28 points a ball, so a
    // minimum of 30 rejects a good share of the seeds.
    let las = common::stages::scan(dir.path(), 20_000);
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&las),
        "--out",
        s(&tiles),
        "--tile-size",
        "60",
        "--halo",
        "20",
        "--quiet",
    ]);
    let out = dir.path().join("p");
    let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(["patches", s(&tiles), "--out", s(&out), "--radius", "3"])
        .args(["--min-points", "30", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("under twice the minimum of 30") && stderr.contains("a radius of about"),
        "{stderr}"
    );
    let support = support_points(&out);
    assert!(!support.is_empty());
    assert!(
        support.iter().all(|&n| n >= 30),
        "{:?}",
        support.iter().min()
    );
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("_manifest.json")).unwrap()).unwrap();
    let t = &m["totals"];
    let (patches, few, rows) = (
        t["patches"].as_u64().unwrap(),
        t["few_points"].as_u64().unwrap(),
        t["rows"].as_u64().unwrap(),
    );
    // Every core seed is written or counted as too sparse; the histogram agrees.
    assert!(few > 0 && rows > 0, "{t}");
    assert_eq!(patches, few + rows, "{t}");
    assert_eq!(rows, support.len() as u64);
    let sizes = t["support_sizes"].as_object().unwrap();
    let below: u64 = sizes
        .iter()
        .filter(|(k, _)| k.parse::<u32>().unwrap() < 30)
        .map(|(_, v)| v.as_u64().unwrap())
        .sum();
    assert_eq!(below, few, "{t}");
    assert_eq!(
        sizes.values().map(|v| v.as_u64().unwrap()).sum::<u64>(),
        patches
    );
}
