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
    // Every command's help teaches, and the command list describes each one.
    let top = String::from_utf8_lossy(&run(&["--help"]).stdout).into_owned();
    for name in [
        "info", "convert", "tile", "patches", "train", "encode", "run", "report",
    ] {
        let line = top
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{name} ")))
            .unwrap_or_else(|| panic!("{name} missing from --help"));
        assert!(
            line.trim().len() > name.len() + 10,
            "{name} has no description: {line}"
        );
        let out = run(&[name, "--help"]);
        assert_eq!(out.status.code(), Some(0));
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Example"),
            "{name} --help has no example"
        );
    }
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

#[test]
fn an_evlr_claiming_exabytes_is_refused_before_any_allocation() {
    // Found by the `las` fuzz target: las-rs sized the EVLR's buffer by its u64 length,
    // and the allocation aborted the process.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("evlr.las");
    let mut b = Builder::from(las::Version::new(1, 4));
    b.point_format = las::point::Format::new(6).unwrap();
    b.evlrs.push(las::Vlr {
        user_id: "patchdict".into(),
        record_id: 1,
        description: "test".into(),
        data: vec![7; 100],
    });
    let mut w = Writer::from_path(&src, b.into_header().unwrap()).unwrap();
    w.write_point(Point {
        gps_time: Some(0.0),
        ..Default::default()
    })
    .unwrap();
    w.close().unwrap();
    let (code, _, err) = patchdict(&["info", "--verify"], &src);
    assert_eq!(code, 0, "{err}");
    let huge = patched(dir.path(), &src, "huge.las", |b| {
        // LAS 1.4 header: start of the first EVLR (u64) at byte 235; the EVLR's length
        // (u64) 20 bytes into it.
        let start = u64::from_le_bytes(b[235..243].try_into().unwrap()) as usize;
        b[start + 20..start + 28].copy_from_slice(&0x7365_7473_3120_5352u64.to_le_bytes());
    });
    for cmd in [&["info"][..], &["info", "--verify"]] {
        expect_input_error(&huge, cmd, "EVLR claims 8315180325103752018 bytes");
    }
}

/// Runs patchdict with `args`, returning (exit code, stderr).
fn run_args(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn ascii_ply(path: &Path, points: &[[&str; 3]]) {
    let mut text = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    );
    for p in points {
        text.push_str(&format!("{} {} {}\n", p[0], p[1], p[2]));
    }
    std::fs::write(path, text).unwrap();
}

/// Every float in every row of the shards in `dir`, which must all be finite.
fn all_finite(dir: &Path) -> usize {
    use arrow_array::{Array, Float32Array, Float64Array};
    let mut rows = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "parquet") {
            continue;
        }
        let f = std::fs::File::open(&p).unwrap();
        let r = parquet::arrow::arrow_reader::ParquetRecordBatchReader::try_new(f, 1024).unwrap();
        for b in r {
            let b = b.unwrap();
            rows += b.num_rows();
            for c in b.columns() {
                let c = match c.as_any().downcast_ref::<arrow_array::FixedSizeListArray>() {
                    Some(l) => l.values().clone(),
                    None => c.clone(),
                };
                if let Some(v) = c.as_any().downcast_ref::<Float32Array>() {
                    assert!(v.values().iter().all(|x| x.is_finite()), "{}", p.display());
                }
                if let Some(v) = c.as_any().downcast_ref::<Float64Array>() {
                    assert!(v.values().iter().all(|x| x.is_finite()), "{}", p.display());
                }
            }
        }
    }
    rows
}

