//! The paper's Experiment A (§III.A) through patchdict's library: 5,500-point sphere and
//! bumpy sphere from this tool, unitized to [-1, 1] (`--normalize unit`), patches of
//! radius 0.3/0.5/0.7. The sphere's counts must be within ±12% of the paper's 196/74/38;
//! the bumpy sphere's are printed beside the paper's 227/79/45.

use patchdict::params::ByteSize;
use patchdict::patches::{run, PatchParams};
use patchdict::progress::Silent;
use patchdict::tiles::{tile, Normalization, TileParams};
use std::path::Path;
use std::process::Command;

fn patches(tiles: &Path, out: &Path, radius: f64, rotations: usize) -> u64 {
    let params = PatchParams {
        radius: radius.into(),
        rotations,
        ..Default::default()
    }
    .check()
    .unwrap();
    let s = run(tiles, out, &params, ByteSize::mib(1024), 2, &Silent).unwrap();
    assert_eq!(s.totals.rows, s.totals.patches * rotations as u64);
    s.totals.rows
}

#[test]
fn experiment_a_patch_counts() {
    let dir = tempfile::tempdir().unwrap();
    let paper = [
        ("sphere", [196u64, 74, 38]),
        ("bumpy-sphere", [227, 79, 45]),
    ];
    for (shape, want) in paper {
        let ply = dir.path().join(format!("{shape}.ply"));
        let st = Command::new(env!("CARGO_BIN_EXE_datasets-tools"))
            .args([shape, "--points", "5500", "--out"])
            .arg(&ply)
            .output()
            .unwrap();
        assert!(st.status.success());
        let tiles = dir.path().join(format!("{shape}-tiles"));
        let params = TileParams {
            halo: 1.0,
            normalize: Normalization::Unit,
            threads: Some(2),
            ..Default::default()
        }
        .check()
        .unwrap();
        tile(&[ply], &tiles, &params, false, &Silent).unwrap();
        for (k, r) in [0.3, 0.5, 0.7].into_iter().enumerate() {
            let got = patches(&tiles, &dir.path().join(format!("{shape}-{r}")), r, 1);
            let rel = got as f64 / want[k] as f64 - 1.0;
            eprintln!(
                "{shape} R={r}: {got} patches, paper {} ({:+.1}%)",
                want[k],
                100.0 * rel
            );
            if shape == "sphere" {
                assert!(rel.abs() <= 0.12, "{shape} R={r}: {got} vs {}", want[k]);
            }
        }
        if shape == "sphere" {
            let rows = patches(&tiles, &dir.path().join("rot36"), 0.5, 36);
            let one = patches(&tiles, &dir.path().join("rot1"), 0.5, 1);
            assert_eq!(
                rows,
                36 * one,
                "36 rotations give 36 × the count (paper: 2,664)"
            );
        }
    }
}
