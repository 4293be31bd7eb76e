//! `patchdict tile` end to end, on data generated here: conservation, halos against a brute
//! force, determinism over threads and budgets, resuming after `kill -9`. What the tiler
//! refuses (bad grids, changed inputs, full disks, a second tiler) is in
//! `tiling_refusals.rs`; the scans both write are in `common/scans.rs`.

use patchdict::points::{open, PointChunk};
use patchdict::tiles::format::TileFile;
use patchdict::tiles::manifest::Manifest;
use std::path::Path;
use std::process::Command;

mod common;
use common::scans::*;
use common::{ok, s};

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
    let (kills, mid_binning) = kill_with_coverage(&victim, 30.0, 3, &|k| args(&victim, k));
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

/// [`kill_until_done`] until its kills cover the run: at least `min_kills`, one of them mid
/// binning. A base delay measured on a loaded machine (the whole suite running) can outlast
/// the victim's run once the load is gone, so a run that finished too soon is done again
/// from an empty folder with half the base delay, up to four times; the last counts are
/// returned for the caller's assertion.
fn kill_with_coverage(
    victim: &Path,
    base_ms: f64,
    min_kills: usize,
    args: &dyn Fn(usize) -> Vec<String>,
) -> (usize, usize) {
    let mut base = base_ms;
    let mut got = (0, 0);
    for _ in 0..4 {
        let _ = std::fs::remove_dir_all(victim);
        got = kill_until_done(victim, base, args);
        if got.0 >= min_kills && got.1 >= 1 {
            break;
        }
        eprintln!(
            "{} kills, {} mid-binning: again with base {:.0} ms",
            got.0,
            got.1,
            base / 2.0
        );
        base /= 2.0;
    }
    got
}

/// Runs `args(kills)` and SIGKILLs it after a varied delay (`base_ms` plus up to 90 ms)
/// until a run finishes; returns the kills and how many landed in the middle of binning.
/// Each kill that finds no progress since the last (the same phase, checkpoint and
/// finished tiles: on a loaded machine a run may not reach its first checkpoint in time)
/// lengthens the delay by 40 ms, so the test ends however slow the machine is, and still
/// kills mid-binning when it is not.
fn kill_until_done(
    victim: &Path,
    base_ms: f64,
    args: &dyn Fn(usize) -> Vec<String>,
) -> (usize, usize) {
    let mut delay_ms = 15.0;
    let mut kills = 0;
    let mut mid_binning = 0;
    let mut last: Option<(String, String, usize)> = None;
    let mut stalled = 0u32;
    loop {
        let mut child = Command::new(env!("CARGO_BIN_EXE_patchdict"))
            .args(args(kills))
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
        assert_no_half_written(victim);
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
        let tiles = std::fs::read_dir(victim.join("tiles")).map_or(0, |d| d.count());
        let now = journal
            .as_ref()
            .map(|j| (j["phase"].to_string(), j["next_record"].to_string(), tiles));
        // No journal yet twice running is no progress either.
        stalled = if now == last { stalled + 1 } else { 0 };
        last = now;
        // Each rerun resumes from the last checkpoint, so short, varied lifetimes still
        // finish, landing kills all through binning and assembling.
        delay_ms = base_ms + f64::from((kills as u32 * 37) % 90) + 40.0 * f64::from(stalled);
        assert!(kills < 300, "never finished");
    }
    (kills, mid_binning)
}

