//! Signals as surfaces (the signals issue): every written patch is fitted from at least
//! `--min-points` points, the others are counted by reason in the manifest, and a sparse
//! support is warned about with a radius to try; the surface errors of codes and of the
//! PCA baseline do not depend on the thread count or on whether the rows were streamed.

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

/// `metrics.csv` without its timing column.
fn metrics_without_timing(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let t = header.iter().position(|&c| c == "signals_per_s").unwrap();
    let keep = |l: &str| {
        l.split(',')
            .enumerate()
            .filter(|&(i, _)| i != t)
            .map(|(_, v)| v)
            .collect::<Vec<_>>()
            .join(",")
    };
    std::iter::once(header.join(","))
        .chain(lines.map(keep))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn surface_errors_are_the_same_streamed_or_cached_on_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let las = common::stages::scan(dir.path(), 20_000);
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&las),
        "--out",
        s(&tiles),
        "--halo",
        "14",
        "--quiet",
    ]);
    let patches = dir.path().join("p");
    ok(&[
        "patches",
        s(&tiles),
        "--out",
        s(&patches),
        "--radius",
        "2",
        "--min-points",
        "3",
        "--quiet",
    ]);
    let mut summaries = Vec::new();
    for (i, extra) in [
        vec!["--threads", "1"],
        vec!["--threads", "2"],
        vec!["--threads", "2", "--no-cache"],
    ]
    .iter()
    .enumerate()
    {
        let model = dir.path().join(format!("m{i}"));
        let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(["train", s(&patches), "--out", s(&model)])
            .args(["--atoms", "16", "--sparsity", "3", "--batch-size", "128"])
            .args(["--epochs", "2", "--tolerance", "0", "--json"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let (ours, pca) = (
            j["heldout_surface_error"].as_f64().unwrap(),
            j["pca_surface_error"].as_f64().unwrap(),
        );
        // Both are finite and between exact (0) and the plane alone (1).
        assert!(ours > 0.0 && ours < 1.0 && pca > 0.0 && pca < 1.0, "{j}");
        summaries.push((
            ours.to_bits(),
            pca.to_bits(),
            metrics_without_timing(&model),
        ));
    }
    assert!(summaries[1..].iter().all(|x| *x == summaries[0]));
    // The per-step column is filled where the held-out RMSE is.
    let m = &summaries[0].2;
    assert!(m.lines().next().unwrap().contains("heldout_surface_error"));
    assert!(m
        .lines()
        .skip(1)
        .any(|l| l.split(',').nth(5).is_some_and(|v| !v.is_empty())));
}
