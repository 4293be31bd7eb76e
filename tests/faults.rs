//! Faults and corruption across the stages (RELIABILITY.md); the kills are in `crash.rs`.
//!
//! - Faults: a file-size limit (`ulimit -f`, standing in for a full disk), an output path
//!   that cannot be created, inputs removed or changed between runs, and a second process
//!   on a locked folder. Each must fail with a clear error, leave what exists intact, and let
//!   the rerun succeed once the cause is gone.
//! - Corruption: flipped bits in a tile file, a shard and the manifests are reported with
//!   the file's name; in a checkpoint, training warns naming it and falls back.

mod common;
use common::stages::*;
use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};

/// Stages whose inputs are made once for the fault tests: a scan, its tiling, patches and a
/// model, each an uninterrupted reference run.
struct Made {
    _dir: tempfile::TempDir,
    root: PathBuf,
    las: PathBuf,
    tiles: PathBuf,
    patches: PathBuf,
    model: PathBuf,
}

fn made() -> Made {
    let dir = tempfile::tempdir().expect("tmp");
    let root = dir.path().to_path_buf();
    let las = scan(&root, 60_000);
    let (tiles, patches, model) = (root.join("t"), root.join("p"), root.join("m"));
    ok(command(&tile_args(&las, &tiles)));
    ok(command(&patch_args(&tiles, &patches)));
    ok(command(&train_args(&patches, &model)));
    Made {
        _dir: dir,
        root,
        las,
        tiles,
        patches,
        model,
    }
}

/// (stage, arguments, file-size limit, the check of what exists, the reference output).
type FaultCase<'a> = (
    &'a str,
    Vec<String>,
    u64,
    &'a dyn Fn(&Path) -> usize,
    &'a Path,
);

#[test]
fn a_full_disk_in_each_stage_fails_cleanly_and_the_rerun_finishes() {
    let m = made();
    let inputs_before = [tree(&m.tiles), tree(&m.patches)];
    // Limits below each stage's biggest file: tiles and spills (~100 kB), a shard
    // (~100 kB), a checkpoint (K × n f64s three times over, ~50 kB).
    let stages: [FaultCase; 3] = [
        (
            "tile",
            tile_args(&m.las, &m.root.join("t2")),
            30_000,
            &check_tiles,
            &m.tiles,
        ),
        (
            "patches",
            patch_args(&m.tiles, &m.root.join("p2")),
            30_000,
            &check_patches,
            &m.patches,
        ),
        (
            "train",
            train_args(&m.patches, &m.root.join("m2")),
            20_000,
            &check_model,
            &m.model,
        ),
    ];
    for (stage, args, limit, check, reference) in stages {
        let out = PathBuf::from(&args[3]);
        let mut c = command(&args);
        common::with_fsize_limit(&mut c, limit);
        let err = fails(c, 1, &["File too large", s(&out)]);
        eprintln!("{stage}: {}", err.lines().next().unwrap_or(""));
        check(&out);
        // Rerun without the limit: it finishes (train resumes), with the same bytes.
        let mut c = command(&args);
        if stage == "train" {
            c.arg("--resume");
        }
        ok(c);
        assert_eq!(tree(&out), tree(reference), "{stage}");
        assert!(temporaries(&out).is_empty(), "{stage}");
    }
    // encode and run under the same limit.
    let codes = m.root.join("codes");
    let mut c = command(&[
        "encode",
        s(&m.patches),
        "--model",
        s(&m.model),
        "--out",
        s(&codes),
    ]);
    common::with_fsize_limit(&mut c, 20_000);
    fails(c, 1, &["File too large", s(&codes)]);
    assert!(visible(&codes, ".parquet").is_empty() && !codes.join("_manifest.json").exists());
    ok(command(&[
        "encode",
        s(&m.patches),
        "--model",
        s(&m.model),
        "--out",
        s(&codes),
    ]));
    let demo = m.root.join("demo");
    std::fs::create_dir_all(&demo).expect("mkdir");
    let mut c = command(&["run", "-q"]);
    c.current_dir(&demo);
    common::with_fsize_limit(&mut c, 200_000);
    fails(c, 1, &["File too large"]);
    let mut c = command(&["run", "-q"]);
    c.current_dir(&demo);
    ok(c);
    assert!(demo
        .join("patchdict-demo/demo/model/dictionary.npy")
        .exists());
    assert!(temporaries(&demo).is_empty());
    // The stages' inputs were never touched.
    assert_eq!([tree(&m.tiles), tree(&m.patches)], inputs_before);
}

