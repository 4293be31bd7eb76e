//! Crash and fault injection across the stages (RELIABILITY.md).
//!
//! - The kill harness runs `tile`, `patches`, `train` and `run` on generated data, sends
//!   SIGKILL at seeded random moments (at least [`KILLS`] per stage), checks after every
//!   kill that each output that exists is whole, reruns to completion, and compares the
//!   final bytes with an uninterrupted run's.
//! - Faults: a file-size limit (`ulimit -f`, standing in for a full disk), an output path
//!   that cannot be created, inputs removed or changed between runs, and a second process
//!   on a locked folder. Each must fail with a clear error, leave what exists intact, and let
//!   the rerun succeed once the cause is gone.
//! - Corruption: flipped bits in a tile file, a shard and the manifests are reported with
//!   the file's name; in a checkpoint, training warns naming it and falls back.

use patchdict::tiles::format::TileFile;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
mod common;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_patchdict");

/// Kills per stage.
const KILLS: usize = 20;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// SplitMix64: the kill moments are seeded, so a failure replays.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// patchdict with `args`, stdin closed.
fn command<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Command {
    let mut c = Command::new(BIN);
    c.args(args).stdin(Stdio::null());
    c
}

fn ok(mut c: Command) -> Output {
    let o = c.output().expect("spawn");
    assert!(
        o.status.success(),
        "{c:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Runs `c`, expecting failure with exit code `code` and `needles` in the error.
fn fails(mut c: Command, code: i32, needles: &[&str]) -> String {
    let o = c.output().expect("spawn");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "{c:?}: {err}");
    assert!(err.contains("error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected `{n}` in: {err}");
    }
    err
}

/// Every file under `dir` (relative path → bytes), but for timings and locks.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries {
            let p = e.expect("entry").path();
            if p.is_dir() {
                // A tiling's journal records its own resume history; not an output.
                if !p.ends_with(".work") {
                    walk(root, &p, out);
                }
                continue;
            }
            let name = p.file_name().expect("name").to_string_lossy().into_owned();
            // Timings live only in train.json and metrics.csv (and the run's report.md and
            // convergence chart draw none of them, but report.md quotes seconds).
            if matches!(
                name.as_str(),
                "train.json" | "metrics.csv" | ".lock" | "report.md"
            ) {
                continue;
            }
            let rel = p.strip_prefix(root).expect("prefix");
            out.insert(
                rel.to_string_lossy().into_owned(),
                std::fs::read(&p).expect("read"),
            );
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// Temporaries: patchdict writes every output as a hidden `.NAME.partial-PID` (or, for
/// generated data, `.NAME.partial.EXT`) and renames it into place.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten() {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().contains(".partial") {
                out.push(p);
            }
        }
    }
    out
}

fn visible(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            let n = p.file_name().expect("name").to_string_lossy();
            !n.starts_with('.') && n.ends_with(ext)
        })
        .collect();
    v.sort();
    v
}

/// Whatever of a tiling exists is whole: each tile file passes its checksum, and a manifest
/// (sealed) lists tiles that exist with the checksums they have.
fn check_tiles(dir: &Path) -> usize {
    let tiles = visible(&dir.join("tiles"), ".pdt");
    for p in &tiles {
        let t = TileFile::open(p).unwrap_or_else(|e| panic!("{e}"));
        t.verify().unwrap_or_else(|e| panic!("{e}"));
    }
    let m = dir.join("manifest.json");
    if m.exists() {
        let m = patchdict::tiles::manifest::Manifest::read(&m).unwrap_or_else(|e| panic!("{e}"));
        for t in &m.tiles {
            let f = TileFile::open(&dir.join(&t.file)).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(format!("{:016x}", f.checksum()), t.checksum, "{}", t.file);
        }
    }
    // Progress a kill interrupted: tiles, or (binning) spill files the journal lists.
    tiles.len() + usize::from(dir.join(".work/journal.json").exists())
}