#[test]
fn degenerate_clouds_behave_as_documented() {
    // RELIABILITY.md, "Numbers": what each degenerate input gives, stage by stage.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let grid: Vec<[String; 3]> = (0..20)
        .flat_map(|i| (0..20).map(move |j| [i.to_string(), j.to_string(), "0".to_string()]))
        .collect();
    let dup: Vec<[&str; 3]> = grid
        .iter()
        .flat_map(|p| {
            let q = [p[0].as_str(), p[1].as_str(), p[2].as_str()];
            [q, q]
        })
        .collect();
    let cases: Vec<(&str, Vec<[&str; 3]>, u64, u64)> = vec![
        // (name, points, points tiled, dropped)
        (
            "nonfinite",
            vec![
                ["0", "0", "0"],
                ["nan", "1", "1"],
                ["2", "inf", "2"],
                ["1", "-inf", "1"],
                ["1", "1", "1"],
            ],
            2,
            3,
        ),
        ("identical", vec![["1", "2", "3"]; 200], 200, 0),
        ("single", vec![["5", "5", "5"]], 1, 0),
        ("duplicates", dup, 800, 0),
        ("empty", vec![], 0, 0),
    ];
    for (name, points, tiled, dropped) in cases {
        let ply = d.join(format!("{name}.ply"));
        ascii_ply(&ply, &points);
        let (code, err) = run_args(&["info", "--verify", ply.to_str().unwrap()]);
        assert_eq!(code, 0, "{name}: {err}");
        for normalize in ["none", "unit"] {
            let tiles = d.join(format!("t-{name}-{normalize}"));
            let (code, err) = run_args(&[
                "tile",
                ply.to_str().unwrap(),
                "--out",
                tiles.to_str().unwrap(),
                "--halo",
                "0.5",
                "--normalize",
                normalize,
                "--quiet",
            ]);
            assert_eq!(code, 0, "{name} {normalize}: {err}");
            let m: serde_json::Value =
                serde_json::from_slice(&std::fs::read(tiles.join("manifest.json")).unwrap())
                    .unwrap();
            assert_eq!(m["points"], tiled, "{name}");
            assert_eq!(m["dropped"], dropped, "{name}");
            assert_eq!(m["tiles"].as_array().unwrap().len(), usize::from(tiled > 0));
            if normalize == "unit" {
                // A zero extent (one point, identical points, none) keeps scale 1.
                let scale = m["normalize"]["scale"].as_f64().unwrap();
                assert!(scale.is_finite() && scale > 0.0, "{name}: {scale}");
            }
            // Patches: finite rows, or none; an empty tiling is a complete, empty folder.
            let patches = d.join(format!("p-{name}-{normalize}"));
            let (code, err) = run_args(&[
                "patches",
                tiles.to_str().unwrap(),
                "--out",
                patches.to_str().unwrap(),
                "--radius",
                "0.5",
                "--quiet",
            ]);
            assert_eq!(code, 0, "{name} {normalize}: {err}");
            let pm: serde_json::Value =
                serde_json::from_slice(&std::fs::read(patches.join("_manifest.json")).unwrap())
                    .unwrap();
            assert_eq!(pm["complete"], true);
            let rows = all_finite(&patches);
            assert_eq!(pm["totals"]["rows"], rows as u64, "{name}");
            // Training on too few (or zero) signals is refused with the reason.
            let (code, err) = run_args(&[
                "train",
                patches.to_str().unwrap(),
                "--out",
                d.join(format!("m-{name}-{normalize}")).to_str().unwrap(),
                "--atoms",
                "4",
                "--sparsity",
                "1",
                "--quiet",
            ]);
            assert_eq!(code, 2, "{name}: {err}");
            assert!(
                err.starts_with("error: ") && !err.contains("panicked"),
                "{err}"
            );
        }
    }
}

