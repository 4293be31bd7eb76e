//! `patchdict tile` end to end, on data generated here: conservation, halos against a brute
//! force, determinism over threads and budgets, resuming after `kill -9`, and the bad
//! environments the issue lists (full disk, unwritable output, a second running tiler,
//! mismatched CRSs, changed inputs).

use patchdict::points::{open, PointChunk};
use patchdict::tiles::format::TileFile;
use patchdict::tiles::manifest::Manifest;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::process::Command;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = patchdict::hash::lcg(self.0);
        patchdict::hash::unit(self.0)
    }
}

const WKT_A: &str = "PROJCS[\"WGS 84 / UTM zone 10N\",AUTHORITY[\"EPSG\",\"32610\"]]";
const WKT_B: &str = "PROJCS[\"WGS 84 / UTM zone 11N\",AUTHORITY[\"EPSG\",\"32611\"]]";

/// A LAS 1.4 PF6 terrain-like file: `n` random points over `[0, extent)²`, in an order
/// that is not spatial (so binning sees every tile all the time).
fn write_las(path: &Path, n: usize, extent: f64, seed: u64, wkt: Option<&str>) {
    let mut b = las::Builder::from((1, 4));
    b.point_format = las::point::Format::new(6).unwrap();
    b.point_format.is_compressed = path.extension().is_some_and(|e| e == "laz");
    b.transforms = las::Vector {
        x: las::Transform {
            scale: 0.001,
            offset: 1000.0,
        },
        y: las::Transform {
            scale: 0.001,
            offset: 2000.0,
        },
        z: las::Transform {
            scale: 0.001,
            offset: 0.0,
        },
    };
    if let Some(w) = wkt {
        b.has_wkt_crs = true;
        b.vlrs.push(las::Vlr {
            user_id: "LASF_Projection".into(),
            record_id: 2112,
            description: "OGC WKT".into(),
            data: w.as_bytes().to_vec(),
        });
    }
    let mut w = las::Writer::from_path(path, b.into_header().unwrap()).unwrap();
    let mut r = Lcg(seed);
    for _ in 0..n {
        let x = 1000.0 + r.next() * extent;
        let y = 2000.0 + r.next() * extent;
        let z = 10.0 * (x * 0.05).sin() + r.next();
        w.write_point(las::Point {
            x,
            y,
            z,
            gps_time: Some(0.0),
            ..Default::default()
        })
        .unwrap();
    }
    w.close().unwrap();
}

/// An ascii PLY point cloud with normals; every 97th vertex has a NaN coordinate.
fn write_ply(path: &Path, n: usize) -> usize {
    write_ply_at(path, n, [0.0; 3], 0)
}

/// The same, centred at `c`, followed by `trailing` NaN vertices.
fn write_ply_at(path: &Path, n: usize, c: [f64; 3], trailing: usize) -> usize {
    let total = n + trailing;
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {total}\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nend_header\n"
    );
    let mut r = Lcg(5);
    let mut nan = 0;
    for i in 0..n {
        let (t, u) = (
            r.next() * std::f64::consts::TAU,
            r.next() * std::f64::consts::PI,
        );
        let (x, y, z) = (
            3.0 * u.sin() * t.cos(),
            3.0 * u.sin() * t.sin(),
            3.0 * u.cos(),
        );
        if i % 97 == 13 {
            s.push_str("nan 0 0 0 0 1\n");
            nan += 1;
        } else {
            s.push_str(&format!(
                "{} {} {} {} {} {}\n",
                x + c[0],
                y + c[1],
                z + c[2],
                x / 3.0,
                y / 3.0,
                z / 3.0
            ));
        }
    }
    for _ in 0..trailing {
        s.push_str("0 inf 0 0 0 1\n");
    }
    std::fs::write(path, s).unwrap();
    nan + trailing
}

mod common;
use common::{fails, ok, patchdict, s};