#[test]
fn an_output_path_that_cannot_be_created_is_a_clear_error_in_each_stage() {
    let m = made();
    let file = m.root.join("a-file");
    std::fs::write(&file, b"not a folder").expect("write");
    let bad = file.join("out");
    let cases: [Vec<String>; 3] = [
        tile_args(&m.las, &bad),
        patch_args(&m.tiles, &bad),
        train_args(&m.patches, &bad),
    ];
    for args in cases {
        fails(command(&args), 1, &[s(&bad), "Not a directory"]);
    }
    fails(
        command(&[
            "encode",
            s(&m.patches),
            "--model",
            s(&m.model),
            "--out",
            s(&bad),
        ]),
        1,
        &[s(&bad), "Not a directory"],
    );
    fails(
        command(&["run", "-q", "--work", s(&bad)]),
        1,
        &[s(&bad), "Not a directory"],
    );
    assert_eq!(std::fs::read(&file).expect("read"), b"not a folder");
}

#[test]
fn inputs_removed_or_changed_between_runs_are_named() {
    let m = made();
    // tile: a changed input is refused on rerun (unless --force); a removed one is named.
    let las2 = m.root.join("scan2.las");
    std::fs::copy(&m.las, &las2).expect("copy");
    let t2 = m.root.join("t2");
    ok(command(&tile_args(&las2, &t2)));
    let mut bytes = std::fs::read(&las2).expect("read");
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&las2, &bytes).expect("write");
    fails(command(&tile_args(&las2, &t2)), 2, &[s(&las2), "changed"]);
    std::fs::remove_file(&las2).expect("rm");
    fails(command(&tile_args(&las2, &t2)), 2, &[s(&las2)]);

    // patches: a tile file removed under a finished tiling.
    let t3 = m.root.join("t3");
    ok(command(&tile_args(&m.las, &t3)));
    let gone = visible(&t3.join("tiles"), ".pdt").remove(0);
    std::fs::remove_file(&gone).expect("rm");
    fails(
        command(&patch_args(&t3, &m.root.join("p3"))),
        2,
        &[s(&gone)],
    );
    // patches: the tiling redone with other parameters between a killed run and its rerun.
    let t4 = m.root.join("t4");
    ok(command(&tile_args(&m.las, &t4)));
    let p4 = m.root.join("p4");
    // Killed once its first shard is listed (a manifest exists, the run is incomplete).
    let mut child = command(&patch_args_rows(&t4, &p4, "1"))
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    while !p4.join("_manifest.json").exists() {
        assert!(
            child.try_wait().expect("wait").is_none(),
            "finished too soon"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    child.kill().expect("kill");
    child.wait().expect("reap");
    let mut retile = command(&tile_args_sized(&m.las, &t4, "50"));
    retile.arg("--force");
    ok(retile);
    fails(
        command(&patch_args_rows(&t4, &p4, "1")),
        2,
        &[s(&p4), "other parameters"],
    );

    // train: an unfinished patch folder is refused (p4, killed above and never finished),
    // and so is a Parquet file its manifest does not list.
    fails(
        command(&train_args(&p4, &m.root.join("m4"))),
        2,
        &[s(&p4), "unfinished"],
    );
    let stranger = m.patches.join("part-99999.parquet");
    std::fs::copy(visible(&m.patches, ".parquet").remove(0), &stranger).expect("copy");
    fails(
        command(&train_args(&m.patches, &m.root.join("m6"))),
        2,
        &[s(&stranger), "not listed"],
    );
    std::fs::remove_file(&stranger).expect("rm");

    // train: an input shard changed or removed between a run and its --resume.
    // The run is killed after its first checkpoint, so the resume has work left (a finished
    // model reads no data again, and reruns as a no-op).
    let p5 = m.root.join("p5");
    ok(command(&patch_args(&m.tiles, &p5)));
    let m5 = m.root.join("m5");
    let args = long_train_args(&p5, &m5);
    kill_after_first_checkpoint(&args, &m5);
    let shard = visible(&p5, ".parquet").remove(0);
    let mut b = std::fs::read(&shard).expect("read");
    b[100] ^= 0x10;
    std::fs::write(&shard, &b).expect("write");
    let mut c = command(&args);
    c.arg("--resume");
    fails(c, 2, &[s(&shard), "checksum"]);
    std::fs::remove_file(&shard).expect("rm");
    let mut c = command(&args);
    c.arg("--resume");
    fails(c, 2, &[s(&shard)]);
}

/// Training arguments for a run long enough to kill mid-way (200 epochs).
fn long_train_args(patches: &Path, out: &Path) -> Vec<String> {
    let mut args = train_args(patches, out);
    let at = args.iter().position(|a| a == "--epochs").expect("--epochs") + 1;
    args[at] = "200".into();
    args
}

/// Starts `train` and returns it, still running, once its first checkpoint exists (it
/// holds the lock then).
fn train_until_first_checkpoint(args: &[String], out: &Path) -> std::process::Child {
    let mut first = command(args).stderr(Stdio::null()).spawn().expect("spawn");
    while visible(&out.join("checkpoints"), ".bin").is_empty() {
        assert!(
            first.try_wait().expect("wait").is_none(),
            "the training run ended early"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    first
}

/// Starts `train` and kills it once its first checkpoint exists.
fn kill_after_first_checkpoint(args: &[String], out: &Path) {
    let mut first = train_until_first_checkpoint(args, out);
    first.kill().expect("kill");
    first.wait().expect("reap");
}

/// Holds the flock a stage takes on its output folder, as a second patchdict would.
fn hold_lock(dir: &Path) -> std::fs::File {
    std::fs::create_dir_all(dir).expect("mkdir");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(dir.join(".lock"))
        .expect("lock file");
    f.try_lock().expect("flock");
    f
}

#[test]
fn a_second_process_on_a_locked_folder_is_refused_and_a_killed_holder_releases_it() {
    let m = made();
    let cases: [(Vec<String>, &Path); 3] = [
        (tile_args(&m.las, &m.root.join("t2")), &m.tiles),
        (patch_args(&m.tiles, &m.root.join("p2")), &m.patches),
        (train_args(&m.patches, &m.root.join("m2")), &m.model),
    ];
    for (args, reference) in cases {
        let out = PathBuf::from(&args[3]);
        let lock = hold_lock(&out);
        fails(
            command(&args),
            2,
            &[s(&out), "in use by another running patchdict"],
        );
        drop(lock);
        ok(command(&args));
        assert_eq!(tree(&out), tree(reference));
    }
    let codes = m.root.join("codes");
    let lock = hold_lock(&codes);
    fails(
        command(&[
            "encode",
            s(&m.patches),
            "--model",
            s(&m.model),
            "--out",
            s(&codes),
        ]),
        2,
        &["in use"],
    );
    drop(lock);
    let work = m.root.join("work");
    let lock = hold_lock(&work);
    fails(command(&["run", "-q", "--work", s(&work)]), 2, &["in use"]);
    drop(lock);

    // A real second process: the first holds the lock while it works (a long training
    // run), the second is refused; kill -9 the first and the rerun finishes.
    let out = m.root.join("m5");
    let args = long_train_args(&m.patches, &out);
    let mut first = train_until_first_checkpoint(&args, &out);
    let mut second = command(&args);
    second.arg("--resume");
    let second = second.output().expect("spawn");
    assert!(
        first.try_wait().expect("wait").is_none(),
        "the first run ended before the second started"
    );
    first.kill().expect("kill");
    first.wait().expect("reap");
    assert_eq!(
        second.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    assert!(String::from_utf8_lossy(&second.stderr).contains("in use"));
    // The lock died with its holder: the rerun takes it at once and makes progress (a
    // newer checkpoint), then is killed too.
    let step = |p: &PathBuf| -> u64 {
        let n = p.file_name().expect("name").to_string_lossy().into_owned();
        n.trim_start_matches("ckpt-")
            .trim_end_matches(".bin")
            .parse()
            .expect("step")
    };
    let before = visible(&out.join("checkpoints"), ".bin")
        .iter()
        .map(step)
        .max()
        .expect("a checkpoint");
    let mut rerun = command(&args);
    rerun.arg("--resume");
    let mut rerun = rerun.stderr(Stdio::null()).spawn().expect("spawn");
    let started = Instant::now();
    while !visible(&out.join("checkpoints"), ".bin")
        .iter()
        .any(|p| step(p) > before)
    {
        assert!(
            rerun.try_wait().expect("wait").is_none(),
            "the rerun after the kill ended early"
        );
        assert!(started.elapsed() < Duration::from_secs(60), "no progress");
        std::thread::sleep(Duration::from_millis(2));
    }
    rerun.kill().expect("kill");
    rerun.wait().expect("reap");
}

/// Flips one seeded bit of `path` at a time, `count` times, and checks that `run` reports
/// the flip naming `path`; restores the byte after each.
fn flips(path: &Path, count: usize, seed: u64, run: &dyn Fn() -> Output, needles: &[&str]) {
    let original = std::fs::read(path).expect("read");
    let mut rng = Rng(seed);
    for i in 0..count {
        let mut b = original.clone();
        let at = (rng.unit() * b.len() as f64) as usize;
        let bit = (rng.unit() * 8.0) as u32;
        b[at] ^= 1 << bit;
        std::fs::write(path, &b).expect("write");
        let o = run();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(
            o.status.code(),
            Some(2),
            "flip {i} at byte {at} bit {bit} of {}: {err}",
            path.display()
        );
        assert!(
            err.contains(s(path)) && needles.iter().any(|n| err.contains(n)),
            "flip {i} at byte {at}: expected the file and one of {needles:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    std::fs::write(path, &original).expect("restore");
}

#[test]
fn flipped_bits_in_tiles_shards_manifests_and_checkpoints_are_named() {
    let m = made();
    let p2 = m.root.join("p2");
    let patches = || {
        let _ = std::fs::remove_dir_all(&p2);
        command(&patch_args(&m.tiles, &p2)).output().expect("spawn")
    };
    let tile = visible(&m.tiles.join("tiles"), ".pdt").remove(0);
    flips(&tile, 12, 11, &patches, &["checksum"]);
    flips(
        &m.tiles.join("manifest.json"),
        12,
        12,
        &patches,
        &["checksum"],
    );

    let m2 = m.root.join("m2");
    let train = || {
        let _ = std::fs::remove_dir_all(&m2);
        command(&train_args(&m.patches, &m2))
            .output()
            .expect("spawn")
    };
    let shard = visible(&m.patches, ".parquet").remove(0);
    // A flip in the footer is caught when it is parsed, before the checksum pass.
    flips(
        &shard,
        12,
        13,
        &train,
        &["checksum", "not a readable Parquet file"],
    );
    flips(
        &m.patches.join("_manifest.json"),
        12,
        14,
        &train,
        &["checksum"],
    );

    // The model's train.json, read by `report` and `run`.
    let report = || {
        command(&["report", s(&m.model), "--out", s(&m.root.join("r"))])
            .output()
            .expect("spawn")
    };
    flips(&m.model.join("train.json"), 12, 15, &report, &["checksum"]);
    // Checkpoints: seeded flips in the newest; each resume warns naming it, falls back to
    // the previous one and goes on (stopped by the test hook after its next checkpoint).
    let m7 = m.root.join("m7");
    let mut c = command(&train_args(&m.patches, &m7));
    c.env("PATCHDICT_TEST_ABORT_AFTER_STEPS", "8");
    let _ = c.output().expect("spawn");
    let dir7 = m7.join("checkpoints");
    let (older, newest) = (
        dir7.join("ckpt-0000000004.bin"),
        dir7.join("ckpt-0000000008.bin"),
    );
    let saved = [
        std::fs::read(&older).expect("ckpt 4"),
        std::fs::read(&newest).expect("ckpt 8"),
    ];
    let mut rng = Rng(16);
    for i in 0..12 {
        let mut b = saved[1].clone();
        let at = (rng.unit() * b.len() as f64) as usize;
        b[at] ^= 1 << ((rng.unit() * 8.0) as u32);
        std::fs::write(&newest, &b).expect("flip");
        let mut c = command(&train_args(&m.patches, &m7));
        c.arg("--resume")
            .env("PATCHDICT_TEST_ABORT_AFTER_STEPS", "8");
        let o = c.output().expect("spawn");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(s(&newest)) && err.contains("falling back") && !err.contains("panicked"),
            "checkpoint flip {i} at byte {at}: {err}"
        );
        // It went on from step 4 and wrote step 8 again, with the same bytes.
        assert_eq!(
            std::fs::read(&newest).expect("ckpt 8"),
            saved[1],
            "flip {i}"
        );
        for e in std::fs::read_dir(&dir7).expect("list") {
            std::fs::remove_file(e.expect("entry").path()).expect("rm");
        }
        std::fs::write(&older, &saved[0]).expect("restore");
        std::fs::write(&newest, &saved[1]).expect("restore");
    }

    // Restored, everything reads again.
    ok(command(&patch_args(&m.tiles, &m.root.join("p3"))));
    ok(command(&[
        "report",
        s(&m.model),
        "--out",
        s(&m.root.join("r")),
    ]));
}