#[test]
fn counts_and_chunk_sizes_that_would_overflow_or_exhaust_memory_are_refused() {
    // Found by the mutation corpus: a LAS 1.4 count near 2⁶⁴ overflowed las-rs's
    // end-of-points arithmetic (a panic), and a flipped high byte of the laszip VLR's
    // chunk size had the LAZ decoder zero-fill 3.9 GB.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.las");
    write_las(&src, 100, (1, 4), 6);
    for count in [1u64 << 63, u64::MAX] {
        let f = patched(dir.path(), &src, &format!("c{count}.las"), |b| {
            b[107..111].copy_from_slice(&0u32.to_le_bytes());
            b[247..255].copy_from_slice(&count.to_le_bytes());
        });
        expect_input_error(&f, &["info"], "more than any file can hold");
    }
    let laz = dir.path().join("ok.laz");
    write_las(&laz, 1000, (1, 2), 3);
    let (code, _, err) = patchdict(&["info", "--verify"], &laz);
    assert_eq!(code, 0, "{err}");
    let huge = patched(dir.path(), &laz, "chunk.laz", |b| {
        let at = b
            .windows(14)
            .position(|w| w == b"laszip encoded")
            .expect("laszip VLR");
        // VLR header: reserved (2), user id (16), record id, length, description (32);
        // the chunk size is 12 bytes into the data.
        let data = at - 2 + 54;
        b[data + 12..data + 16].copy_from_slice(&0x1000_0000u32.to_le_bytes());
    });
    let out = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(["info", "--verify"])
        .arg(&huge)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("chunk size of 268435456 points"), "{err}");
}

#[test]
fn damaged_laz_chunk_tables_are_refused_without_a_panic() {
    // Found by the `las` fuzz target: a chunk table entry decoding to ~2⁶⁴ bytes made the
    // LAZ decoder's buffer resize panic (caught, but only after the panic message).
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.laz");
    write_las(&src, 120_000, (1, 2), 3);
    let bytes = std::fs::read(&src).unwrap();
    let data = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
    let table = i64::from_le_bytes(bytes[data..data + 8].try_into().unwrap()) as usize;
    let mut refused = 0;
    // The table: version (4), chunk count (4), then arithmetic-coded byte counts.
    for at in table + 8..(table + 16).min(bytes.len()) {
        for v in [0x00u8, 0x7F, 0x80, 0xFF] {
            let f = patched(dir.path(), &src, &format!("t{at}-{v}.laz"), |b| b[at] = v);
            let (code, _, err) = patchdict(&["info", "--verify"], &f);
            assert!(
                code == 0 || code == 2,
                "byte {at} = {v}: exit {code}: {err}"
            );
            assert!(!err.contains("panicked"), "byte {at} = {v}: {err}");
            refused += usize::from(err.contains("the table is damaged"));
        }
    }
    assert!(refused > 0, "no variant reached the chunk-table check");
    // Found by the fuzz target too: a chunk count of ~2³¹ made the decoder reserve 32 GB for
    // the table, also when the table is found through the file's last 8 bytes.
    let huge = patched(dir.path(), &src, "count.laz", |b| {
        b[table + 4..table + 8].copy_from_slice(&0x7FFF_FFF0u32.to_le_bytes())
    });
    expect_input_error(&huge, &["info"], "chunks, more than a file of");
    let moved = patched(dir.path(), &src, "moved.laz", |b| {
        // The data-start offset cleared: the decoder looks at the last 8 bytes instead.
        b[data..data + 8].copy_from_slice(&(-1i64).to_le_bytes());
        let n = b.len();
        b[n - 8..].copy_from_slice(&(table as i64).to_le_bytes());
        b[table + 4..table + 8].copy_from_slice(&0x7FFF_FFF0u32.to_le_bytes());
    });
    expect_input_error(&moved, &["info"], "chunks, more than a file of");
}

