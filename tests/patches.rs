//! `patchdict patches` end to end on generated surfaces: plane and tilted-plane geometry,
//! sphere fits, the 90° rotation symmetry of the coefficient grid, tiling invariance,
//! determinism over threads, resuming after `kill -9`, and bad inputs.

use arrow_array::{
    Array, FixedSizeListArray, Float32Array, Float64Array, RecordBatch, UInt64Array,
};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

mod common;
use common::{ok, s};

fn fails(args: &[&str], needle: &str) {
    common::fails(args, 2, needle);
}

/// An ascii PLY of points, with normals when given.
fn write_ply(path: &Path, pts: &[[f64; 3]], normals: Option<&[[f64; 3]]>) {
    let mut t = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\n",
        pts.len()
    );
    if normals.is_some() {
        t.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    t.push_str("end_header\n");
    for (i, p) in pts.iter().enumerate() {
        t.push_str(&format!("{} {} {}", p[0], p[1], p[2]));
        if let Some(n) = normals {
            t.push_str(&format!(" {} {} {}", n[i][0], n[i][1], n[i][2]));
        }
        t.push('\n');
    }
    std::fs::write(path, t).unwrap();
}

/// A Fibonacci sphere of radius `r`.
fn sphere(n: usize, r: f64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut p = Vec::new();
    let mut nn = Vec::new();
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let rho = (1.0 - z * z).sqrt();
        let t = golden * i as f64;
        let u = [rho * t.cos(), rho * t.sin(), z];
        p.push([r * u[0], r * u[1], r * u[2]]);
        nn.push(u);
    }
    (p, nn)
}

/// A jittered grid on z = a·x + b·y over [0, side)².
fn plane(side: f64, step: f64, a: f64, b: f64) -> Vec<[f64; 3]> {
    let n = (side / step) as usize;
    let mut v = Vec::new();
    let mut seed = 3u64;
    for j in 0..n {
        for i in 0..n {
            seed = patchdict::hash::lcg(seed);
            let jx = (patchdict::hash::unit(seed) - 0.5) * 0.3 * step;
            let x = i as f64 * step + jx;
            let y = j as f64 * step - jx;
            v.push([x, y, a * x + b * y]);
        }
    }
    v
}

struct Rows {
    id: Vec<u64>,
    center: Vec<[f64; 3]>,
    normal: Vec<[f32; 3]>,
    rotation: Vec<f32>,
    rmse: Vec<f32>,
    coeffs: Vec<Vec<f32>>,
}

fn read_rows(dir: &Path) -> Rows {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    files.sort();
    let mut r = Rows {
        id: vec![],
        center: vec![],
        normal: vec![],
        rotation: vec![],
        rmse: vec![],
        coeffs: vec![],
    };
    for f in files {
        let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&f).unwrap())
            .unwrap()
            .build()
            .unwrap();
        for b in reader {
            let b: RecordBatch = b.unwrap();
            let f64c = |n: &str| {
                b.column_by_name(n)
                    .unwrap()
                    .as_any()
                    .downcast_ref::<Float64Array>()
                    .unwrap()
                    .clone()
            };
            let f32c = |n: &str| {
                b.column_by_name(n)
                    .unwrap()
                    .as_any()
                    .downcast_ref::<Float32Array>()
                    .unwrap()
                    .clone()
            };
            let ids = b
                .column_by_name("patch_id")
                .unwrap()
                .as_any()
                .downcast_ref::<UInt64Array>()
                .unwrap()
                .clone();
            let (cx, cy, cz) = (f64c("center_x"), f64c("center_y"), f64c("center_z"));
            let (nx, ny, nz) = (f32c("normal_x"), f32c("normal_y"), f32c("normal_z"));
            let (rot, rmse) = (f32c("rotation_deg"), f32c("fit_rmse"));
            let co = b
                .column_by_name("coeffs")
                .unwrap()
                .as_any()
                .downcast_ref::<FixedSizeListArray>()
                .unwrap()
                .clone();
            for i in 0..b.num_rows() {
                r.id.push(ids.value(i));
                r.center.push([cx.value(i), cy.value(i), cz.value(i)]);
                r.normal.push([nx.value(i), ny.value(i), nz.value(i)]);
                r.rotation.push(rot.value(i));
                r.rmse.push(rmse.value(i));
                let v = co.value(i);
                let v = v.as_any().downcast_ref::<Float32Array>().unwrap();
                r.coeffs.push(v.values().to_vec());
            }
        }
    }
    r
}

