//! End-to-end over the real third-party files in `$PATCHDICT_REAL_DATA` (default
//! `../shared/data/real`). Files the folder's README marks MALFORMED must fail `info
//! --verify` with exit code 2 and a message naming the file; every other file must read in
//! full, with the header's point count and (for LAS) within the header's bounds.
//!
//! When the folder is absent the tests say so and pass, unless
//! `PATCHDICT_REQUIRE_REAL_DATA=1` (as `.ci/run` sets), which makes that a failure.

use patchdict::points::{open, PointChunk};
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

fn data_dir() -> Option<PathBuf> {
    common::real_data()
}

/// The file names in the README's tables whose row says MALFORMED.
fn malformed(dir: &Path) -> Vec<String> {
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    readme
        .lines()
        .filter(|l| l.starts_with("| ") && l.contains("MALFORMED"))
        .filter_map(|l| l.split('|').nth(1).map(|c| c.trim().to_string()))
        .collect()
}

fn scans(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            matches!(
                p.extension().and_then(|e| e.to_str()),
                Some("las" | "laz" | "ply")
            )
        })
        .collect();
    v.sort();
    v
}

fn info(args: &[&str], file: &Path) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args)
        .arg(file)
        .output()
        .unwrap();
    let json = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.code().unwrap_or(-1),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn every_real_file_reads_or_fails_cleanly() {
    let Some(dir) = data_dir() else { return };
    let bad = malformed(&dir);
    assert!(bad.len() >= 2, "README lists MALFORMED files: {bad:?}");
    let files = scans(&dir);
    assert!(
        files.len() >= 20,
        "expected the shared set, found {}",
        files.len()
    );
    for f in &files {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        let (code, json, stderr) = info(&["info", "--json", "--verify"], f);
        if bad.contains(&name) {
            assert_eq!(code, 2, "{name}: MALFORMED must exit 2, stderr: {stderr}");
            assert!(
                stderr.starts_with("error: ") && stderr.contains(&name),
                "{name}: the error must name the file: {stderr}"
            );
            continue;
        }
        assert_eq!(code, 0, "{name}: {stderr}");
        let claimed = json["points"].as_u64().unwrap();
        assert_eq!(json["points_read"].as_u64(), Some(claimed), "{name}");
        assert_eq!(json["dropped"].as_u64(), Some(0), "{name}");
        assert!(
            json["version"].is_string() && json["has_normals"].is_boolean(),
            "{name}"
        );
        if json["format"] != "ply" {
            let scale: Vec<f64> = serde_json::from_value(json["scale"].clone()).unwrap();
            for (axis, s) in scale.iter().enumerate() {
                let hmin = json["bounds"]["min"][axis].as_f64().unwrap();
                let hmax = json["bounds"]["max"][axis].as_f64().unwrap();
                let amin = json["actual_bounds"]["min"][axis].as_f64().unwrap();
                let amax = json["actual_bounds"]["max"][axis].as_f64().unwrap();
                // The header stores bounds as doubles; points are integers times the scale.
                let tol = s.abs() + 1e-9 * hmax.abs().max(1.0);
                assert!(
                    amin >= hmin - tol && amax <= hmax + tol,
                    "{name} axis {axis}: points span [{amin}, {amax}], header [{hmin}, {hmax}]"
                );
            }
        }
    }
}

#[test]
fn header_only_info_succeeds_on_a_truncated_file_with_a_sound_header() {
    let Some(dir) = data_dir() else { return };
    let f = dir.join("1.2-with-color-clipped.las");
    let (code, json, stderr) = info(&["info", "--json"], &f);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(json["points"].as_u64(), Some(1065));
    let (code, _, stderr) = info(&["info", "--verify"], &f);
    assert_eq!(code, 2);
    assert!(stderr.contains("read 1064 of the 1065 points"), "{stderr}");
}

fn all_points(path: &Path) -> PointChunk {
    let mut r = open(path).unwrap();
    let (mut all, mut c) = (PointChunk::default(), PointChunk::default());
    while r.read_chunk(&mut c).unwrap() > 0 {
        all.append(&c);
    }
    all
}

