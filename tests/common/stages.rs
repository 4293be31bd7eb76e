//! The stage harness shared by `crash.rs` (kills) and `faults.rs` (full disks, changed
//! inputs, locks, corruption): commands for each stage on generated terrain, checks that
//! whatever of an output exists is whole, and the seeded kill harness.

use patchdict::tiles::format::TileFile;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_patchdict");

/// Kills per stage.
pub const KILLS: usize = 20;

pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// SplitMix64: the kill moments are seeded, so a failure replays.
pub struct Rng(pub u64);

impl Rng {
    pub fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// patchdict with `args`, stdin closed.
pub fn command<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Command {
    let mut c = Command::new(BIN);
    c.args(args).stdin(Stdio::null());
    c
}

pub fn ok(mut c: Command) -> Output {
    let o = c.output().expect("spawn");
    assert!(
        o.status.success(),
        "{c:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Runs `c`, expecting failure with exit code `code` and `needles` in the error.
pub fn fails(mut c: Command, code: i32, needles: &[&str]) -> String {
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
pub fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    pub fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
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
pub fn temporaries(dir: &Path) -> Vec<PathBuf> {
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

pub fn visible(dir: &Path, ext: &str) -> Vec<PathBuf> {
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
pub fn check_tiles(dir: &Path) -> usize {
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
pub fn check_patches(dir: &Path) -> usize {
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
pub fn check_model(dir: &Path) -> usize {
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
pub fn kill_harness(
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
pub fn scan(dir: &Path, points: u64) -> PathBuf {
    let las = dir.join("scan.las");
    datasets_tools::write_terrain(&las, points, 1.0, 7).expect("terrain");
    las
}

pub fn tile_args(las: &Path, out: &Path) -> Vec<String> {
    tile_args_sized(las, out, "60")
}

pub fn tile_args_sized(las: &Path, out: &Path, size: &str) -> Vec<String> {
    [
        "tile",
        s(las),
        "--out",
        s(out),
        "--halo",
        "14",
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

pub fn patch_args(tiles: &Path, out: &Path) -> Vec<String> {
    patch_args_rows(tiles, out, "2000")
}

pub fn patch_args_rows(tiles: &Path, out: &Path, rows: &str) -> Vec<String> {
    [
        "patches",
        s(tiles),
        "--out",
        s(out),
        "--radius",
        "2",
        "--grid",
        "8",
        // One point per m²: a ball of R = 2 holds about 12 points, and these tests are about
        // bytes, not shapes. (The halo, 14, is the 2R + 7S = 6.62R this needs.)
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

pub fn train_args(patches: &Path, out: &Path) -> Vec<String> {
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