/// Every tile the manifest lists exists, matches its entry and passes its checksum.
fn verify_manifest_tiles(dir: &Path) {
    let m = Manifest::read(&dir.join("manifest.json")).unwrap();
    for t in &m.tiles {
        let f = TileFile::open(&dir.join(&t.file)).unwrap();
        f.verify().unwrap();
        assert_eq!((f.header().core, f.header().halo), (t.core, t.halo));
        assert_eq!(format!("{:016x}", f.checksum()), t.checksum);
        assert_eq!(std::fs::metadata(dir.join(&t.file)).unwrap().len(), t.bytes);
    }
}

/// Checks conservation and halos against a brute force over all tiles. Returns the core
/// points by source index.
fn check_tiling(dir: &Path, expected_points: u64) -> HashMap<u64, [f64; 3]> {
    let m = Manifest::read(&dir.join("manifest.json")).unwrap();
    let mut by_source = HashMap::new();
    let dims = m.mode.dims();
    let h = m.halo;
    let mut tiles = Vec::new();
    for t in &m.tiles {
        let f = TileFile::open(&dir.join(&t.file)).unwrap();
        f.verify().unwrap();
        assert_eq!((f.header().core, f.header().halo), (t.core, t.halo));
        assert!(t.core > 0, "a tile without core points is listed");
        for i in 0..t.core as usize {
            let p = f.point(i);
            for a in 0..dims {
                assert!(
                    t.min[a] <= p[a] && p[a] < t.max[a],
                    "core point {p:?} outside its tile {:?}",
                    t.key
                );
            }
            assert!(
                by_source.insert(f.source(i), p).is_none(),
                "point {} is in two cores",
                f.source(i)
            );
        }
        let mut halo: Vec<u64> = (t.core as usize..f.len()).map(|i| f.source(i)).collect();
        halo.sort_unstable();
        tiles.push((t.clone(), halo));
    }
    assert_eq!(by_source.len() as u64, expected_points, "conservation");
    assert_eq!(m.points, expected_points);
    let core_sum: u64 = m.tiles.iter().map(|t| t.core).sum();
    assert_eq!(core_sum, expected_points);
    // Brute force: a tile's halo is every other tile's core point within H of its box.
    for (t, halo) in &tiles {
        let mut want: Vec<u64> = by_source
            .iter()
            .filter(|(_, p)| {
                let inside_core = (0..dims).all(|a| t.min[a] <= p[a] && p[a] < t.max[a]);
                let grown = (0..dims).all(|a| p[a] >= t.min[a] - h && p[a] <= t.max[a] + h);
                grown && !inside_core
            })
            .map(|(s, _)| *s)
            .collect();
        want.sort_unstable();
        assert_eq!(halo, &want, "halo of tile {:?}", t.key);
    }
    by_source
}

fn all_bytes(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    m.insert(
        "manifest.json".into(),
        std::fs::read(dir.join("manifest.json")).unwrap(),
    );
    for e in std::fs::read_dir(dir.join("tiles")).unwrap() {
        let p = e.unwrap().path();
        m.insert(
            p.file_name().unwrap().to_string_lossy().into_owned(),
            std::fs::read(&p).unwrap(),
        );
    }
    m
}