#[test]
fn simple_las_and_simple_laz_give_identical_points() {
    let Some(dir) = data_dir() else { return };
    let las = all_points(&dir.join("simple.las"));
    let laz = all_points(&dir.join("simple.laz"));
    assert_eq!(las.len(), 1065);
    assert_eq!(las, laz);
}

#[test]
fn crs_comes_from_wkt_or_geotiff_keys() {
    let Some(dir) = data_dir() else { return };
    let crs = |f: &str| open(&dir.join(f)).unwrap().info().crs.clone();
    assert_eq!(crs("epsg_4326.las").as_deref(), Some("EPSG:4326"));
    assert!(crs("test1_4.las").unwrap().starts_with("PROJCS["));
    assert!(crs("1_4_w_evlr.laz").unwrap().contains("New Mexico"));
    assert_eq!(crs("simple.las"), None);
    let evlr = open(&dir.join("1_4_w_evlr.laz")).unwrap();
    assert!(evlr
        .info()
        .vlrs
        .iter()
        .any(|v| v.extended && v.record_id == 42));
    let eb = open(&dir.join("extrabytes.las")).unwrap();
    assert_eq!(
        eb.info().extra_bytes.len(),
        5,
        "{:?}",
        eb.info().extra_bytes
    );
}

#[test]
fn meshes_without_normals_get_unit_normals_from_faces() {
    let Some(dir) = data_dir() else { return };
    // A vertex that no face with area touches gets a zero normal. The counts of vertices with
    // a non-zero area sum were computed independently (Python over the face lists):
    // Laurana50k references 25,126 of its 27,861 vertices; bunny references 8,146 of 8,171,
    // 22 of them only through zero-area faces.
    for (name, with_area) in [
        ("bunny.ply", 8124),
        ("screwdriver.ply", 6789),
        ("Laurana50k.ply", 25126),
    ] {
        let mut r = open(&dir.join(name)).unwrap();
        assert!(r.info().ply.as_ref().unwrap().normals_from_faces, "{name}");
        let mut c = PointChunk::default();
        let mut unit = 0usize;
        while r.read_chunk(&mut c).unwrap() > 0 {
            for i in 0..c.len() {
                let l = (c.nx[i].powi(2) + c.ny[i].powi(2) + c.nz[i].powi(2)).sqrt();
                assert!(
                    l == 0.0 || (l - 1.0).abs() < 1e-5,
                    "{name}: vertex normal of length {l}"
                );
                unit += usize::from(l > 0.0);
            }
        }
        assert_eq!(unit, with_area, "{name}");
    }
}