#[test]
fn a_layer_size_past_its_chunk_is_refused_before_the_decoder_fills_it() {
    // Found by the `las` fuzz target: the LAZ decoder zero-fills each layer's claimed size
    // (LAS 1.4 point formats 6-10) before reading it; 2.2 GB for a damaged small file.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ok.laz");
    write_las(&src, 5000, (1, 4), 6);
    let (code, _, err) = patchdict(&["info", "--verify"], &src);
    assert_eq!(code, 0, "{err}");
    let f = patched(dir.path(), &src, "layer.laz", |b| {
        let data = u32::from_le_bytes(b[96..100].try_into().unwrap()) as usize;
        // Chunk 0: after the chunk-table offset, the first point raw (30 bytes) and the
        // u32 point count come the nine u32 layer sizes of Point14; the z layer's is second.
        let z = data + 8 + 30 + 4 + 4;
        b[z..z + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    });
    expect_input_error(&f, &["info", "--verify"], "the chunk is damaged");
}

/// Two small Polars files, 40 rows of a `coeffs` column of 16 written by Polars 1.x with
/// `write_parquet(compression="uncompressed")`: `tests/data/polars-list-40x16-uncompressed`
/// (`List(Float32)`) and `polars-array-40x16-uncompressed` (`Array(Float32, 16)`), the small
/// siblings of what `tests/python/foreign_signals.py` writes. Each byte below, changed as
/// given, made `train` or `encode` panic; the foreign Parquet mutants of `tests/mutants.rs`
/// found them. Both commands must now refuse the file by name with what is wrong:
///
/// - list bytes 44 and 45, in the first page's repetition levels: an overlong run-length
///   header, on which the parquet crate's level decoder overflowed a shift
///   (`BitReader::get_vlq_int`, release builds too);
/// - array byte 2892, in the footer: a panic in the parquet crate's metadata;
/// - array byte 3165, in the embedded Arrow schema: a fixed-size list of negative length,
///   which became a huge dimension and overflowed `train`'s memory plan.
///
/// And four inputs from the `signals` fuzz target (1.1–4.9 KiB), one for each place the
/// parquet crate panicked: `fuzz-v2-page-without-v2-header` and
/// `fuzz-v1-page-without-v1-header` (page headers whose typed part is missing: the crate
/// unwrapped a `None`), and `fuzz-negative-chunk-range-direct` and `-arrow` (a column
/// chunk of negative start or length, reached by the direct decoder and by the Arrow path).
#[test]
fn corrupt_polars_files_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let list = data.join("polars-list-40x16-uncompressed.parquet");
    let array = data.join("polars-array-40x16-uncompressed.parquet");
    let model = dir.path().join("model");
    let (code, _, err) = patchdict(
        &[
            "train",
            "--out",
            model.to_str().unwrap(),
            "--atoms",
            "4",
            "--sparsity",
            "2",
            "--epochs",
            "1",
            "--quiet",
        ],
        &list,
    );
    assert_eq!(code, 0, "the unmodified file trains: {err}");
    let edits: [(&Path, usize, u8, &str); 6] = [
        (&list, 44, 0x00, "corrupt"),
        (&list, 44, 0x21, "corrupt"),
        (&list, 45, 0x90, "corrupt"),
        (&list, 45, 0xff, "corrupt"),
        (&array, 2892, 0x73, "corrupt"),
        (&array, 3165, 0x73, "fixed-size list of length -"),
    ];
    let mut cases: Vec<(PathBuf, &str)> = edits
        .iter()
        .enumerate()
        .map(|(i, &(src, at, v, needle))| {
            let name = format!("case-{i}.parquet");
            (patched(dir.path(), src, &name, |b| b[at] = v), needle)
        })
        .collect();
    // The fuzz target's inputs, as found.
    cases.extend(
        [
            "fuzz-v2-page-without-v2-header",
            "fuzz-v1-page-without-v1-header",
            "fuzz-negative-chunk-range-direct",
            "fuzz-negative-chunk-range-arrow",
        ]
        .iter()
        .map(|f| (data.join(format!("{f}.parquet")), "cannot decode")),
    );
    for (i, (bad, needle)) in cases.iter().enumerate() {
        let out = dir.path().join(format!("m-{i}"));
        expect_input_error(
            bad,
            &[
                "train",
                "--out",
                out.to_str().unwrap(),
                "--atoms",
                "4",
                "--sparsity",
                "2",
                "--quiet",
            ],
            needle,
        );
        let codes = dir.path().join(format!("c-{i}"));
        expect_input_error(
            bad,
            &[
                "encode",
                "--model",
                model.to_str().unwrap(),
                "--out",
                codes.to_str().unwrap(),
                "--quiet",
            ],
            needle,
        );
    }
}