#[test]
fn conservation_and_halos_match_brute_force_in_xy() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("terrain.las");
    write_las(&las, 40_000, 100.0, 1, Some(WKT_A));
    let out = dir.path().join("tiles-xy");
    let json = ok(&[
        "tile",
        s(&las),
        "--out",
        s(&out),
        "--halo",
        "1.5",
        "--tile-size",
        "12.5",
        "--json",
        "--checkpoint-points",
        "7000",
    ]);
    let summary: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(summary["points"], 40_000);
    assert_eq!(summary["tiles"], 64);
    let cores = check_tiling(&out, 40_000);
    verify_manifest_tiles(&out);
    // Coordinates are the input's, bit for bit, under the input's index.
    let mut reader = open(&las).unwrap();
    let mut chunk = PointChunk::default();
    let mut i = 0u64;
    while reader.read_chunk(&mut chunk).unwrap() > 0 {
        for j in 0..chunk.len() {
            assert_eq!(cores[&i], [chunk.x[j], chunk.y[j], chunk.z[j]]);
            i += 1;
        }
    }
    let m = Manifest::read(&out.join("manifest.json")).unwrap();
    assert_eq!(m.crs.as_deref(), Some(WKT_A));
    assert_eq!(m.inputs[0].path, "../terrain.las");
    assert!(m.inputs[0].done);
    assert!(m.tiles.iter().all(|t| t.key.len() == 2 && t.min.len() == 2));
    // The centroid is the mean.
    let n = cores.len() as f64;
    for a in 0..3 {
        let mean = cores.values().map(|p| p[a]).sum::<f64>() / n;
        assert!((mean - m.centroid[a]).abs() < 1e-9 * mean.abs().max(1.0));
    }
    // A complete tiling rerun is a no-op.
    let json = ok(&[
        "tile",
        s(&las),
        "--out",
        s(&out),
        "--halo",
        "1.5",
        "--tile-size",
        "12.5",
        "--json",
    ]);
    assert!(json.contains("\"already_complete\": true"), "{json}");
}

#[test]
fn xyz_normalized_ply_with_normals_and_nan_points() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("sphere.ply");
    let n = 9_000;
    let nan = write_ply(&ply, n);
    let out = dir.path().join("t");
    ok(&[
        "tile",
        s(&ply),
        "--out",
        s(&out),
        "--halo",
        "0.1",
        "--tile-size",
        "0.4",
        "--normalize",
        "unit",
    ]);
    let cores = check_tiling(&out, (n - nan) as u64);
    let m = Manifest::read(&out.join("manifest.json")).unwrap();
    assert_eq!(m.dropped, nan as u64);
    assert_eq!(m.inputs[0].dropped, nan as u64);
    assert_eq!(m.mode.name(), "xyz");
    assert!(m.normals);
    let norm = m.normalize.unwrap();
    for p in cores.values() {
        assert!(
            p.iter().all(|v| (-1.0 - 1e-12..=1.0 + 1e-12).contains(v)),
            "{p:?}"
        );
    }
    // Sources skip the NaN vertices, and normals survive.
    assert!(cores.keys().all(|s| s % 97 != 13));
    let t = &m.tiles[0];
    let f = TileFile::open(&out.join(&t.file)).unwrap();
    let (p, nrm) = (f.point(0), f.normal(0).unwrap());
    // A point on the radius-3 sphere: the normal is the input position / 3.
    let raw = [0, 1, 2].map(|a| p[a] / norm.scale + norm.offset[a]);
    for a in 0..3 {
        assert!(
            (raw[a] / 3.0 - f64::from(nrm[a])).abs() < 1e-3,
            "{raw:?} {nrm:?}"
        );
    }
}

#[test]
fn same_bytes_whatever_threads_budget_and_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("a.las");
    write_las(&las, 60_000, 50.0, 2, None);
    let las2 = dir.path().join("b.laz");
    write_las(&las2, 20_000, 50.0, 3, None);
    let mut outputs = Vec::new();
    for (i, (threads, budget, ckpt)) in [
        ("1", "64MiB", "5000"),
        ("2", "1GiB", "1000000"),
        ("2", "80MiB", "777"),
    ]
    .into_iter()
    .enumerate()
    {
        let out = dir.path().join(format!("out{i}"));
        ok(&[
            "tile",
            s(&las),
            s(&las2),
            "--out",
            s(&out),
            "--halo",
            "0.75",
            "--tile-size",
            "5",
            "--threads",
            threads,
            "--memory-budget",
            budget,
            "--checkpoint-points",
            ckpt,
            "--quiet",
        ]);
        outputs.push(all_bytes(&out));
    }
    check_tiling(&dir.path().join("out0"), 80_000);
    assert!(outputs[0].len() > 50);
    assert_eq!(outputs[0], outputs[1]);
    assert_eq!(outputs[0], outputs[2]);
    // Automatic tile size is deterministic too, and a folder input equals its files.
    let a = dir.path().join("auto1");
    let b = dir.path().join("auto2");
    ok(&["tile", s(&las), s(&las2), "--out", s(&a), "--halo", "1"]);
    ok(&[
        "tile",
        s(dir.path()),
        "--out",
        s(&b),
        "--halo",
        "1",
        "--threads",
        "1",
    ]);
    assert_eq!(all_bytes(&a), all_bytes(&b));
}