#[test]
fn convert_writes_readable_parquet_with_metadata_and_leaves_no_temp() {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let Some(dir) = data_dir() else { return };
    let work = tempfile::tempdir().unwrap();
    for (name, n) in [("autzen_trim.laz", 110_000i64), ("featuretype.ply", 5096)] {
        let out = work.path().join(format!("{name}.parquet"));
        let status = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(["convert", "--quiet"])
            .arg(dir.join(name))
            .arg("--out")
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success(), "{name}");
        let reader = SerializedFileReader::new(std::fs::File::open(&out).unwrap()).unwrap();
        let meta = reader.metadata().file_metadata();
        assert_eq!(meta.num_rows(), n, "{name}");
        let kv = meta.key_value_metadata().unwrap();
        let get = |k: &str| kv.iter().find(|e| e.key == k).and_then(|e| e.value.clone());
        assert!(get("patchdict.source").unwrap().ends_with(name));
        let cols: Vec<String> = meta
            .schema_descr()
            .columns()
            .iter()
            .map(|c| c.name().to_string())
            .collect();
        if name.ends_with(".laz") {
            assert_eq!(get("patchdict.format").as_deref(), Some("laz"));
            assert!(get("patchdict.crs").unwrap().starts_with("PROJCS"));
            assert_eq!(
                cols,
                [
                    "x",
                    "y",
                    "z",
                    "intensity",
                    "classification",
                    "red",
                    "green",
                    "blue"
                ]
            );
            assert!(reader.metadata().num_row_groups() >= 1);
        } else {
            assert_eq!(cols, ["x", "y", "z", "nx", "ny", "nz"]);
        }
    }
    // A failed conversion leaves nothing behind.
    let out = work.path().join("bad.parquet");
    let status = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .arg("convert")
        .arg(dir.join("1.2-with-color-clipped.las"))
        .args(["--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert_eq!(status.code(), Some(2));
    let left: Vec<_> = std::fs::read_dir(work.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left.len(), 2, "{left:?}");
}

/// `tile` on every real file: sound ones tile every valid point into exactly one core
/// (checked by source index) with verified tiles; broken ones fail with exit 2, naming the
/// file, and leave no manifest.
#[test]
fn every_real_file_tiles_conserving_points_or_fails_cleanly() {
    let Some(dir) = data_dir() else { return };
    let bad = malformed(&dir);
    let tmp = tempfile::tempdir().unwrap();
    for (n, path) in scans(&dir).into_iter().enumerate() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let out = tmp.path().join(format!("t{n}"));
        let run = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(["tile", "--quiet", "--normalize", "unit", "--halo", "0.05"])
            .args(["--tile-size", "0.5", "--out"])
            .arg(&out)
            .arg(&path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!err.contains("panicked"), "{name}: {err}");
        if bad.contains(&name) {
            assert_eq!(run.status.code(), Some(2), "{name} is MALFORMED: {err}");
            assert!(err.contains(&name), "{name}: {err}");
            assert!(!out.join("manifest.json").exists(), "{name}");
            continue;
        }
        assert!(run.status.success(), "{name}: {err}");
        let mut reader = open(&path).unwrap();
        let mut chunk = PointChunk::default();
        while reader.read_chunk(&mut chunk).unwrap() > 0 {}
        let valid = reader.points_read() - reader.dropped();
        let m = patchdict::tiles::manifest::Manifest::read(&out.join("manifest.json")).unwrap();
        assert_eq!(m.points, valid, "{name}");
        assert_eq!(m.dropped, reader.dropped(), "{name}");
        let mut seen = std::collections::HashSet::new();
        for t in &m.tiles {
            let f = patchdict::tiles::format::TileFile::open(&out.join(&t.file)).unwrap();
            f.verify().unwrap();
            for i in 0..t.core as usize {
                assert!(seen.insert(f.source(i)), "{name}: point in two cores");
                let p = f.point(i);
                assert!(p.iter().all(|v| v.abs() <= 1.0 + 1e-9), "{name}: {p:?}");
            }
        }
        assert_eq!(seen.len() as u64, valid, "{name}");
        assert_eq!(m.normals, reader.info().attributes.normals, "{name}");
    }
}

