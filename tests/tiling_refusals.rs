//! `patchdict tile` refusing what it must: exploding grids, reruns with other parameters
//! or changed inputs, bad inputs and environments (full disk, unwritable output, a second
//! running tiler), and a `--help` that teaches.

mod common;
use common::scans::*;
use common::{fails, ok, patchdict, s};
use patchdict::tiles::manifest::Manifest;
use std::process::Command;

#[test]
fn exploding_grids_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("a.las");
    write_las(&las, 1000, 10.0, 15, None);
    let out = dir.path().join("t");
    fails(
        &[
            "tile",
            s(&las),
            "--out",
            s(&out),
            "--halo",
            "10",
            "--tile-size",
            "0.01",
        ],
        2,
        "times the tile size",
    );
    fails(
        &[
            "tile",
            s(&las),
            "--out",
            s(&out),
            "--halo",
            "0",
            "--tile-size",
            "1e-12",
        ],
        2,
        "useful resolution",
    );
    fails(
        &[
            "tile",
            s(&las),
            "--out",
            s(&out),
            "--halo",
            "0",
            "--tile-size",
            "0.001",
        ],
        2,
        "tiles over the inputs' bounds",
    );
    fails(
        &[
            "tile",
            s(&las),
            "--out",
            s(&out),
            "--halo",
            "0",
            "--tile-size",
            "1e308",
        ],
        2,
        "overflow",
    );
    fails(
        &[
            "tile",
            s(&las),
            "--out",
            s(&out),
            "--halo",
            "1",
            "--threads",
            "0",
        ],
        2,
        "--threads",
    );
}

#[test]
fn rerun_with_other_parameters_or_changed_input_refuses_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("a.las");
    write_las(&las, 5_000, 20.0, 6, None);
    let out = dir.path().join("t");
    ok(&["tile", s(&las), "--out", s(&out), "--halo", "1"]);
    let err = fails(
        &["tile", s(&las), "--out", s(&out), "--halo", "2"],
        2,
        "--halo 1 then, 2 now",
    );
    assert!(err.contains("--force"), "{err}");
    fails(
        &[
            "tile",
            s(&las),
            "--out",
            s(&out),
            "--halo",
            "1",
            "--mode",
            "xyz",
        ],
        2,
        "--mode xy then, xyz now",
    );
    ok(&["tile", s(&las), "--out", s(&out), "--halo", "2", "--force"]);
    assert_eq!(
        Manifest::read(&out.join("manifest.json")).unwrap().halo,
        2.0
    );
    // A changed input.
    std::thread::sleep(std::time::Duration::from_millis(20));
    write_las(&las, 5_001, 20.0, 6, None);
    fails(
        &["tile", s(&las), "--out", s(&out), "--halo", "2"],
        2,
        "changed since the tiling started",
    );
    // A folder that holds something else under our names is not overwritten.
    let other = dir.path().join("other");
    std::fs::create_dir_all(other.join("tiles")).unwrap();
    fails(
        &["tile", s(&las), "--out", s(&other), "--halo", "2"],
        2,
        "refusing to overwrite",
    );
}

#[test]
fn bad_inputs_and_environments_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.las");
    let b = dir.path().join("b.las");
    write_las(&a, 1000, 10.0, 7, Some(WKT_A));
    write_las(&b, 1000, 10.0, 8, Some(WKT_B));
    let out = dir.path().join("t");
    let err = fails(
        &["tile", s(&a), s(&b), "--out", s(&out), "--halo", "1"],
        2,
        "different CRSs",
    );
    assert!(err.contains(s(&a)) && err.contains(s(&b)), "{err}");
    // A file without a CRS is accepted, with a warning.
    let c = dir.path().join("c.las");
    write_las(&c, 1000, 10.0, 9, None);
    let out2 = dir.path().join("t2");
    let o = patchdict(&["tile", s(&a), s(&c), "--out", s(&out2), "--halo", "1"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no CRS"));
    // Missing and unreadable inputs.
    fails(
        &[
            "tile",
            "/nonexistent/x.las",
            "--out",
            s(&out),
            "--halo",
            "1",
        ],
        2,
        "/nonexistent/x.las",
    );
    let junk = dir.path().join("junk.las");
    std::fs::write(&junk, b"not a point cloud").unwrap();
    fails(
        &["tile", s(&junk), "--out", s(&out), "--halo", "1"],
        2,
        "unknown format",
    );
    // An output path under a regular file.
    let under = a.join("out");
    let err = fails(
        &["tile", s(&c), "--out", s(&under), "--halo", "1"],
        1,
        "cannot create output folder",
    );
    assert!(err.contains(s(&under)), "{err}");
    // Bad numbers.
    fails(
        &["tile", s(&c), "--out", s(&out), "--halo", "-1"],
        2,
        "--halo",
    );
    fails(
        &[
            "tile",
            s(&c),
            "--out",
            s(&out),
            "--halo",
            "1",
            "--tile-size",
            "0",
        ],
        2,
        "--tile-size",
    );
    fails(
        &[
            "tile",
            s(&c),
            "--out",
            s(&out),
            "--halo",
            "1",
            "--memory-budget",
            "1MiB",
        ],
        2,
        "too small",
    );
}

#[test]
fn a_second_tiler_on_the_same_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.las");
    write_las(&a, 1000, 10.0, 7, None);
    let out = dir.path().join("t");
    std::fs::create_dir_all(&out).unwrap();
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(out.join(".lock"))
        .unwrap();
    lock.lock().unwrap();
    fails(
        &["tile", s(&a), "--out", s(&out), "--halo", "1"],
        2,
        "in use by another running",
    );
    drop(lock);
    ok(&["tile", s(&a), "--out", s(&out), "--halo", "1"]);
}

#[test]
fn a_full_disk_fails_cleanly_and_the_rerun_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.las");
    // 9 tiles of ~5,600 points: core spill files grow to ~180 kB, tiles to ~215 kB.
    write_las(&a, 50_000, 30.0, 10, None);
    let reference = dir.path().join("ref");
    ok(&[
        "tile",
        s(&a),
        "--out",
        s(&reference),
        "--halo",
        "1",
        "--tile-size",
        "10",
    ]);
    // A per-file size limit, as `ulimit -f` sets, in bytes: 60 kB stops the spill writers
    // during binning; 200 kB lets every core spill (~180 kB) finish and stops the first
    // halo append in assembly (tiles are ~215 kB). Both must fail cleanly, naming the
    // file, and leave the folder resumable.
    for (limit, phase) in [(60_000u64, "binning"), (200_000, "assembling")] {
        let out = dir.path().join(format!("t{limit}"));
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_patchdict"));
        cmd.args([
            "tile",
            s(&a),
            "--out",
            s(&out),
            "--halo",
            "1",
            "--tile-size",
            "10",
        ]);
        common::with_fsize_limit(&mut cmd, limit);
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains("File too large") && err.contains(s(&out)),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.join("manifest.json").exists());
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join(".work/journal.json")).unwrap())
                .unwrap();
        assert_eq!(j["phase"], phase, "{err}");
        assert_no_half_written(&out);
        ok(&[
            "tile",
            s(&a),
            "--out",
            s(&out),
            "--halo",
            "1",
            "--tile-size",
            "10",
        ]);
        assert_eq!(all_bytes(&reference), all_bytes(&out));
    }
}

#[test]
fn help_teaches() {
    let help = ok(&["tile", "--help"]);
    for needle in [
        "--halo",
        "--tile-size",
        "--memory-budget",
        "manifest.json",
        "Examples",
    ] {
        assert!(help.contains(needle), "{needle} missing from:\n{help}");
    }
}