/// Whatever of a patch folder exists is whole: every visible shard has a readable footer,
/// and a manifest lists shards whose bytes hash to what it records.
fn check_patches(dir: &Path) -> usize {
    let shards = visible(dir, ".parquet");
    for p in &shards {
        let f = std::fs::File::open(p).expect("open");
        parquet::file::reader::SerializedFileReader::new(f)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    let m = dir.join("_manifest.json");
    if m.exists() {
        let m: patchdict::patches::PatchManifest =
            patchdict::io::read_json(&m).unwrap_or_else(|e| panic!("{e}"));
        for s in &m.shards {
            s.verify(dir).unwrap_or_else(|e| panic!("{e}"));
        }
    }
    shards.len()
}

/// Whatever of a model folder exists is whole: checkpoints verify, the dictionary files read
/// back, and train.json is sealed.
fn check_model(dir: &Path) -> usize {
    let checkpoints = visible(&dir.join("checkpoints"), ".bin");
    for p in &checkpoints {
        patchdict::dict::checkpoint::read(p).unwrap_or_else(|e| panic!("{e}"));
    }
    if dir.join("dictionary.npy").exists() {
        patchdict::dict::output::read_npy(&dir.join("dictionary.npy"))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    if dir.join("dictionary.parquet").exists() {
        let f = std::fs::File::open(dir.join("dictionary.parquet")).expect("open");
        parquet::file::reader::SerializedFileReader::new(f).expect("dictionary.parquet");
    }
    if dir.join("train.json").exists() {
        patchdict::dict::output::read_train_json(dir).unwrap_or_else(|e| panic!("{e}"));
    }
    checkpoints.len()
}

/// Starts `make(victim, attempt)`, kills it at seeded random moments in
/// `[0.02, 1.2] × the reference time`, checks `check(victim)` after each kill (it verifies
/// what exists and returns how many whole outputs it found), and reruns until a run
/// completes; repeats from an empty folder until `KILLS` kills have landed on a running
/// process. Every episode must end with the reference's bytes and no temporaries, and some
/// kills must have interrupted a run that had already written something. Returns the kills.
fn kill_harness(
    stage: &str,
    seed: u64,
    root: &Path,
    make: &dyn Fn(&Path, usize) -> Command,
    check: &dyn Fn(&Path) -> usize,
) -> usize {
    let reference = root.join(format!("{stage}-ref"));
    std::fs::create_dir_all(&reference).expect("mkdir");
    let t = Instant::now();
    ok(make(&reference, 0));
    let t_ref = t.elapsed().as_secs_f64();
    let want = tree(&reference);
    assert!(!want.is_empty());
    let mut rng = Rng(seed);
    let (mut kills, mut episodes, mut runs, mut mid_work) = (0, 0, 0, 0);
    while kills < KILLS {
        let victim = root.join(format!("{stage}-victim{episodes}"));
        std::fs::create_dir_all(&victim).expect("mkdir");
        let mut attempt = 0;
        loop {
            assert!(attempt < 400, "{stage}: never finished after {kills} kills");
            let mut child = make(&victim, attempt)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .expect("spawn");
            runs += 1;
            let deadline = Duration::from_secs_f64((0.02 + 1.18 * rng.unit()) * t_ref);
            let started = Instant::now();
            let exited = loop {
                if child.try_wait().expect("wait").is_some() {
                    break true;
                }
                if started.elapsed() >= deadline {
                    break false;
                }
                std::thread::sleep(Duration::from_millis(1));
            };
            if exited {
                let o = child.wait_with_output().expect("output");
                assert!(
                    o.status.success(),
                    "{stage} rerun after {kills} kills: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
                break;
            }
            child.kill().expect("SIGKILL");
            let status = child.wait().expect("reap");
            // A child that exited on its own just before the signal is not a kill.
            if std::os::unix::process::ExitStatusExt::signal(&status) != Some(libc::SIGKILL) {
                assert!(status.success(), "{stage}: {status}");
                break;
            }
            kills += 1;
            attempt += 1;
            if check(&victim) > 0 {
                mid_work += 1;
            }
        }
        assert_eq!(
            tree(&victim).keys().collect::<Vec<_>>(),
            want.keys().collect::<Vec<_>>(),
            "{stage}: the files after {kills} kills"
        );
        for (name, bytes) in tree(&victim) {
            assert!(
                want[&name] == bytes,
                "{stage}: {name} differs after {kills} kills"
            );
        }
        let left = temporaries(&victim);
        assert!(left.is_empty(), "{stage}: temporaries left: {left:?}");
        episodes += 1;
    }
    eprintln!(
        "{stage}: {kills} kills survived ({mid_work} after outputs were written) over {episodes} episodes, {runs} runs (reference {t_ref:.2} s)"
    );
    assert!(
        mid_work * 4 >= kills,
        "{stage}: only {mid_work} of {kills} kills interrupted a run with outputs"
    );
    kills
}

/// A terrain scan of `points` points (1 point per m²) and its tiling, made once per test.
fn scan(dir: &Path, points: u64) -> PathBuf {
    let las = dir.join("scan.las");
    datasets_tools::write_terrain(&las, points, 1.0, 7).expect("terrain");
    las
}

fn tile_args(las: &Path, out: &Path) -> Vec<String> {
    tile_args_sized(las, out, "60")
}

fn tile_args_sized(las: &Path, out: &Path, size: &str) -> Vec<String> {
    [
        "tile",
        s(las),
        "--out",
        s(out),
        "--halo",
        "9",
        "--tile-size",
        size,
        "--checkpoint-points",
        "20000",
        "--quiet",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect()
}

fn patch_args(tiles: &Path, out: &Path) -> Vec<String> {
    patch_args_rows(tiles, out, "2000")
}

fn patch_args_rows(tiles: &Path, out: &Path, rows: &str) -> Vec<String> {
    [
        "patches",
        s(tiles),
        "--out",
        s(out),
        "--radius",
        "1.2",
        "--grid",
        "8",
        // One point per m²: a ball of R = 1.2 holds about 4.5 points, and these tests are
        // about bytes, not shapes.
        "--min-points",
        "3",
        "--shard-rows",
        rows,
        "--quiet",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect()
}

fn train_args(patches: &Path, out: &Path) -> Vec<String> {
    [
        "train",
        s(patches),
        "--out",
        s(out),
        "--atoms",
        "32",
        "--sparsity",
        "3",
        "--batch-size",
        "256",
        "--checkpoint-every",
        "4",
        "--epochs",
        "2",
        "--tolerance",
        "0",
        "--quiet",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect()
}

#[test]
fn kill_9_at_random_moments_in_every_stage_then_rerun_gives_the_same_bytes() {
    let dir = tempfile::tempdir().expect("tmp");
    let las = scan(dir.path(), 150_000);
    // The tile stage gets a bigger scan of its own, so that a run lasts long enough for
    // kills to land all through binning and assembly.
    let big = dir.path().join("big.las");
    datasets_tools::write_terrain(&big, 600_000, 1.0, 8).expect("terrain");
    let mut kills = BTreeMap::new();

    // tile: reruns alternate threads, so resume points fall in other chunkings too.
    let threads = ["1", "2"];
    kills.insert(
        "tile",
        kill_harness(
            "tile",
            1,
            dir.path(),
            &|out, attempt| {
                let mut c = command(&tile_args(&big, out));
                c.args(["--threads", threads[attempt % 2]]);
                c
            },
            &check_tiles,
        ),
    );
    let tiles = dir.path().join("tiles");
    ok(command(&tile_args(&las, &tiles)));

    kills.insert(
        "patches",
        kill_harness(
            "patches",
            2,
            dir.path(),
            &|out, attempt| {
                let mut c = command(&patch_args(&tiles, out));
                c.args(["--threads", threads[attempt % 2]]);
                c
            },
            &check_patches,
        ),
    );
    let patches = dir.path().join("patches-ref");

    kills.insert(
        "train",
        kill_harness(
            "train",
            3,
            dir.path(),
            &|out, attempt| {
                let mut c = command(&train_args(&patches, out));
                c.args(["--threads", threads[attempt % 2]]);
                if attempt > 0 {
                    c.arg("--resume");
                }
                c
            },
            &check_model,
        ),
    );

    // run: the built-in demo, in the victim folder.
    kills.insert(
        "run",
        kill_harness(
            "run",
            4,
            dir.path(),
            &|out, _| {
                let mut c = command(&["run", "-q"]);
                c.current_dir(out);
                c
            },
            &|out| {
                let d = out.join("patchdict-demo/demo");
                check_tiles(&d.join("tiles-terrain"))
                    + check_patches(&d.join("patches-terrain"))
                    + check_model(&d.join("model"))
            },
        ),
    );
    eprintln!("kills survived: {kills:?}");
}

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