/// Every file a consumer could take for a finished tile is one.
fn assert_no_half_written(out: &Path) {
    let tiles = out.join("tiles");
    if let Ok(entries) = std::fs::read_dir(&tiles) {
        for e in entries {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.ends_with(".pdt") && !name.starts_with('.') {
                TileFile::open(&p).unwrap().verify().unwrap();
            }
        }
    }
    if out.join("manifest.json").exists() {
        verify_manifest_tiles(out);
    }
}

#[test]
fn kill_9_at_any_moment_then_rerun_gives_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("big.las");
    write_las(&las, 1_500_000, 300.0, 4, Some(WKT_A));
    // A second input with NaN points (the kept-position path) inside the same area.
    let ply = dir.path().join("z.ply");
    let nan = write_ply_at(&ply, 60_000, [1150.0, 2150.0, 5.0], 0);
    // Reruns vary threads and budget (hence chunk sizes, so a resume point falls inside a
    // chunk): neither may change a byte.
    let variants = [("2", "64MiB"), ("1", "100MiB"), ("8", "1GiB")];
    let args = |out: &Path, v: usize| -> Vec<String> {
        let (threads, budget) = variants[v % variants.len()];
        [
            "tile",
            s(&las),
            s(&ply),
            "--out",
            s(out),
            "--mode",
            "xy",
            "--halo",
            "2",
            "--tile-size",
            "20",
            "--checkpoint-points",
            "60000",
            "--memory-budget",
            budget,
            "--threads",
            threads,
            "--quiet",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let reference = dir.path().join("ref");
    let out = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args(&reference, 0))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let victim = dir.path().join("victim");
    let mut delay_ms = 15.0;
    let mut kills = 0;
    let mut mid_binning = 0;
    loop {
        let mut child = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(args(&victim, kills))
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_micros((delay_ms * 1000.0) as u64));
        if child.try_wait().unwrap().is_some() {
            let out = child.wait_with_output().unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            break;
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        kills += 1;
        assert_no_half_written(&victim);
        let journal = std::fs::read(victim.join(".work/journal.json"))
            .ok()
            .and_then(|j| serde_json::from_slice::<serde_json::Value>(&j).ok());
        if let Some(j) = &journal {
            if j["phase"] == "binning" && j["next_record"].as_u64() > Some(0) {
                mid_binning += 1;
            }
            eprintln!(
                "kill {kills} after {delay_ms:.0} ms: {} {}",
                j["phase"], j["next_record"]
            );
        }
        // Each rerun resumes from the last checkpoint, so short, varied lifetimes still
        // finish, landing kills all through binning and assembling.
        delay_ms = 30.0 + f64::from((kills as u32 * 37) % 90);
        assert!(kills < 300, "never finished");
    }
    assert!(
        kills >= 3 && mid_binning >= 1,
        "{kills} kills, {mid_binning} mid-binning: too quick for this test"
    );
    assert_eq!(
        all_bytes(&reference),
        all_bytes(&victim),
        "after {kills} kills"
    );
    check_tiling(&victim, 1_560_000 - nan as u64);
}

