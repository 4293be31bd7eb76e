//! Hostile and broken inputs made in the test: LAS/LAZ written with the `las` crate and then
//! damaged byte by byte. Each must give exit code 2 and a message naming the file and the
//! problem, never a panic and never an allocation sized by a header's claim.

use las::{Builder, Point, Writer};
use std::path::{Path, PathBuf};
use std::process::Command;

fn write_las(path: &Path, n: usize, version: (u8, u8), format: u8) {
    let mut b = Builder::from(las::Version::new(version.0, version.1));
    b.point_format = las::point::Format::new(format).unwrap();
    b.point_format.is_compressed = path.extension().is_some_and(|e| e == "laz");
    let (gps, color) = (b.point_format.has_gps_time, b.point_format.has_color);
    let mut w = Writer::from_path(path, b.into_header().unwrap()).unwrap();
    for i in 0..n {
        let mut p = Point {
            x: i as f64,
            y: 2.0 * i as f64,
            z: 0.5,
            intensity: i as u16,
            ..Default::default()
        };
        if gps {
            p.gps_time = Some(i as f64);
        }
        if color {
            p.color = Some(las::Color::new(1, 2, 3));
        }
        w.write_point(p).unwrap();
    }
    w.close().unwrap();
}

fn patchdict(args: &[&str], file: &Path) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args)
        .arg(file)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn expect_input_error(file: &Path, args: &[&str], needle: &str) {
    let (code, _, err) = patchdict(args, file);
    assert_eq!(code, 2, "{args:?} {}: {err}", file.display());
    assert!(err.starts_with("error: "), "{err}");
    assert!(
        err.contains(&file.display().to_string()),
        "the error names the file: {err}"
    );
    assert!(err.contains(needle), "expected `{needle}` in: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

fn patched(dir: &Path, src: &Path, name: &str, edit: impl FnOnce(&mut Vec<u8>)) -> PathBuf {
    let mut bytes = std::fs::read(src).unwrap();
    edit(&mut bytes);
    let out = dir.join(name);
    std::fs::write(&out, bytes).unwrap();
    out
}

#[test]
fn a_header_claiming_a_trillion_points_costs_one_chunk_then_fails() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.las");
    write_las(&src, 1000, (1, 4), 6);
    // LAS 1.4: the 64-bit point count sits at byte 247; past u32 the legacy count at 107
    // must be 0 (LAS 1.4 R15 §2.4), as a real file of that size would have it.
    let huge = patched(dir.path(), &src, "huge.las", |b| {
        b[107..111].copy_from_slice(&0u32.to_le_bytes());
        b[247..255].copy_from_slice(&1_000_000_000_000u64.to_le_bytes());
    });
    let (code, out, err) = patchdict(&["info", "--json"], &huge);
    assert_eq!(code, 0, "the header alone is sound: {err}");
    assert!(out.contains("1000000000000"));
    expect_input_error(
        &huge,
        &["info", "--verify"],
        "read 1000 of the 1000000000000 points",
    );
}

#[test]
fn truncated_laz_is_reported_as_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.laz");
    write_las(&src, 200_000, (1, 2), 3);
    let len = std::fs::metadata(&src).unwrap().len() as usize;
    let cut = patched(dir.path(), &src, "cut.laz", |b| b.truncate(len / 2));
    expect_input_error(&cut, &["info"], "the file is truncated");
}

#[test]
fn corrupt_laz_bytes_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.laz");
    write_las(&src, 100_000, (1, 4), 6);
    let len = std::fs::metadata(&src).unwrap().len() as usize;
    for seed in 0..6u64 {
        // LAZ has no checksums: flipped bytes may decode to garbage or fail; never panic.
        let f = patched(dir.path(), &src, &format!("flip{seed}.laz"), |b| {
            let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            for _ in 0..64 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let at = 400 + (x as usize) % (len - 500);
                b[at] ^= (x >> 32) as u8 | 1;
            }
        });
        let (code, _, err) = patchdict(&["info", "--verify"], &f);
        assert!(code == 0 || code == 2, "seed {seed}: exit {code}: {err}");
        assert!(!err.contains("panicked"), "seed {seed}: {err}");
    }
}

#[test]
fn broken_headers_fail_with_what_was_expected() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.las");
    write_las(&src, 10, (1, 2), 1);
    let short = patched(dir.path(), &src, "short.las", |b| b.truncate(100));
    expect_input_error(&short, &["info"], "truncated header");
    let bad_format = patched(dir.path(), &src, "pf.las", |b| b[104] = 42);
    expect_input_error(&bad_format, &["info"], "format");
    let zero_scale = patched(dir.path(), &src, "scale.las", |b| {
        b[131..139].copy_from_slice(&0f64.to_le_bytes())
    });
    expect_input_error(&zero_scale, &["info", "--verify"], "scale");
    let bad_magic = patched(dir.path(), &src, "magic.las", |b| {
        b[0..4].copy_from_slice(b"LASX")
    });
    expect_input_error(&bad_magic, &["info"], "unknown format");
}

#[test]
fn empty_missing_directory_and_unknown_inputs_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.laz");
    std::fs::write(&empty, b"").unwrap();
    expect_input_error(&empty, &["info"], "empty");
    expect_input_error(&dir.path().join("missing.las"), &["info"], "No such file");
    expect_input_error(dir.path(), &["info"], "directory");
    let text = dir.path().join("notes.ply");
    std::fs::write(&text, b"hello world\n").unwrap();
    expect_input_error(&text, &["convert", "--out", "x.parquet"], "unknown format");
}

#[test]
fn bad_usage_exits_2_and_help_exits_0() {
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(args)
            .output()
            .unwrap()
    };
    assert_eq!(run(&["info"]).status.code(), Some(2));
    assert_eq!(run(&["frobnicate"]).status.code(), Some(2));
    for cmd in [&["--help"][..], &["info", "--help"], &["convert", "--help"]] {
        let out = run(cmd);
        assert_eq!(out.status.code(), Some(0));
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Example"),
            "{cmd:?}"
        );
    }
}

#[test]
fn non_finite_ply_points_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("nan.ply");
    std::fs::write(
        &f,
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\nnan 1 1\n2 inf 2\n",
    )
    .unwrap();
    let (code, out, err) = patchdict(&["info", "--verify", "--json"], &f);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["points_read"], 3);
    assert_eq!(v["dropped"], 2);
    assert_eq!(
        v["actual_bounds"]["max"][0], 0.0,
        "NaN must not poison the bounds"
    );
    assert!(err.contains("warning") && err.contains("2 points"), "{err}");
}