#[test]
fn a_window_tiles_exactly_its_points_and_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let las = dir.path().join("big.las");
    write_las(&las, 800_000, 300.0, 5, None);
    // NaN points inside the window count as dropped, not as outside it.
    let ply = dir.path().join("z.ply");
    let nan = write_ply_at(&ply, 40_000, [1150.0, 2150.0, 5.0], 0);
    let window = "1100,2100,1250.5,2230.25";
    let variants = [("2", "64MiB", "40000"), ("1", "100MiB", "70000")];
    let args = |out: &Path, v: usize| -> Vec<String> {
        let (threads, budget, ckpt) = variants[v % variants.len()];
        let mut a: Vec<String> = ["tile", s(&las), s(&ply), "--out", s(out), "--mode", "xy"]
            .iter()
            .map(|a| a.to_string())
            .collect();
        for (k, v) in [
            ("--halo", "2"),
            ("--tile-size", "20"),
            ("--bounds", window),
            ("--checkpoint-points", ckpt),
            ("--memory-budget", budget),
            ("--threads", threads),
        ] {
            a.extend([k.to_string(), v.to_string()]);
        }
        a.push("--quiet".into());
        a
    };
    let reference = dir.path().join("ref");
    let started = std::time::Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .args(args(&reference, 0))
        .output()
        .unwrap();
    // Kills start after the bounds pass, which reads every input through the window.
    let base_ms = 0.4 * started.elapsed().as_secs_f64() * 1000.0;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The points tiled are exactly those a windowed read keeps, by source index.
    let m = Manifest::read(&reference.join("manifest.json")).unwrap();
    let w: patchdict::points::window::Window = window.parse().unwrap();
    let mut inside = std::collections::BTreeSet::new();
    for (input, file) in m.inputs.iter().zip([&las, &ply]) {
        let opts = patchdict::points::ReadOptions {
            window: Some(w),
            ..Default::default()
        };
        let mut r = patchdict::points::open_with(file, &opts).unwrap();
        let mut c = PointChunk::default();
        while r.read_chunk(&mut c).unwrap() > 0 {
            let (first, kept) = r.last_chunk_positions();
            for i in 0..c.len() {
                let at = if kept.is_empty() {
                    i as u64
                } else {
                    u64::from(kept[i])
                };
                assert!(w.contains(c.x[i], c.y[i], c.z[i]));
                inside.insert(input.first + first + at);
            }
        }
        assert_eq!(input.dropped, r.dropped(), "{}", input.path);
        assert_eq!(input.outside, Some(r.outside()), "{}", input.path);
        assert_eq!(input.points, r.points_read());
    }
    assert_eq!(m.inputs[1].dropped, nan as u64);
    assert_eq!(m.dropped, nan as u64);
    assert!(inside.len() > 10_000 && (inside.len() as u64) < m.inputs[0].points / 3);
    let tiled = check_tiling(&reference, inside.len() as u64);
    let tiled: std::collections::BTreeSet<u64> = tiled.keys().copied().collect();
    assert_eq!(tiled, inside);
    assert_eq!(m.bounds_window, Some(w));

    let victim = dir.path().join("victim");
    let (kills, mid_binning) = kill_with_coverage(&victim, base_ms, 2, &|k| args(&victim, k));
    assert!(
        kills >= 2 && mid_binning >= 1,
        "{kills} kills, {mid_binning} mid-binning"
    );
    assert_eq!(
        all_bytes(&reference),
        all_bytes(&victim),
        "after {kills} kills"
    );

    // Resuming with another window is refused, naming the flag.
    let mut again = args(&victim, 0);
    let i = again.iter().position(|a| a == "--bounds").unwrap();
    again[i + 1] = "0,0,1,1".into();
    common::fails(
        &again.iter().map(|a| a.as_str()).collect::<Vec<_>>(),
        2,
        "--bounds 1100,2100,1250.5,2230.25 then, 0,0,1,1 now",
    );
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
fn units_in_any_order_and_twice_give_the_same_folder() {
    // `tile_on` with a runner (the distributed front ends' hook): inputs binned last
    // first on threads of their own, one of them twice; tiles assembled in another order
    // on three threads, one twice. Three overlapping inputs, so that tiles hold fragments
    // of several: the folder, manifest and journal included, is `tile`'s byte for byte.
    use patchdict::progress::Silent;
    use patchdict::tiles::manifest::TileEntry;
    use patchdict::tiles::units::{self, InputPart, Plan, TileUnit, Units};
    use patchdict::tiles::TileParams;
    let dir = tempfile::tempdir().unwrap();
    let inputs: Vec<_> = (0..3u64)
        .map(|i| {
            let p = dir.path().join(format!("in{i}.las"));
            write_las(&p, 9_000 + 3_000 * i as usize, 40.0, 10 + i, None);
            p
        })
        .collect();
    let params = TileParams {
        halo: 1.5,
        tile_size: Some(6.0),
        ..TileParams::default()
    }
    .check()
    .unwrap();
    let whole = dir.path().join("whole");
    patchdict::tiles::tile(&inputs, &whole, &params, false, &Silent).unwrap();

    struct Shuffled;
    impl Units for Shuffled {
        fn bin(
            &self,
            out: &Path,
            plan: &Plan,
            inputs: &[usize],
        ) -> patchdict::Result<Vec<InputPart>> {
            // The last input twice: the second run finds its part finished.
            units::bin_input(out, plan, *inputs.last().unwrap(), 1, &Silent)?;
            let mut r: Vec<InputPart> = std::thread::scope(|s| {
                let h: Vec<_> = inputs
                    .iter()
                    .rev()
                    .map(|&i| s.spawn(move || units::bin_input(out, plan, i, 2, &Silent)))
                    .collect();
                h.into_iter()
                    .map(|h| h.join().unwrap())
                    .collect::<patchdict::Result<Vec<_>>>()
            })?;
            r.reverse();
            Ok(r)
        }
        fn assemble(
            &self,
            out: &Path,
            plan: &Plan,
            tiles: &[TileUnit],
        ) -> patchdict::Result<Vec<TileEntry>> {
            units::assemble_tile(out, plan, &tiles[tiles.len() / 2])?;
            let mut got: Vec<Option<TileEntry>> = vec![None; tiles.len()];
            std::thread::scope(|s| -> patchdict::Result<()> {
                let h: Vec<_> = (0..3)
                    .map(|t| {
                        s.spawn(move || {
                            (0..tiles.len())
                                .rev()
                                .filter(|i| i % 3 == t)
                                .map(|i| Ok((i, units::assemble_tile(out, plan, &tiles[i])?)))
                                .collect::<patchdict::Result<Vec<_>>>()
                        })
                    })
                    .collect();
                for h in h {
                    for (i, e) in h.join().unwrap()? {
                        got[i] = Some(e);
                    }
                }
                Ok(())
            })?;
            Ok(got.into_iter().map(Option::unwrap).collect())
        }
    }
    let hooked = dir.path().join("hooked");
    let s = patchdict::tiles::tile_on(&inputs, &hooked, &params, false, &Silent, Some(&Shuffled))
        .unwrap();
    assert!(s.tiles > 20, "{} tiles", s.tiles);
    let m = Manifest::read(&hooked.join("manifest.json")).unwrap();
    assert_eq!(
        m.inputs.len(),
        3,
        "every input overlaps the same 40 m square"
    );
    assert_eq!(all_bytes(&whole), all_bytes(&hooked));
    let journal = |d: &Path| std::fs::read(d.join(".work/journal.json")).unwrap();
    assert_eq!(journal(&whole), journal(&hooked));
    assert!(
        !hooked.join(".work/parts").exists(),
        "the parts are removed"
    );
    check_tiling(&hooked, 36_000);

    // A runner that drops a tile is refused, and no manifest is written.
    struct Short;
    impl Units for Short {
        fn bin(&self, out: &Path, plan: &Plan, i: &[usize]) -> patchdict::Result<Vec<InputPart>> {
            Shuffled.bin(out, plan, i)
        }
        fn assemble(
            &self,
            out: &Path,
            plan: &Plan,
            tiles: &[TileUnit],
        ) -> patchdict::Result<Vec<TileEntry>> {
            let mut v = Shuffled.assemble(out, plan, tiles)?;
            v.pop();
            Ok(v)
        }
    }
    let short = dir.path().join("short");
    let e = patchdict::tiles::tile_on(&inputs, &short, &params, false, &Silent, Some(&Short))
        .unwrap_err();
    assert!(e.to_string().contains("tiles for"), "{e}");
    assert!(!short.join("manifest.json").exists());
    // And `tile` then finishes that folder to the same bytes.
    patchdict::tiles::tile(&inputs, &short, &params, false, &Silent).unwrap();
    assert_eq!(all_bytes(&whole), all_bytes(&short));
}