/// `patches` on every sound real file (unitized, one tile, R = 0.1): it succeeds, and
/// every patch's coefficients and fit are finite.
#[test]
fn every_sound_real_file_gives_patches() {
    let Some(dir) = data_dir() else { return };
    let bad = malformed(&dir);
    let tmp = tempfile::tempdir().unwrap();
    for (n, path) in scans(&dir).into_iter().enumerate() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if bad.contains(&name) {
            continue;
        }
        let tiles = tmp.path().join(format!("t{n}"));
        let out = tmp.path().join(format!("p{n}"));
        let run = |args: &[&std::ffi::OsStr]| {
            let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
                .args(args)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&o.stderr).into_owned();
            assert!(
                o.status.success() && !err.contains("panicked"),
                "{name}: {err}"
            );
            String::from_utf8_lossy(&o.stdout).into_owned()
        };
        run(&[
            "tile".as_ref(),
            path.as_os_str(),
            "--out".as_ref(),
            tiles.as_os_str(),
            "--normalize".as_ref(),
            "unit".as_ref(),
            "--halo".as_ref(),
            "1".as_ref(),
            "--tile-size".as_ref(),
            "2.1".as_ref(),
            "--quiet".as_ref(),
        ]);
        let json = run(&[
            "patches".as_ref(),
            tiles.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--radius".as_ref(),
            "0.1".as_ref(),
            "--quiet".as_ref(),
            "--json".as_ref(),
        ]);
        let s: serde_json::Value = serde_json::from_str(&json).unwrap();
        let points = s["totals"]["points"].as_u64().unwrap();
        let patches = s["totals"]["patches"].as_u64().unwrap();
        assert!(
            points == 0 || patches > 0,
            "{name}: {points} points, no patch"
        );
        for f in std::fs::read_dir(&out).unwrap() {
            let p = f.unwrap().path();
            if p.extension().is_some_and(|e| e == "parquet") {
                let file = std::fs::File::open(&p).unwrap();
                let reader =
                    parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
                        .unwrap()
                        .build()
                        .unwrap();
                for b in reader {
                    let b = b.unwrap();
                    let c = b.column_by_name("coeffs").unwrap();
                    let c = c
                        .as_any()
                        .downcast_ref::<arrow_array::FixedSizeListArray>()
                        .unwrap();
                    let v = c
                        .values()
                        .as_any()
                        .downcast_ref::<arrow_array::Float32Array>()
                        .unwrap();
                    assert!(
                        v.values().iter().all(|x| x.is_finite()),
                        "{name}: non-finite coefficient"
                    );
                }
            }
        }
        // Train a small dictionary on the file's patches and code them back.
        let rows = s["totals"]["rows"].as_u64().unwrap();
        let model = tmp.path().join(format!("m{n}"));
        let train = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .arg("train")
            .arg(&out)
            .arg("--out")
            .arg(&model)
            .args(["--atoms", "8", "--sparsity", "2", "--quiet", "--json"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&train.stderr).into_owned();
        assert!(!err.contains("panicked"), "{name}: {err}");
        if rows < 64 {
            // Too few patches may be refused, but only cleanly.
            assert!(
                train.status.success() || train.status.code() == Some(2),
                "{name}: {err}"
            );
            if !train.status.success() {
                continue;
            }
        }
        assert!(
            train.status.success(),
            "{name}: train on {rows} rows: {err}"
        );
        let (k, dim, d) = patchdict::dict::output::read_npy(&model.join("dictionary.npy")).unwrap();
        assert_eq!((k, dim), (8, 256), "{name}");
        assert!(d.iter().all(|v| v.is_finite()), "{name}: non-finite atom");
        let codes = tmp.path().join(format!("c{n}"));
        let json = run(&[
            "encode".as_ref(),
            out.as_os_str(),
            "--model".as_ref(),
            model.as_os_str(),
            "--out".as_ref(),
            codes.as_os_str(),
            "--quiet".as_ref(),
            "--json".as_ref(),
        ]);
        let e: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(e["rows"].as_u64(), Some(rows), "{name}: every patch coded");
        assert_eq!(
            e["patch_id"].as_bool(),
            Some(true),
            "{name}: patch_id copied"
        );
    }
}