#[test]
fn plane_patches_have_zero_signal_and_tilted_normals_are_recovered() {
    let dir = tempfile::tempdir().unwrap();
    for (name, a, b) in [("flat", 0.0, 0.0), ("tilted", 0.3, -0.2)] {
        let ply = dir.path().join(format!("{name}.ply"));
        write_ply(&ply, &plane(6.0, 0.05, a, b), None);
        let tiles = dir.path().join(format!("{name}-t"));
        ok(&[
            "tile",
            s(&ply),
            "--out",
            s(&tiles),
            "--halo",
            "1",
            "--quiet",
        ]);
        let out = dir.path().join(format!("{name}-p"));
        ok(&[
            "patches",
            s(&tiles),
            "--out",
            s(&out),
            "--radius",
            "0.3",
            "--quiet",
        ]);
        let rows = read_rows(&out);
        assert!(rows.id.len() > 50, "{}", rows.id.len());
        let truth = {
            let n: [f64; 3] = [-a, -b, 1.0];
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            n.map(|v| v / l)
        };
        for i in 0..rows.id.len() {
            let n = rows.normal[i].map(f64::from);
            let dot = (n[0] * truth[0] + n[1] * truth[1] + n[2] * truth[2])
                .abs()
                .min(1.0);
            assert!(dot.acos() < 1e-3, "{name}: normal {n:?} vs {truth:?}");
            let worst = rows.coeffs[i].iter().fold(0f32, |m, c| m.max(c.abs()));
            assert!(
                worst < 1e-4,
                "{name}: a plane patch has coefficient {worst}"
            );
        }
    }
}

#[test]
fn sphere_patches_fit_within_one_percent_of_r_and_rotate_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (p, n) = sphere(20_000, 1.0);
    let ply = dir.path().join("s.ply");
    write_ply(&ply, &p, Some(&n));
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&tiles),
        "--halo",
        "1",
        "--quiet",
    ]);
    let out = dir.path().join("p");
    let r = 0.3;
    ok(&[
        "patches",
        s(&tiles),
        "--out",
        s(&out),
        "--radius",
        "0.3",
        "--rotations",
        "4",
        "--quiet",
    ]);
    let rows = read_rows(&out);
    assert_eq!(rows.id.len() % 4, 0);
    for i in 0..rows.id.len() {
        assert!(
            f64::from(rows.rmse[i]) < 0.01 * r,
            "rmse {} ≥ 1% of R",
            rows.rmse[i]
        );
        // Outward normals on a sphere centred at the origin.
        let c = rows.center[i];
        let nn = rows.normal[i].map(f64::from);
        assert!(c[0] * nn[0] + c[1] * nn[1] + c[2] * nn[2] > 0.9);
    }
    // Rotation k+1 is rotation k turned by 90°: c'[(G−1−i)·G + j] = c[j·G + i].
    let g = 16;
    let mut checked = 0;
    for base in (0..rows.id.len()).step_by(4) {
        for k in 0..3 {
            let (a, b) = (&rows.coeffs[base + k], &rows.coeffs[base + k + 1]);
            assert_eq!(rows.rotation[base + k + 1] - rows.rotation[base + k], 90.0);
            for j in 0..g {
                for i in 0..g {
                    let d = (b[(g - 1 - i) * g + j] - a[j * g + i]).abs();
                    assert!(d < 1e-4, "patch {base} rotation {k}: {d}");
                }
            }
            checked += 1;
        }
    }
    assert!(checked > 100);
    // Distinct ids for distinct rows.
    let mut ids = rows.id.clone();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), rows.id.len());
}