#[test]
fn a_crash_inside_assembly_resumes_to_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("a.las");
    write_las(&las, 80_000, 60.0, 11, None);
    let args = |out: &Path| {
        vec![
            "tile".to_string(),
            s(&las).into(),
            "--out".into(),
            s(out).into(),
            "--halo".into(),
            "1".into(),
            "--tile-size".into(),
            "10".into(),
            "--threads".into(),
            "1".into(),
        ]
    };
    let reference = dir.path().join("ref");
    let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args(&reference))
        .output()
        .unwrap();
    assert!(o.status.success());
    let victim = dir.path().join("victim");
    // 36 tiles; each aborted run finishes n more before dying.
    for n in ["5", "7", "9"] {
        let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(args(&victim))
            .env("PATCHDICT_TEST_ABORT_AFTER_TILES", n)
            .output()
            .unwrap();
        assert!(!o.status.success(), "the fail point did not fire at {n}");
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(victim.join(".work/journal.json")).unwrap())
                .unwrap();
        assert_eq!(j["phase"], "assembling");
        assert!(!victim.join("manifest.json").exists());
        assert_no_half_written(&victim);
    }
    ok(&args(&victim).iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(all_bytes(&reference), all_bytes(&victim));
    assert!(
        !victim.join(".work/spill").exists(),
        "spill files are removed when done"
    );
}

#[test]
fn trailing_nan_points_count_the_same_at_any_budget() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("p.ply");
    // More trailing NaN vertices than one chunk holds at the smallest budget (27,962).
    let nan = write_ply_at(&ply, 5_000, [0.0; 3], 40_000);
    let mut manifests = Vec::new();
    for budget in ["64MiB", "1GiB"] {
        let out = dir.path().join(budget);
        ok(&[
            "tile",
            s(&ply),
            "--out",
            s(&out),
            "--halo",
            "0.2",
            "--memory-budget",
            budget,
        ]);
        let m = Manifest::read(&out.join("manifest.json")).unwrap();
        assert_eq!(m.dropped, nan as u64, "{budget}");
        assert_eq!(m.points, (45_000 - nan) as u64);
        manifests.push(std::fs::read(out.join("manifest.json")).unwrap());
    }
    assert_eq!(manifests[0], manifests[1]);
}

#[test]
fn points_outside_the_header_bounds_are_tiled_too() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("lying.las");
    write_las(&las, 20_000, 40.0, 12, None);
    // Shrink the header's max x and max y (LAS header offsets 179 and 195) to a tenth of
    // the extent: most points now lie outside the header bounds.
    let mut bytes = std::fs::read(&las).unwrap();
    bytes[179..187].copy_from_slice(&1004.0f64.to_le_bytes());
    bytes[195..203].copy_from_slice(&2004.0f64.to_le_bytes());
    std::fs::write(&las, bytes).unwrap();
    let out = dir.path().join("t");
    ok(&[
        "tile",
        s(&las),
        "--out",
        s(&out),
        "--halo",
        "0.5",
        "--tile-size",
        "5",
    ]);
    check_tiling(&out, 20_000);
    let m = Manifest::read(&out.join("manifest.json")).unwrap();
    // The header's 4 × 4 box holds one 5 × 5 tile; the data covers about 64.
    assert!(m.tiles.len() >= 60, "{}", m.tiles.len());
}

#[test]
fn folders_are_searched_without_following_link_cycles() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("survey");
    std::fs::create_dir_all(data.join("day2")).unwrap();
    write_las(&data.join("a.las"), 1000, 10.0, 13, None);
    write_las(&data.join("day2/b.LAS"), 1000, 10.0, 14, None);
    std::fs::write(data.join("notes.txt"), "not a scan").unwrap();
    std::os::unix::fs::symlink(&data, data.join("day2/loop")).unwrap();
    let out = dir.path().join("t");
    ok(&["tile", s(&data), "--out", s(&out), "--halo", "1"]);
    let m = Manifest::read(&out.join("manifest.json")).unwrap();
    let paths: Vec<&str> = m.inputs.iter().map(|i| i.path.as_str()).collect();
    assert_eq!(paths, ["../survey/a.las", "../survey/day2/b.LAS"]);
    assert_eq!(m.inputs[1].first, 1000);
    assert_eq!(m.points, 2000);
}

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