/// `--radius auto` on `autzen_trim.laz`, tiled as the README's tour tiles it (halo 66.2):
/// issue 14 asks for a median support of at least 50 points. Measured: R = 9.73, median
/// support 62 (target 64).
#[test]
fn radius_auto_on_autzen_gives_a_median_support_of_at_least_50() {
    let Some(dir) = data_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let (tiles, out) = (tmp.path().join("t"), tmp.path().join("p"));
    let laz = dir.join("autzen_trim.laz");
    let t = common::s(&tiles);
    common::ok(&["tile", common::s(&laz), "--out", t, "--halo", "66.2", "-q"]);
    let json = common::ok(&[
        "patches",
        t,
        "--out",
        common::s(&out),
        "--radius",
        "auto",
        "--json",
    ]);
    let s: serde_json::Value = serde_json::from_str(&json).unwrap();
    let sizes = s["totals"]["support_sizes"].as_object().unwrap();
    let mut sizes: Vec<(u64, u64)> = sizes
        .iter()
        .map(|(k, v)| (k.parse().unwrap(), v.as_u64().unwrap()))
        .collect();
    sizes.sort_unstable();
    let n: u64 = sizes.iter().map(|x| x.1).sum();
    let mut seen = 0;
    let median = sizes
        .iter()
        .find(|x| {
            seen += x.1;
            2 * seen >= n
        })
        .unwrap()
        .0;
    let r = s["radius"].as_f64().unwrap();
    eprintln!("autzen_trim.laz, --radius auto: R = {r}, median support {median}");
    assert!(median >= 50, "R = {r}: median support {median}");
    assert!(r > 0.0 && 2.0 * r + 7.0 * 0.66 * r <= 66.2, "R = {r}");
}