#[test]
fn shards_are_geoparquet_with_the_seed_in_input_coordinates() {
    // A sphere far from the origin, tiled with --normalize unit: `center_*` are in [-1, 1],
    // the WKB geometry is back where the scan is.
    let dir = tempfile::tempdir().unwrap();
    let (p, n) = sphere(4000, 5.0);
    let p: Vec<[f64; 3]> = p
        .iter()
        .map(|q| [q[0] + 100.0, q[1] + 200.0, q[2] + 300.0])
        .collect();
    let ply = dir.path().join("s.ply");
    write_ply(&ply, &p, Some(&n));
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&tiles),
        "--normalize",
        "unit",
        "--halo",
        "1",
        "--quiet",
    ]);
    let out = dir.path().join("p");
    ok(&[
        "patches",
        s(&tiles),
        "--out",
        s(&out),
        "--radius",
        "0.5",
        "--quiet",
    ]);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tiles.join("manifest.json")).unwrap()).unwrap();
    let (scale, off) = (
        m["normalize"]["scale"].as_f64().unwrap(),
        [0, 1, 2].map(|k| m["normalize"]["offset"][k].as_f64().unwrap()),
    );
    let shard = out.join("part-00000.parquet");
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&shard).unwrap()).unwrap();
    let kv = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .unwrap()
        .clone();
    let geo: serde_json::Value = serde_json::from_str(
        kv.iter()
            .find(|k| k.key == "geo")
            .unwrap()
            .value
            .as_deref()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(geo["version"], "1.1.0");
    assert_eq!(geo["primary_column"], "geometry");
    let col = &geo["columns"]["geometry"];
    assert_eq!(col["encoding"], "WKB");
    assert_eq!(col["geometry_types"][0], "Point Z");
    // A PLY has no CRS: unknown, written as null (an omitted key would mean lon/lat).
    assert!(col.get("crs").is_some_and(|c| c.is_null()), "{col}");
    let bbox: Vec<f64> = col["bbox"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let mut rows = 0;
    for b in builder.build().unwrap() {
        let b = b.unwrap();
        let g = b
            .column_by_name("geometry")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow_array::BinaryArray>()
            .unwrap()
            .clone();
        let f64c = |n: &str| {
            b.column_by_name(n)
                .unwrap()
                .as_any()
                .downcast_ref::<Float64Array>()
                .unwrap()
                .clone()
        };
        let c = [f64c("center_x"), f64c("center_y"), f64c("center_z")];
        for i in 0..b.num_rows() {
            let w = g.value(i);
            assert_eq!(
                (w.len(), w[0], &w[1..5]),
                (29, 1, &1001u32.to_le_bytes()[..])
            );
            for k in 0..3 {
                let v = f64::from_le_bytes(w[5 + 8 * k..13 + 8 * k].try_into().unwrap());
                let want = c[k].value(i) / scale + off[k];
                assert!((v - want).abs() <= 1e-9 * want.abs(), "{v} vs {want}");
                assert!(
                    v >= bbox[k] && v <= bbox[k + 3],
                    "{v} outside the file bbox {bbox:?}"
                );
            }
            rows += 1;
        }
    }
    assert!(rows > 20, "{rows}");
}

/// Rows keyed by patch id, for comparing runs.
fn by_id(rows: &Rows) -> BTreeMap<u64, ([f64; 3], Vec<f32>)> {
    (0..rows.id.len())
        .map(|i| (rows.id[i], (rows.center[i], rows.coeffs[i].clone())))
        .collect()
}

#[test]
fn rows_do_not_depend_on_the_tiling_or_the_threads() {
    let dir = tempfile::tempdir().unwrap();
    let (p, _) = sphere(12_000, 1.0);
    let ply = dir.path().join("s.ply");
    // Without normals: PCA normals, whose neighbourhoods must also be tiling-invariant.
    write_ply(&ply, &p, None);
    let r = "0.2";
    // 2R + 7S = 0.4 + 7·0.132 = 1.324.
    let mut runs = Vec::new();
    for (i, ts) in ["4", "0.5", "0.8"].iter().enumerate() {
        let tiles = dir.path().join(format!("t{i}"));
        ok(&[
            "tile",
            s(&ply),
            "--out",
            s(&tiles),
            "--halo",
            "1.4",
            "--tile-size",
            ts,
            "--quiet",
        ]);
        let out = dir.path().join(format!("p{i}"));
        let threads = if i == 1 { "1" } else { "2" };
        ok(&[
            "patches",
            s(&tiles),
            "--out",
            s(&out),
            "--radius",
            r,
            "--threads",
            threads,
            "--quiet",
        ]);
        runs.push(by_id(&read_rows(&out)));
    }
    assert!(runs[0].len() > 300, "{}", runs[0].len());
    for other in &runs[1..] {
        assert_eq!(
            other.len(),
            runs[0].len(),
            "patch counts differ between tilings"
        );
        for (id, (c, co)) in &runs[0] {
            let (c2, co2) = &other[id];
            for a in 0..3 {
                assert!((c[a] - c2[a]).abs() <= 1e-6);
            }
            for (x, y) in co.iter().zip(co2) {
                assert!((x - y).abs() <= 1e-6, "{x} vs {y}");
            }
        }
    }
    // The same tiling with another thread count gives the same bytes.
    let again = dir.path().join("p0-again");
    ok(&[
        "patches",
        s(&dir.path().join("t0")),
        "--out",
        s(&again),
        "--radius",
        r,
        "--threads",
        "1",
        "--quiet",
    ]);
    let read = |d: &Path| std::fs::read(d.join("part-00000.parquet")).unwrap();
    assert_eq!(read(&dir.path().join("p0")), read(&again));
}

#[test]
fn terrain_rows_do_not_depend_on_the_tiling() {
    let dir = tempfile::tempdir().unwrap();
    // A rolling 60 m × 60 m terrain, 16 points/m², jittered, no normals.
    let mut pts = plane(60.0, 0.25, 0.0, 0.0);
    for p in &mut pts {
        p[2] = 2.0 * (p[0] / 7.0).sin() * (p[1] / 11.0).cos() + 0.3 * (p[0] * 1.3).sin();
    }
    let ply = dir.path().join("terrain.ply");
    write_ply(&ply, &pts, None);
    // R = 1, S = 0.66: the halo must be ≥ 2 + 7·0.66 = 6.62.
    let mut runs = Vec::new();
    for (i, ts) in ["100", "17", "31"].iter().enumerate() {
        let tiles = dir.path().join(format!("t{i}"));
        ok(&[
            "tile",
            s(&ply),
            "--out",
            s(&tiles),
            "--mode",
            "xy",
            "--halo",
            "6.7",
            "--tile-size",
            ts,
            "--quiet",
        ]);
        let out = dir.path().join(format!("p{i}"));
        ok(&[
            "patches",
            s(&tiles),
            "--out",
            s(&out),
            "--radius",
            "1",
            "--quiet",
        ]);
        runs.push(by_id(&read_rows(&out)));
    }
    assert!(runs[0].len() > 1000, "{}", runs[0].len());
    for other in &runs[1..] {
        assert_eq!(
            other.len(),
            runs[0].len(),
            "patch counts differ between tilings"
        );
        for (id, (c, co)) in &runs[0] {
            let (c2, co2) = &other[id];
            for a in 0..3 {
                assert!((c[a] - c2[a]).abs() <= 1e-6);
            }
            for (x, y) in co.iter().zip(co2) {
                assert!((x - y).abs() <= 1e-6, "{x} vs {y}");
            }
        }
    }
}

#[test]
fn kill_9_then_rerun_gives_the_same_shards() {
    let dir = tempfile::tempdir().unwrap();
    let (p, n) = sphere(40_000, 1.0);
    let ply = dir.path().join("s.ply");
    write_ply(&ply, &p, Some(&n));
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&tiles),
        "--halo",
        "1.4",
        "--tile-size",
        "1",
        "--quiet",
    ]);
    let args = |out: &Path| -> Vec<String> {
        [
            "patches",
            s(&tiles),
            "--out",
            s(out),
            "--radius",
            "0.2",
            "--rotations",
            "6",
            "--shard-rows",
            "300",
            "--quiet",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let reference = dir.path().join("ref");
    let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args(&reference))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let victim = dir.path().join("victim");
    let mut kills = 0;
    let mut delay = 30.0f64;
    loop {
        let mut child = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(args(&victim))
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // Resume points are shard boundaries: lifetimes grow so that every run eventually
        // gets further than the last.
        std::thread::sleep(std::time::Duration::from_millis(delay as u64));
        delay *= 1.3;
        if child.try_wait().unwrap().is_some() {
            assert!(child.wait().unwrap().success());
            break;
        }
        child.kill().unwrap();
        child.wait().unwrap();
        kills += 1;
        assert!(kills < 200);
    }
    eprintln!("{kills} kills");
    assert!(
        kills >= 2,
        "the job is too quick for this test ({kills} kills)"
    );
    let files = |d: &Path| -> BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .map(|p| {
                (
                    p.file_name().unwrap().to_string_lossy().into_owned(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect()
    };
    let (a, b) = (files(&reference), files(&victim));
    assert!(a.len() > 2, "{} shards", a.len());
    assert_eq!(a, b);
    assert_eq!(
        std::fs::read(reference.join("_manifest.json")).unwrap(),
        std::fs::read(victim.join("_manifest.json")).unwrap()
    );
}

#[test]
fn bad_inputs_give_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (p, n) = sphere(3000, 1.0);
    let ply = dir.path().join("s.ply");
    write_ply(&ply, &p, Some(&n));
    let out = dir.path().join("p");
    // Not a tiling.
    fails(
        &[
            "patches",
            s(dir.path()),
            "--out",
            s(&out),
            "--radius",
            "0.3",
        ],
        "no manifest.json",
    );
    // A halo too small for R (with several tiles).
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&tiles),
        "--halo",
        "0.2",
        "--tile-size",
        "0.7",
        "--quiet",
    ]);
    fails(
        &["patches", s(&tiles), "--out", s(&out), "--radius", "0.3"],
        "needs at least",
    );
    // A grid of 0.
    fails(
        &[
            "patches",
            s(&tiles),
            "--out",
            s(&out),
            "--radius",
            "0.01",
            "--grid",
            "0",
        ],
        "--grid",
    );
    // A corrupt tile (one flipped byte in the records).
    let one = dir.path().join("t1");
    ok(&["tile", s(&ply), "--out", s(&one), "--halo", "1", "--quiet"]);
    let tile = std::fs::read_dir(one.join("tiles"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let mut bytes = std::fs::read(&tile).unwrap();
    let k = bytes.len() - 100;
    bytes[k] ^= 0x40;
    std::fs::write(&tile, bytes).unwrap();
    fails(
        &["patches", s(&one), "--out", s(&out), "--radius", "0.3"],
        "checksum",
    );
    // A tile larger than the memory budget allows.
    fails(
        &[
            "patches",
            s(&one),
            "--out",
            s(&dir.path().join("small")),
            "--radius",
            "0.3",
            "--memory-budget",
            "64MiB",
        ],
        "more than the memory budget of 64 MiB",
    );
    // Parameters that differ from a previous run in the same folder.
    let good = dir.path().join("t2");
    ok(&["tile", s(&ply), "--out", s(&good), "--halo", "1", "--quiet"]);
    let out2 = dir.path().join("p2");
    ok(&[
        "patches",
        s(&good),
        "--out",
        s(&out2),
        "--radius",
        "0.3",
        "--quiet",
    ]);
    fails(
        &["patches", s(&good), "--out", s(&out2), "--radius", "0.4"],
        "radius: 0.3 recorded, 0.4 now",
    );
    // A retiling with the same tile count is noticed too.
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&good),
        "--halo",
        "1.1",
        "--force",
        "--quiet",
    ]);
    fails(
        &["patches", s(&good), "--out", s(&out2), "--radius", "0.3"],
        "tiles_manifest: ",
    );
    // Files in --out that are not ours survive a run.
    let out3 = dir.path().join("p3");
    std::fs::create_dir_all(&out3).unwrap();
    std::fs::write(out3.join("part-notes.txt"), "mine").unwrap();
    ok(&[
        "patches",
        s(&good),
        "--out",
        s(&out3),
        "--radius",
        "0.3",
        "--quiet",
    ]);
    assert!(out3.join("part-notes.txt").exists());
    // A hand-edited tiles manifest with a malformed key is an error, not a panic.
    let m = good.join("manifest.json");
    let text = std::fs::read_to_string(&m).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["tiles"][0]["key"] = serde_json::json!([0, 0, 0, 0]);
    let p4 = dir.path().join("p4");
    let args = ["patches", s(&good), "--out", s(&p4), "--radius", "0.3"];
    // Edited as is, the checksum catches it; resealed (as a tool that knew the format
    // would), the entry check does.
    std::fs::write(&m, serde_json::to_string(&v).unwrap()).unwrap();
    fails(&args, "checksum");
    v.as_object_mut().unwrap().remove("xxh64");
    let text = serde_json::to_vec_pretty(&v).unwrap();
    std::fs::write(&m, patchdict::io::seal(&text).unwrap()).unwrap();
    fails(&args, "entries");
}

/// The lower median of a summary's `totals.support_sizes` histogram.
fn median_support(totals: &serde_json::Value) -> u64 {
    let sizes: BTreeMap<u64, u64> = totals["support_sizes"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.parse().unwrap(), v.as_u64().unwrap()))
        .collect();
    let n: u64 = sizes.values().sum();
    let mut seen = 0;
    for (size, count) in sizes {
        seen += count;
        if 2 * seen >= n {
            return size;
        }
    }
    panic!("no patches")
}

#[test]
fn radius_auto_aims_the_median_support_at_its_target_records_it_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    // 400 points a unit², tilted: the disc that holds 64 points has R = √(64/400π) ≈ 0.226
    // (in the plane; 2% less in 3D at this slope), so the halo needs 2R + 7S ≈ 1.5.
    let ply = dir.path().join("plane.ply");
    write_ply(&ply, &plane(8.0, 0.05, 0.2, 0.0), None);
    let tile = |name: &str, halo: &str| {
        let t = dir.path().join(name);
        ok(&[
            "tile",
            s(&ply),
            "--out",
            s(&t),
            "--halo",
            halo,
            "--tile-size",
            "4",
            "--quiet",
        ]);
        t
    };
    let tiles = tile("t", "1.8");
    let out = dir.path().join("p");
    let args = [
        "patches",
        s(&tiles),
        "--out",
        s(&out),
        "--radius",
        "auto",
        "--json",
    ];
    let summary: serde_json::Value = serde_json::from_str(&ok(&args)).unwrap();
    let r = summary["radius"].as_f64().unwrap();
    let want = (64.0 / (400.0 * std::f64::consts::PI)).sqrt();
    assert!((r / want - 1.0).abs() < 0.1, "R = {r}, want about {want}");
    assert_eq!(summary["radius_auto"]["target"], 64);
    assert!(summary["radius_auto"]["seeds"].as_u64().unwrap() > 500);
    let median = median_support(&summary["totals"]);
    assert!((48..=80).contains(&median), "median support {median}");
    // The manifest records the resolved R and how it was chosen.
    let text = std::fs::read_to_string(out.join("_manifest.json")).unwrap();
    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(m["params"]["radius"].as_f64(), Some(r));
    assert_eq!(m["params"]["radius_auto"], summary["radius_auto"]);
    // A rerun with auto measures the same R and accepts the folder; the same R typed as a
    // number is another parameter set (radius_auto differs), so it is refused.
    let again: serde_json::Value = serde_json::from_str(&ok(&args)).unwrap();
    assert_eq!(again["radius"], summary["radius"]);
    assert_eq!(again["totals"], summary["totals"]);
    let typed = r.to_string();
    common::fails(
        &["patches", s(&tiles), "--out", s(&out), "--radius", &typed],
        2,
        "radius_auto",
    );
    // The same R and bytes from one tile: the measurement does not depend on the tiling.
    let one = dir.path().join("t1");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&one),
        "--halo",
        "1.8",
        "--tile-size",
        "100",
        "--quiet",
    ]);
    let out1 = dir.path().join("p1");
    let single: serde_json::Value = serde_json::from_str(&ok(&[
        "patches",
        s(&one),
        "--out",
        s(&out1),
        "--radius",
        "auto",
        "--threads",
        "1",
        "--json",
    ]))
    .unwrap();
    assert_eq!(single["radius"], summary["radius"]);
    assert_eq!(single["radius_auto"], summary["radius_auto"]);
    // Too small a halo for the R measured: refused before any output, with the numbers.
    let thin = tile("thin", "0.5");
    let out2 = dir.path().join("p2");
    let err = common::fails(
        &["patches", s(&thin), "--out", s(&out2), "--radius", "auto"],
        2,
        "radius auto: R = ",
    );
    assert!(err.contains("retile with --halo"), "{err}");
    assert!(
        !out2.exists(),
        "an output folder was made before the refusal"
    );
}