#[test]
fn convert_bounds_keeps_exactly_the_points_in_the_box() {
    let Some(dir) = data_dir() else { return };
    let file = dir.join("autzen_trim.laz");
    let all = all_points(&file);
    // A box over the middle of the scan, and one with a z range too.
    let (x0, x1) = (636_400.0, 636_800.0);
    let (y0, y1) = (849_100.0, 849_300.0);
    let tmp = tempfile::tempdir().unwrap();
    for (bounds, zr) in [
        (format!("{x0},{y0},{x1},{y1}"), None),
        (format!("{x0},{y0},{x1},{y1},420,440"), Some((420.0, 440.0))),
    ] {
        let out = tmp.path().join("w.parquet");
        let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(["convert", file.to_str().unwrap(), "--out"])
            .arg(&out)
            .args(["--bounds", &bounds, "--quiet"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let want: Vec<[f64; 3]> = (0..all.x.len())
            .map(|i| [all.x[i], all.y[i], all.z[i]])
            .filter(|p| {
                x0 <= p[0]
                    && p[0] <= x1
                    && y0 <= p[1]
                    && p[1] <= y1
                    && zr.is_none_or(|(a, b)| a <= p[2] && p[2] <= b)
            })
            .collect();
        let mut got = Vec::new();
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
            std::fs::File::open(&out).unwrap(),
        )
        .unwrap()
        .build()
        .unwrap();
        for b in reader {
            let b = b.unwrap();
            let c = |n: &str| {
                b.column_by_name(n)
                    .unwrap()
                    .as_any()
                    .downcast_ref::<arrow_array::Float64Array>()
                    .unwrap()
                    .clone()
            };
            let (x, y, z) = (c("x"), c("y"), c("z"));
            got.extend((0..b.num_rows()).map(|i| [x.value(i), y.value(i), z.value(i)]));
        }
        assert!(
            want.len() > 1000 && want.len() < all.x.len() / 2,
            "{}",
            want.len()
        );
        assert_eq!(
            got, want,
            "--bounds {bounds}: the points in the box, in file order"
        );
    }
    // Malformed boxes are usage errors naming the flag, for convert and tile alike.
    for bad in ["1,2,3", "2,0,1,1", "0,0,1,1,5,4", "0,x,1,1"] {
        for (command, out, extra) in [
            ("convert", tmp.path().join("bad.parquet"), None),
            ("tile", tmp.path().join("bad-tiles"), Some(["--halo", "1"])),
        ] {
            let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
                .args([command, file.to_str().unwrap(), "--out"])
                .arg(&out)
                .args(extra.iter().flatten())
                .args(["--bounds", bad])
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{command} {bad}: {err}");
            assert!(err.contains("--bounds"), "{command} {bad}: {err}");
            assert!(!out.exists(), "{command} {bad}");
        }
    }
}

/// Reads `path` through `window`: each point as (file index, x, y, z), and the COPC stats.
fn windowed(
    path: &Path,
    window: patchdict::points::window::Window,
) -> (
    Vec<(u64, [f64; 3])>,
    Option<patchdict::points::CopcWindowRead>,
) {
    let opts = patchdict::points::ReadOptions {
        window: Some(window),
        chunk_points: 3000,
        ..Default::default()
    };
    let mut r = patchdict::points::open_with(path, &opts).unwrap();
    let (mut out, mut c) = (Vec::new(), PointChunk::default());
    while r.read_chunk(&mut c).unwrap() > 0 {
        let (first, kept) = r.last_chunk_positions();
        for i in 0..c.len() {
            let at = kept.get(i).map_or(i as u64, |&k| u64::from(k));
            out.push((first + at, [c.x[i], c.y[i], c.z[i]]));
        }
    }
    assert_eq!(r.points_read(), r.info().points);
    assert_eq!(
        r.outside() + out.len() as u64 + r.dropped(),
        r.info().points
    );
    (out, r.copc_read())
}

#[test]
fn copc_window_reads_decode_only_some_nodes_and_equal_whole_file_reads() {
    let Some(dir) = data_dir() else { return };
    let src = dir.join("autzen_trim.laz");
    let tmp = tempfile::tempdir().unwrap();
    let copc = tmp.path().join("autzen.copc.laz");
    datasets_tools::write_copc(
        &src,
        &copc,
        &datasets_tools::copc::CopcParams {
            depth: 5,
            max_node_points: Some(2000),
        },
    )
    .unwrap();
    let all = all_points(&copc);
    let info = open(&copc).unwrap().info().clone();
    let (b, c) = (info.bounds.unwrap(), info.copc.clone().unwrap());
    assert!(c.nodes > 50, "{c:?}");
    let mut r = 0x5eed_u64;
    let mut unit = || {
        r = r
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (r >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut skipped_some = 0;
    for k in 0..16 {
        let side: f64 = [0.05, 0.1, 0.3, 1.2][k % 4];
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        for a in 0..3 {
            let span = b.max[a] - b.min[a];
            lo[a] = b.min[a] + unit() * span * (1.0 - side.min(1.0)) - 0.004;
            hi[a] = lo[a] + span * side;
        }
        let text = if k % 3 == 0 {
            format!(
                "{},{},{},{},{},{}",
                lo[0], lo[1], hi[0], hi[1], lo[2], hi[2]
            )
        } else {
            format!("{},{},{},{}", lo[0], lo[1], hi[0], hi[1])
        };
        let w: patchdict::points::window::Window = text.parse().unwrap();
        let (got, stats) = windowed(&copc, w);
        let stats = stats.expect("a window read of a COPC file reports its nodes");
        // The same points, at the same file indices, as the whole file's read filtered
        // through the same box on the grid.
        let g = w.on_grid(info.scale.unwrap(), info.offset.unwrap());
        let want: Vec<(u64, [f64; 3])> = (0..all.x.len())
            .map(|i| (i as u64, [all.x[i], all.y[i], all.z[i]]))
            .filter(|(_, p)| g.contains(p[0], p[1], p[2]))
            .collect();
        assert_eq!(got, want, "--bounds {text}");
        // And the same points as the source LAZ read through the box (no COPC there).
        let (mut laz, none) = windowed(&src, w);
        assert!(none.is_none());
        let key = |p: &[f64; 3]| p.map(f64::to_bits);
        let mut a: Vec<_> = got.iter().map(|(_, p)| key(p)).collect();
        laz.sort_by_key(|(_, p)| key(p));
        a.sort();
        assert_eq!(a, laz.iter().map(|(_, p)| key(p)).collect::<Vec<_>>());
        assert_eq!(stats.nodes, c.nodes);
        assert!(stats.nodes_read <= stats.nodes && stats.bytes_read <= stats.bytes);
        skipped_some += usize::from(stats.nodes_read < stats.nodes);
        eprintln!(
            "--bounds {text}: {} points, {} of {} nodes read",
            got.len(),
            stats.nodes_read,
            stats.nodes
        );
    }
    assert!(
        skipped_some >= 10,
        "{skipped_some} of 16 windows skipped nodes"
    );
}