/// Issue 17: a shard is a fixed group of tiles, so the groups run one by one, in any
/// order and some twice, into a fresh folder give `patches::run`'s shards byte for byte,
/// and their results added in group order give its manifest.
#[test]
fn groups_run_in_any_order_give_the_shards_and_manifest_of_run() {
    use patchdict::patches::{self, PatchManifest, PatchParams, Radius};
    use patchdict::progress::Silent;
    let dir = tempfile::tempdir().unwrap();
    let (p, n) = sphere(20_000, 1.0);
    let ply = dir.path().join("s.ply");
    write_ply(&ply, &p, Some(&n));
    let tiles = dir.path().join("t");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&tiles),
        "--halo",
        "1.4",
        "--tile-size",
        "0.75",
        "--quiet",
    ]);
    let params = PatchParams {
        radius: Radius::Value(0.2),
        rotations: 3,
        shard_rows: 200,
        ..Default::default()
    }
    .check()
    .unwrap();
    let whole = dir.path().join("whole");
    patches::run(
        &tiles,
        &whole,
        &params,
        patches::params::DEFAULT_BUDGET,
        2,
        &Silent,
    )
    .unwrap();
    let plan = patches::plan(&tiles, &params).unwrap();
    assert!(
        plan.groups.len() >= 4,
        "{} groups: too few to shuffle",
        plan.groups.len()
    );
    // Some group holds more than one tile, or the plan would not be grouping at all.
    assert!(plan.groups.iter().any(|g| g.tiles[1] - g.tiles[0] > 1));
    // A fixed shuffle (reversed halves interleaved), with group 1 run a second time.
    let k = plan.groups.len();
    let mut order: Vec<usize> = (0..k).rev().step_by(2).collect();
    order.extend((0..k).filter(|g| (k - 1 - g) % 2 == 1));
    order.push(1);
    assert_ne!(order[..k], (0..k).collect::<Vec<_>>()[..]);
    let parts = dir.path().join("parts");
    let mut results = vec![None; k];
    for (i, &g) in order.iter().enumerate() {
        let threads = 1 + i % 3;
        let r = patches::run_group(&tiles, &parts, &params, &plan, g, threads, &Silent).unwrap();
        results[g] = Some(r);
    }
    let shard_files = |d: &Path| -> BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .map(|p| {
                (
                    p.file_name().unwrap().to_string_lossy().into_owned(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect()
    };
    let (a, b) = (shard_files(&whole), shard_files(&parts));
    assert_eq!(a.len(), k);
    assert_eq!(a, b);
    // The folder holds the shards and nothing else: no temporary is left behind.
    assert_eq!(std::fs::read_dir(&parts).unwrap().count(), k);
    let m: PatchManifest = patchdict::io::read_json(&whole.join("_manifest.json")).unwrap();
    assert!(m.complete);
    let mut totals = patches::Totals::default();
    let mut entries = Vec::new();
    for r in results.into_iter().map(|r| r.unwrap()) {
        totals.add(&r.totals);
        entries.push(r.shard);
    }
    assert_eq!(entries, m.shards);
    assert_eq!(totals, m.totals);
    assert_eq!(totals.tiles, m.params.tiles);
    // A plan for other parameters is refused rather than run against these.
    let other = PatchParams {
        radius: Radius::Value(0.2),
        rotations: 3,
        shard_rows: 400,
        ..Default::default()
    }
    .check()
    .unwrap();
    let e = patches::run_group(&tiles, &parts, &other, &plan, 0, 1, &Silent).unwrap_err();
    assert!(e.to_string().contains("plan"), "{e}");

    // `run_on` with a runner (the distributed front ends' hook) that processes the groups
    // last first: the folder, manifest included, is `run`'s byte for byte.
    struct Reversed;
    impl patches::Groups for Reversed {
        fn run(
            &self,
            tiles: &Path,
            out: &Path,
            params: &patches::ValidPatchParams,
            plan: &patches::Plan,
            groups: &[usize],
        ) -> patchdict::Result<Vec<patches::GroupResult>> {
            let mut r = Vec::new();
            for &g in groups.iter().rev() {
                r.push(patches::run_group(tiles, out, params, plan, g, 1, &Silent)?);
            }
            r.reverse();
            Ok(r)
        }
    }
    let hooked = dir.path().join("hooked");
    let budget = patches::params::DEFAULT_BUDGET;
    patches::run_on(
        &tiles,
        &hooked,
        &params,
        budget,
        2,
        &Silent,
        Some(&Reversed),
    )
    .unwrap();
    let all = |d: &Path| -> BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                !p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with(".lock")
            })
            .map(|p| {
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                (name, std::fs::read(&p).unwrap())
            })
            .collect()
    };
    assert_eq!(all(&whole), all(&hooked));
    // A runner that hands back another group's result is refused, naming both.
    struct Wrong;
    impl patches::Groups for Wrong {
        fn run(
            &self,
            tiles: &Path,
            out: &Path,
            params: &patches::ValidPatchParams,
            plan: &patches::Plan,
            groups: &[usize],
        ) -> patchdict::Result<Vec<patches::GroupResult>> {
            let first = patches::run_group(tiles, out, params, plan, groups[0], 1, &Silent)?;
            Ok(vec![first; groups.len()])
        }
    }
    let wrong = dir.path().join("wrong");
    let e = patches::run_on(&tiles, &wrong, &params, budget, 2, &Silent, Some(&Wrong)).unwrap_err();
    assert!(e.to_string().contains("for group 1"), "{e}");
    assert!(
        !wrong.join("_manifest.json").exists() || {
            let m: PatchManifest = patchdict::io::read_json(&wrong.join("_manifest.json")).unwrap();
            !m.complete
        }
    );
}
