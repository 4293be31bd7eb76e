//! Hostile inputs: a deterministic mutation corpus made from every real file in
//! `$PATCHDICT_REAL_DATA` (RELIABILITY.md).
//!
//! Each mutant goes through `info --verify`, `convert` and `tile`; mutants of a COPC file
//! made here from `autzen_trim.laz` (`datasets-tools copc`), whose hierarchy and info VLR
//! get structured mutations of their own, also through the window reads `convert --bounds`
//! and `tile --bounds`. Each command must succeed
//! or exit 2 with an `error:` line: never a panic (exit 101) or a signal, never longer than
//! 10 s, never more than 512 MiB of RSS (which is also how an allocation sized by an
//! unchecked header field would show).
//!
//! The default run takes every `STRIDE`-th mutant of the full list, a few hundred;
//! `PATCHDICT_FULL_SUITE=1` runs them all (more than 10,000).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_patchdict");
/// Mutants per real file in the full suite.
const PER_FILE: usize = 480;
/// The default run's sampling of the full list.
const STRIDE: usize = 32;
const TIME_LIMIT: Duration = Duration::from_secs(10);
const RSS_LIMIT_KIB: i64 = 512 * 1024;

fn real_data() -> Option<PathBuf> {
    let dir = PathBuf::from(
        std::env::var("PATCHDICT_REAL_DATA").unwrap_or_else(|_| "../shared/data/real".into()),
    );
    if dir.is_dir() {
        return Some(dir);
    }
    assert!(
        std::env::var("PATCHDICT_REQUIRE_REAL_DATA").as_deref() != Ok("1"),
        "PATCHDICT_REQUIRE_REAL_DATA=1 but {} is missing",
        dir.display()
    );
    eprintln!("skipped: no real data at {}", dir.display());
    None
}

/// SplitMix64, seeded per file and mutant, so any mutant can be rebuilt from its index.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One mutant: what was done (for the failure message) and how to make it from the
/// original. Kept as edits, not bytes, so that the test process stays small: a child's peak
/// RSS as `wait4` reports it includes what it shared with the parent before `exec`.
struct Mutant {
    what: String,
    op: Op,
}

enum Op {
    /// The first `n` bytes.
    Truncate(usize),
    /// Bytes written at offsets.
    Set(Vec<(usize, Vec<u8>)>),
    /// A new PLY header followed by the original from `body` on.
    Header { text: String, body: usize },
    /// Whole new bytes (rare: one edit of an ASCII body).
    Bytes(Vec<u8>),
}

impl Op {
    fn apply(&self, b: &[u8]) -> Vec<u8> {
        match self {
            Op::Truncate(n) => b[..(*n).min(b.len())].to_vec(),
            Op::Set(edits) => {
                let mut m = b.to_vec();
                for (at, v) in edits {
                    put(&mut m, *at, v);
                }
                m
            }
            Op::Header { text, body } => {
                let mut m = text.clone().into_bytes();
                m.extend_from_slice(&b[*body..]);
                m
            }
            Op::Bytes(v) => v.clone(),
        }
    }
}

fn put(b: &mut [u8], at: usize, v: &[u8]) {
    if at + v.len() <= b.len() {
        b[at..at + v.len()].copy_from_slice(v);
    }
}

fn u16_at(b: &[u8], at: usize) -> u64 {
    b.get(at..at + 2)
        .map_or(0, |s| u64::from(u16::from_le_bytes([s[0], s[1]])))
}

fn u32_at(b: &[u8], at: usize) -> u64 {
    b.get(at..at + 4).map_or(0, |s| {
        u64::from(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    })
}

/// The LAS public header's field offsets (LAS 1.4 R15 Table 3; 1.0–1.3 stop earlier), and
/// each VLR header's field offsets after it.
fn las_boundaries(b: &[u8]) -> Vec<usize> {
    let mut v = vec![
        0, 4, 6, 8, 24, 25, 26, 58, 90, 92, 94, 96, 100, 104, 105, 107, 111, 131, 139, 147, 155,
        163, 171, 179, 187, 195, 203, 211, 219, 227, 235, 243, 247, 255, 375,
    ];
    let mut pos = u16_at(b, 94) as usize;
    for _ in 0..u32_at(b, 100).min(64) {
        v.extend([pos, pos + 2, pos + 18, pos + 20, pos + 22, pos + 54]);
        pos += 54 + u16_at(b, pos + 20) as usize;
        if pos >= b.len() {
            break;
        }
    }
    v.retain(|&x| x < b.len());
    v
}

/// The structured mutations of a LAS/LAZ file: truncations at every field boundary, and
/// counts, lengths, formats, scales and offsets set to absurd values.
fn las_structured(b: &[u8]) -> Vec<Mutant> {
    let mut out = Vec::new();
    for at in las_boundaries(b) {
        out.push(Mutant {
            what: format!("truncated at field boundary {at}"),
            op: Op::Truncate(at),
        });
    }
    let mut set = |what: String, at: usize, v: &[u8]| {
        out.push(Mutant {
            what,
            op: Op::Set(vec![(at, v.to_vec())]),
        });
    };
    // Counts: the legacy u32 (107), LAS 1.4's u64 (247), VLRs (100), EVLRs (243); "negative"
    // is the two's-complement pattern a signed reader would see as -1.
    for v in [0u32, 1, 0x7FFF_FFFF, 0x8000_0000, u32::MAX] {
        set(format!("point count (107) = {v}"), 107, &v.to_le_bytes());
        set(format!("VLR count (100) = {v}"), 100, &v.to_le_bytes());
        set(format!("EVLR count (243) = {v}"), 243, &v.to_le_bytes());
        set(format!("offset to points (96) = {v}"), 96, &v.to_le_bytes());
    }
    for v in [1u64 << 40, 1 << 63, u64::MAX] {
        set(
            format!("LAS 1.4 point count (247) = {v}"),
            247,
            &v.to_le_bytes(),
        );
        set(format!("EVLR start (235) = {v}"), 235, &v.to_le_bytes());
        set(format!("waveform start (227) = {v}"), 227, &v.to_le_bytes());
    }
    for v in [0u16, 1, 226, 65535] {
        set(format!("header size (94) = {v}"), 94, &v.to_le_bytes());
    }
    // A point record length that disagrees with the format.
    let len = u16_at(b, 105) as u16;
    for v in [0u16, 1, len.wrapping_sub(1), len.wrapping_add(1), 65535] {
        set(format!("record length (105) = {v}"), 105, &v.to_le_bytes());
    }
    for v in [0u8, 5, 10, 11, 127, 128 | 3, 255] {
        set(format!("point format (104) = {v}"), 104, &[v]);
    }
    // Absurd scales and offsets, and bounds.
    for (name, at) in [("scale x", 131), ("scale y", 139), ("scale z", 147)] {
        for v in [0.0f64, -0.0, f64::NAN, f64::INFINITY, 1e-300, 1e300, -1.0] {
            set(format!("{name} ({at}) = {v}"), at, &v.to_le_bytes());
        }
    }
    for (name, at) in [("offset x", 155), ("max x", 179), ("min z", 219)] {
        for v in [f64::NAN, f64::NEG_INFINITY, 1e308] {
            set(format!("{name} ({at}) = {v}"), at, &v.to_le_bytes());
        }
    }
    for v in [(1, 0), (1, 9), (2, 2), (0, 0)] {
        set(format!("version = {}.{}", v.0, v.1), 24, &[v.0, v.1]);
    }
    // The first VLR's record length: past the end, or zero.
    let first = u16_at(b, 94) as usize;
    if u32_at(b, 100) > 0 {
        for v in [0u16, 65535] {
            set(
                format!("first VLR length = {v}"),
                first + 20,
                &v.to_le_bytes(),
            );
        }
    }
    out
}

/// The structured mutations of a COPC file's info VLR (the first VLR) and root hierarchy
/// page: absurd cube, page offsets and sizes, and entries with bad keys, offsets, sizes and
/// counts (a point count of −1 turns a node into a child-page pointer at its points).
fn copc_structured(b: &[u8]) -> Vec<Mutant> {
    let mut out = Vec::new();
    let info = u16_at(b, 94) as usize + 54;
    let f64_at = |at: usize| {
        b.get(at..at + 8)
            .map_or(0, |s| u64::from_le_bytes(s.try_into().unwrap_or([0; 8])))
    };
    let (root, size) = (f64_at(info + 40) as usize, f64_at(info + 48) as usize);
    let mut set = |what: String, at: usize, v: &[u8]| {
        out.push(Mutant {
            what,
            op: Op::Set(vec![(at, v.to_vec())]),
        });
    };
    for v in [0.0f64, -1.0, f64::NAN, f64::INFINITY, 1e-300, 1e300] {
        set(format!("COPC halfsize = {v}"), info + 24, &v.to_le_bytes());
    }
    set("COPC centre x = NaN".into(), info, &f64::NAN.to_le_bytes());
    let len = b.len() as u64;
    for v in [0u64, 1, root as u64 + 1, len - 8, len, u64::MAX] {
        set(
            format!("COPC root page offset = {v}"),
            info + 40,
            &v.to_le_bytes(),
        );
    }
    for v in [0u64, 31, 33, size as u64 * 2, u64::MAX] {
        set(
            format!("COPC root page size = {v}"),
            info + 48,
            &v.to_le_bytes(),
        );
    }
    let entries = size / 32;
    for e in [0, 1, entries / 2, entries.saturating_sub(1)] {
        let at = root + 32 * e;
        let offset = f64_at(at + 16);
        for v in [-1i32, 31, 99] {
            set(format!("entry {e} level = {v}"), at, &v.to_le_bytes());
        }
        for v in [-1i32, 1 << 30] {
            set(format!("entry {e} key x = {v}"), at + 4, &v.to_le_bytes());
        }
        for v in [
            0u64,
            offset + 1,
            offset.wrapping_sub(1),
            root as u64,
            len,
            u64::MAX,
        ] {
            set(format!("entry {e} offset = {v}"), at + 16, &v.to_le_bytes());
        }
        for v in [-1i32, 0, 1, i32::MAX] {
            set(
                format!("entry {e} byte size = {v}"),
                at + 24,
                &v.to_le_bytes(),
            );
        }
        for v in [-2i32, -1, 0, 1, i32::MAX] {
            set(
                format!("entry {e} point count = {v}"),
                at + 28,
                &v.to_le_bytes(),
            );
        }
    }
    for cut in [root, root + 16, root + size / 2] {
        out.push(Mutant {
            what: format!("truncated at hierarchy byte {cut}"),
            op: Op::Truncate(cut),
        });
    }
    out
}

/// The end of a PLY header (after `end_header\n`), if any.
fn ply_header_end(b: &[u8]) -> Option<usize> {
    let at = b.windows(11).position(|w| w == b"end_header\n")?;
    Some(at + 11)
}

/// The structured mutations of a PLY file: truncations at every header line, wrong types,
/// a missing `end_header`, huge or negative counts, and a huge list count.
fn ply_structured(b: &[u8]) -> Vec<Mutant> {
    let mut out = Vec::new();
    let Some(end) = ply_header_end(b) else {
        return out;
    };
    let header = String::from_utf8_lossy(&b[..end]).into_owned();
    let body = &b[end..];
    let lines: Vec<&str> = header.split_inclusive('\n').collect();
    let mut at = 0;
    for l in &lines {
        out.push(Mutant {
            what: format!("truncated at header byte {at}"),
            op: Op::Truncate(at),
        });
        out.push(Mutant {
            what: format!("truncated mid-line at header byte {}", at + l.len() / 2),
            op: Op::Truncate(at + l.len() / 2),
        });
        at += l.len();
    }
    let with = |what: String, text: String| -> Mutant {
        Mutant {
            what,
            op: Op::Header { text, body: end },
        }
    };
    for (i, l) in lines.iter().enumerate() {
        let words: Vec<&str> = l.split_whitespace().collect();
        let replace_line = |new: String| -> String {
            let mut h = String::new();
            for (j, l2) in lines.iter().enumerate() {
                if j == i {
                    h.push_str(&new);
                } else {
                    h.push_str(l2);
                }
            }
            h
        };
        match words.as_slice() {
            ["element", name, _] => {
                for v in [
                    "0",
                    "-1",
                    "4294967296",
                    "18446744073709551616",
                    "1000000000000",
                    "1e9",
                    "x",
                ] {
                    out.push(with(
                        format!("header line {i}: element {name} {v}"),
                        replace_line(format!("element {name} {v}\n")),
                    ));
                }
            }
            ["property", "list", count, item, name] => {
                for c in ["uint", "int", "float", "double", "list"] {
                    out.push(with(
                        format!("header line {i}: list count type {count} -> {c}"),
                        replace_line(format!("property list {c} {item} {name}\n")),
                    ));
                }
            }
            ["property", ty, name] => {
                for t in ["flot", "double", "uchar", "int128", "list", ""] {
                    out.push(with(
                        format!("header line {i}: property {ty} {name} -> {t}"),
                        replace_line(format!("property {t} {name}\n")),
                    ));
                }
            }
            ["format", f, v] => {
                for g in [
                    "ascii",
                    "binary_little_endian",
                    "binary_big_endian",
                    "binary",
                ] {
                    if g != *f {
                        out.push(with(
                            format!("header line {i}: format {f} -> {g}"),
                            replace_line(format!("format {g} {v}\n")),
                        ));
                    }
                }
                out.push(with(
                    format!("header line {i}: format version 2.0"),
                    replace_line(format!("format {f} 2.0\n")),
                ));
            }
            ["end_header"] => {
                out.push(with("no end_header".into(), replace_line(String::new())));
                out.push(with(
                    "end_header without newline".into(),
                    replace_line("end_header".into()),
                ));
            }
            _ => {}
        }
    }
    // A huge list count where the first face's count is (ASCII: the line after the
    // vertices; binary: past the vertex block when the vertices are fixed-size floats is
    // hard to know, so the byte after each of a few candidate offsets).
    let vertices = lines.iter().find_map(|l| {
        let w: Vec<&str> = l.split_whitespace().collect();
        (w.len() == 3 && w[0] == "element" && w[1] == "vertex")
            .then(|| w[2].parse::<usize>().ok())
            .flatten()
    });
    let has_faces = header.contains("element face");
    if has_faces && header.contains("format ascii") {
        if let Some(nv) = vertices {
            let text = String::from_utf8_lossy(body).into_owned();
            let mut body_lines: Vec<String> =
                text.split_inclusive('\n').map(String::from).collect();
            if nv < body_lines.len() {
                let rest: String = body_lines[nv]
                    .split_once(' ')
                    .map_or(String::new(), |(_, r)| r.to_string());
                body_lines[nv] = format!("4294967295 {rest}");
                let mut m = b[..end].to_vec();
                m.extend(body_lines.concat().into_bytes());
                out.push(Mutant {
                    what: "first face's list count = 4294967295".into(),
                    op: Op::Bytes(m),
                });
            }
        }
    }
    out
}

/// Random damage: truncations anywhere, bit flips and byte sets in the header and the body.
fn random_mutant(b: &[u8], header_len: usize, rng: &mut Rng) -> Mutant {
    let header_len = header_len.clamp(1, b.len().max(1));
    let k = rng.below(5);
    if k == 0 {
        let at = rng.below(b.len());
        return Mutant {
            what: format!("truncated at random offset {at}"),
            op: Op::Truncate(at),
        };
    }
    let in_header = k % 2 == 1;
    let (lo, hi) = if in_header || header_len >= b.len() {
        (0, header_len)
    } else {
        (header_len, b.len())
    };
    let mut edits: Vec<(usize, Vec<u8>)> = Vec::new();
    let mut where_ = Vec::new();
    for _ in 0..1 + rng.below(8) {
        let at = lo + rng.below(hi - lo);
        // Flips compose with earlier edits at the same byte.
        let cur = edits
            .iter()
            .rev()
            .find(|(a, _)| *a == at)
            .map_or(b[at], |(_, v)| v[0]);
        let v = if k >= 3 {
            [0x00, 0xFF, 0x80, 0x7F][rng.below(4)]
        } else {
            cur ^ (1 << rng.below(8))
        };
        edits.push((at, vec![v]));
        where_.push(format!("{at}={v:#04x}"));
    }
    Mutant {
        what: format!(
            "{} in the {} at {}",
            if k >= 3 { "bytes set" } else { "bits flipped" },
            if in_header { "header" } else { "body" },
            where_.join(",")
        ),
        op: Op::Set(edits),
    }
}

/// Every mutant of one file, structured ones first, then random ones up to `PER_FILE`.
fn mutants_of(b: &[u8], seed: u64, copc: bool) -> Vec<Mutant> {
    let b = b.to_vec();
    let (mut v, header_len) = if b.starts_with(b"LASF") {
        let vlr_end = las_boundaries(&b).into_iter().max().unwrap_or(0);
        let mut v = if copc {
            copc_structured(&b)
        } else {
            Vec::new()
        };
        v.extend(las_structured(&b));
        (v, (u32_at(&b, 96) as usize).max(vlr_end).max(227))
    } else {
        (
            ply_structured(&b),
            ply_header_end(&b).unwrap_or(b.len() / 4),
        )
    };
    v.truncate(PER_FILE);
    let mut rng = Rng(seed);
    while v.len() < PER_FILE && !b.is_empty() {
        v.push(random_mutant(&b, header_len, &mut rng));
    }
    v
}

struct Outcome {
    code: Option<i32>,
    signal: Option<i32>,
    stderr: String,
    rss_kib: i64,
    elapsed: Duration,
}

/// Runs `args` with stderr to a file, reaping with `wait4` for the peak RSS and killing it
/// past the time limit.
fn run_limited(args: &[&str], stderr: &Path) -> Outcome {
    let f = std::fs::File::create(stderr).expect("stderr file");
    let child = Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(f)
        .spawn()
        .expect("spawn");
    let pid = child.id() as libc::pid_t;
    let started = Instant::now();
    let mut status = 0;
    // SAFETY: a zeroed rusage is a valid value for wait4 to fill in.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let mut timed_out = false;
    loop {
        // SAFETY: `pid` is our own child, not yet reaped (std's Child is never waited on).
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut ru) };
        if r == pid {
            break;
        }
        assert!(r == 0, "wait4: {}", std::io::Error::last_os_error());
        if started.elapsed() > TIME_LIMIT && !timed_out {
            timed_out = true;
            // SAFETY: signalling our own unreaped child.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let elapsed = started.elapsed();
    drop(child);
    let (code, signal) = if libc::WIFEXITED(status) {
        (Some(libc::WEXITSTATUS(status)), None)
    } else {
        (None, Some(libc::WTERMSIG(status)))
    };
    Outcome {
        code,
        signal,
        stderr: std::fs::read_to_string(stderr).unwrap_or_default(),
        rss_kib: ru.ru_maxrss,
        elapsed,
    }
}

/// What is wrong with one command's outcome, if anything.
fn judge(o: &Outcome) -> Option<String> {
    let first_error = o.stderr.lines().find(|l| l.starts_with("error: "));
    if o.elapsed > TIME_LIMIT {
        return Some(format!("took {:.1} s", o.elapsed.as_secs_f64()));
    }
    if o.rss_kib > RSS_LIMIT_KIB {
        return Some(format!("peak RSS {} MiB", o.rss_kib / 1024));
    }
    if o.stderr.contains("panicked") || o.code == Some(101) {
        return Some(format!("panicked: {}", o.stderr.trim()));
    }
    match (o.code, o.signal) {
        (Some(0), _) => None,
        (Some(2), _) if first_error.is_some() => None,
        (Some(c), _) => Some(format!("exit {c}: {}", o.stderr.trim())),
        (None, s) => Some(format!("killed by signal {s:?}: {}", o.stderr.trim())),
    }
}

#[test]
fn every_mutant_of_every_real_file_fails_cleanly_or_succeeds() {
    let Some(real) = real_data() else {
        return;
    };
    let full = std::env::var("PATCHDICT_FULL_SUITE").as_deref() == Ok("1");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&real)
        .expect("list real data")
        .map(|e| e.expect("entry").path())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "las" | "laz" | "ply"))
        })
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "no LAS/LAZ/PLY file in {}",
        real.display()
    );
    // A COPC file, made here: the real files hold none.
    let dir = tempfile::tempdir().expect("tmp");
    let copc = dir.path().join("autzen.copc.laz");
    datasets_tools::write_copc(
        &real.join("autzen_trim.laz"),
        &copc,
        &datasets_tools::copc::CopcParams {
            depth: 4,
            max_node_points: Some(4000),
        },
    )
    .expect("write a COPC file");
    // A window over the middle fifth of its extent, for the window reads.
    let b = patchdict::points::open(&copc)
        .expect("open the COPC file")
        .info()
        .bounds
        .expect("bounds");
    let at = |a: usize, t: f64| b.min[a] + t * (b.max[a] - b.min[a]);
    let window = format!(
        "{},{},{},{}",
        at(0, 0.4),
        at(1, 0.4),
        at(0, 0.6),
        at(1, 0.6)
    );
    files.push(copc.clone());
    let copc_index = files.len() - 1;
    let copc_structured_count = copc_structured(&std::fs::read(&copc).expect("read")).len();
    // (file, mutant index) pairs in a fixed order; the default run samples every STRIDE-th.
    let mut jobs = Vec::new();
    for fi in 0..files.len() {
        for mi in 0..PER_FILE {
            let global = fi * PER_FILE + mi;
            // Every structured COPC mutant runs by default: they are what the window
            // reader must survive.
            let copc_structured = fi == copc_index && mi < copc_structured_count;
            if full || copc_structured || global % STRIDE == fi % STRIDE {
                jobs.push((fi, mi));
            }
        }
    }
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let counts = Mutex::new([0usize; 2]); // [succeeded, refused] command runs
    let peak_rss = Mutex::new(0i64);
    let originals: Vec<Vec<u8>> = files
        .iter()
        .map(|f| std::fs::read(f).expect("read real file"))
        .collect();
    let all: Vec<Vec<Mutant>> = originals
        .iter()
        .enumerate()
        .map(|(fi, b)| mutants_of(b, 0x6d75_7461 ^ fi as u64, fi == copc_index))
        .collect();
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .min(4);
    std::thread::scope(|s| {
        for w in 0..workers {
            let (jobs, files, originals, all, next, failures, counts, peak_rss, window) = (
                &jobs, &files, &originals, &all, &next, &failures, &counts, &peak_rss, &window,
            );
            let base = dir.path().to_path_buf();
            let root = base.join(format!("w{w}"));
            s.spawn(move || {
                std::fs::create_dir_all(&root).expect("mkdir");
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(fi, mi)) = jobs.get(j) else {
                        break;
                    };
                    let src = &files[fi];
                    let what = &all[fi][mi].what;
                    let bytes = all[fi][mi].op.apply(&originals[fi]);
                    let name = src
                        .file_name()
                        .expect("name")
                        .to_string_lossy()
                        .into_owned();
                    let mutant = root.join(&name);
                    std::fs::write(&mutant, &bytes).expect("write mutant");
                    let out_pq = root.join("out.parquet");
                    let out_tiles = root.join("tiles");
                    let _ = std::fs::remove_dir_all(&out_tiles);
                    let m = mutant.to_str().expect("utf-8");
                    let pq = out_pq.to_str().expect("utf-8");
                    let tiles = out_tiles.to_str().expect("utf-8");
                    let mut runs: Vec<Vec<&str>> = vec![
                        vec!["info", "--verify", m],
                        vec!["convert", m, "--out", pq],
                        vec!["tile", m, "--out", tiles, "--halo", "0.5", "--quiet"],
                    ];
                    if fi == copc_index {
                        runs.push(vec!["convert", m, "--out", pq, "--bounds", window]);
                        runs[2].extend(["--bounds", window]);
                    }
                    for args in runs {
                        let o = run_limited(&args, &root.join("stderr"));
                        {
                            let mut p = peak_rss.lock().expect("rss");
                            *p = (*p).max(o.rss_kib);
                        }
                        match judge(&o) {
                            None => {
                                counts.lock().expect("counts")[usize::from(o.code != Some(0))] += 1
                            }
                            Some(why) => {
                                let keep = base.join(format!("failed-{fi}-{mi}-{name}"));
                                let _ = std::fs::write(&keep, &bytes);
                                failures.lock().expect("failures").push(format!(
                                    "{name} mutant {mi} ({what}), `{}`: {why}",
                                    args[0]
                                ));
                            }
                        }
                    }
                }
            });
        }
    });
    let failures = failures.into_inner().expect("failures");
    let [succeeded, refused] = counts.into_inner().expect("counts");
    eprintln!(
        "{} mutants of {} files ({}): {} command runs succeeded, {} refused with exit 2, {} failed; peak RSS {} MiB",
        jobs.len(),
        files.len(),
        if full { "full suite" } else { "default sample; PATCHDICT_FULL_SUITE=1 for all" },
        succeeded,
        refused,
        failures.len(),
        peak_rss.into_inner().expect("rss") / 1024
    );
    if !failures.is_empty() {
        let kept = dir.keep();
        panic!(
            "{} of {} mutants misbehaved (bytes kept in {}):\n{}",
            failures.len(),
            jobs.len(),
            kept.display(),
            failures[..failures.len().min(30)].join("\n")
        );
    }
    if full {
        assert!(jobs.len() >= 10_000, "only {} mutants", jobs.len());
    }
}

/// The first page offsets of every column chunk of a Parquet file (its dictionary page and
/// its first data page, from the footer).
fn parquet_pages(path: &Path) -> Vec<usize> {
    use parquet::arrow::arrow_reader::{ArrowReaderMetadata, ArrowReaderOptions};
    let f = std::fs::File::open(path).expect("open");
    let m = ArrowReaderMetadata::load(&f, ArrowReaderOptions::new()).expect("metadata");
    let mut out = Vec::new();
    for rg in m.metadata().row_groups() {
        for cc in rg.columns() {
            out.extend(cc.dictionary_page_offset().map(|d| d as usize));
            out.push(cc.data_page_offset() as usize);
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// Mutants of a Parquet file: truncations (evenly spaced, at every page, in the footer),
/// the first 48 bytes after each page start (its thrift header: types, sizes, value
/// counts; and, on an uncompressed v1 page, the 4-byte level lengths that follow) set to
/// 0xff, 0x00 or with the top bit flipped, and random flips anywhere.
fn parquet_mutants(b: &[u8], pages: &[usize], seed: u64) -> Vec<Mutant> {
    let mut out = Vec::new();
    let len = b.len();
    let mut cuts: Vec<usize> = (1..24).map(|i| len * i / 24).collect();
    cuts.extend(pages.iter().flat_map(|&p| [p, p + 3, p + 20]));
    cuts.extend((1..=12).map(|k| len.saturating_sub(k)));
    cuts.sort_unstable();
    cuts.dedup();
    for c in cuts.into_iter().filter(|&c| c < len) {
        out.push(Mutant {
            what: format!("truncated to {c} bytes"),
            op: Op::Truncate(c),
        });
    }
    for &p in pages {
        for k in 0..48 {
            let at = p + k;
            if at >= len {
                break;
            }
            let v = match k % 3 {
                0 => 0xff,
                1 => 0x00,
                _ => b[at] ^ 0x80,
            };
            out.push(Mutant {
                what: format!("byte {at} (page at {p} + {k}) set to {v:#04x}"),
                op: Op::Set(vec![(at, vec![v])]),
            });
        }
    }
    let mut rng = Rng(seed);
    for _ in 0..64 {
        let at = rng.below(len);
        let v = (rng.next() & 0xff) as u8;
        out.push(Mutant {
            what: format!("byte {at} set to {v:#04x}"),
            op: Op::Set(vec![(at, vec![v])]),
        });
    }
    out
}

/// A signal file as another writer makes one: the parquet crate's ArrowWriter with a small
/// dictionary limit (dictionary pages, then PLAIN ones, as pyarrow writes real signals),
/// uncompressed so that mutants reach the level streams, `version` 1 or 2 pages.
fn write_signal_file(path: &Path, rows: usize, n: usize, v2: bool) {
    use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
    use arrow_array::RecordBatch;
    use arrow_schema::{Field, Schema};
    use parquet::file::properties::{WriterProperties, WriterVersion};
    use std::sync::Arc;
    let mut b = FixedSizeListBuilder::new(Float32Builder::new(), n as i32);
    let mut rng = Rng(99);
    for _ in 0..rows {
        for _ in 0..n {
            b.values()
                .append_value((rng.below(2000) as f32 - 1000.0) / 250.0);
        }
        b.append(true);
    }
    let col = b.finish();
    let schema = Arc::new(Schema::new(vec![Field::new(
        "coeffs",
        arrow_array::Array::data_type(&col).clone(),
        true,
    )]));
    let batch = RecordBatch::try_new(schema.clone(), vec![Arc::new(col)]).expect("batch");
    let props = WriterProperties::builder()
        .set_dictionary_page_size_limit(1024)
        .set_data_page_size_limit(4096)
        .set_max_row_group_row_count(Some(rows / 2))
        .set_writer_version(if v2 {
            WriterVersion::PARQUET_2_0
        } else {
            WriterVersion::PARQUET_1_0
        })
        .build();
    let f = std::fs::File::create(path).expect("create");
    let mut w = parquet::arrow::ArrowWriter::try_new(f, schema, Some(props)).expect("writer");
    w.write(&batch).expect("write");
    w.close().expect("close");
}

/// Mutants of Parquet signal files (a patch shard, and v1 and v2 files from the parquet
/// crate's writer) through `train` and `encode`: the direct page decoder and the Arrow
/// path behind it must survive them like every other reader. Needs no real data.
#[test]
fn parquet_mutants_fail_cleanly_or_succeed() {
    let full = std::env::var("PATCHDICT_FULL_SUITE").as_deref() == Ok("1");
    let dir = tempfile::tempdir().expect("tmp");
    let d = dir.path();
    let ds = |p: &Path| p.to_str().expect("utf-8").to_string();
    let run_ok = |args: &[&str]| {
        let o = Command::new(BIN).args(args).output().expect("spawn");
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    // A patch shard: G = 4, so n = 16 like the signal files.
    let las = d.join("scan.las");
    datasets_tools::write_terrain(&las, 6000, 1.0, 7).expect("terrain");
    let tiles = d.join("t");
    run_ok(&[
        "tile",
        &ds(&las),
        "--out",
        &ds(&tiles),
        "--halo",
        "14",
        "--quiet",
    ]);
    let patches = d.join("p");
    run_ok(&[
        "patches",
        &ds(&tiles),
        "--out",
        &ds(&patches),
        "--radius",
        "2",
        "--grid",
        "4",
        "--min-points",
        "3",
        "--quiet",
    ]);
    let mut shards: Vec<PathBuf> = std::fs::read_dir(&patches)
        .expect("list")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    shards.sort();
    let shard = d.join("shard.parquet");
    std::fs::copy(&shards[0], &shard).expect("copy shard");
    let (v1, v2) = (d.join("signals-v1.parquet"), d.join("signals-v2.parquet"));
    write_signal_file(&v1, 600, 16, false);
    write_signal_file(&v2, 600, 16, true);
    let model = d.join("model");
    train_small_model(&v1, &model);
    let files = [shard, v1, v2];
    // Every `stride`-th mutant by default: about 130 mutants, two commands each. Several
    // row groups each, so that truncations and header mutants land on more than one page.
    let stride = if full { 1 } else { 24 };
    mutate_parquet_files(dir, &files, &model, stride, 3, 0x7071, "Parquet");
}

/// Mutants of signal files as pyarrow, Polars and DuckDB write them, through `train` and
/// `encode` like the parquet crate's files above. `PATCHDICT_FOREIGN_PARQUET=DIR` names the
/// folder `tests/python/foreign_signals.py DIR 600 16` writes (CI does, in its Python
/// phase); skipped when unset. The model is trained on the folder's first file.
#[test]
fn foreign_parquet_mutants_fail_cleanly_or_succeed() {
    let Ok(src) = std::env::var("PATCHDICT_FOREIGN_PARQUET") else {
        eprintln!("PATCHDICT_FOREIGN_PARQUET is not set: skipped");
        return;
    };
    let full = std::env::var("PATCHDICT_FULL_SUITE").as_deref() == Ok("1");
    let dir = tempfile::tempdir().expect("tmp");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&src)
        .expect("list the foreign files")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 10,
        "{src}: only {} Parquet files",
        files.len()
    );
    let model = dir.path().join("model");
    train_small_model(&files[0], &model);
    // Every 40th mutant of each file by default: about 150 in all, two commands each.
    let stride = if full { 1 } else { 40 };
    mutate_parquet_files(dir, &files, &model, stride, 1, 0xf0e1, "foreign Parquet");
}

/// `train`'s options for the Parquet mutants: a model of 8 atoms, 2 a signal, one epoch.
const SMALL_TRAIN: [&str; 7] = [
    "--atoms",
    "8",
    "--sparsity",
    "2",
    "--epochs",
    "1",
    "--quiet",
];

/// The model the Parquet mutants are encoded with, trained on `input`.
fn train_small_model(input: &Path, model: &Path) {
    let o = Command::new(BIN)
        .arg("train")
        .arg(input)
        .arg("--out")
        .arg(model)
        .args(SMALL_TRAIN)
        .output()
        .expect("spawn");
    assert!(
        o.status.success(),
        "train {}: {}",
        input.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs every `stride`-th Parquet mutant of each of `files` (each with at least
/// `min_pages` page starts in its footer) through `train` and through `encode --model
/// model`, on up to four workers in `dir`, and fails on any run that panics, times out,
/// overspends memory, or refuses without naming the file.
fn mutate_parquet_files(
    dir: tempfile::TempDir,
    files: &[PathBuf],
    model: &Path,
    stride: usize,
    min_pages: usize,
    seed: u64,
    label: &str,
) {
    let d = dir.path();
    let mut jobs = Vec::new();
    let originals: Vec<Vec<u8>> = files
        .iter()
        .map(|f| std::fs::read(f).expect("read"))
        .collect();
    for (fi, f) in files.iter().enumerate() {
        let b = &originals[fi];
        let pages = parquet_pages(f);
        assert!(
            pages.len() >= min_pages,
            "{}: {} pages",
            f.display(),
            pages.len()
        );
        for (mi, m) in parquet_mutants(b, &pages, seed ^ fi as u64)
            .into_iter()
            .enumerate()
        {
            if mi % stride == fi % stride {
                jobs.push((fi, m));
            }
        }
    }
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let counts = Mutex::new([0usize; 2]);
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .min(4);
    std::thread::scope(|s| {
        for w in 0..workers {
            let (jobs, files, originals, next, failures, counts, model) =
                (&jobs, &files, &originals, &next, &failures, &counts, &model);
            let root = d.join(format!("w{w}"));
            s.spawn(move || {
                std::fs::create_dir_all(&root).expect("mkdir");
                while let Some((fi, m)) = jobs.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let (what, bytes) = (&m.what, &m.op.apply(&originals[*fi]));
                    let name = files[*fi]
                        .file_name()
                        .expect("name")
                        .to_string_lossy()
                        .into_owned();
                    let mutant = root.join(&name);
                    std::fs::write(&mutant, bytes).expect("write mutant");
                    let m = mutant.to_str().expect("utf-8");
                    let (out_m, out_c) = (root.join("m"), root.join("c"));
                    let _ = std::fs::remove_dir_all(&out_m);
                    let (om, oc) = (
                        out_m.to_str().expect("utf-8"),
                        out_c.to_str().expect("utf-8"),
                    );
                    let mdl = model.to_str().expect("utf-8");
                    let runs: [Vec<&str>; 2] = [
                        [["train", m, "--out", om].as_slice(), &SMALL_TRAIN].concat(),
                        vec!["encode", m, "--model", mdl, "--out", oc, "--quiet"],
                    ];
                    for args in runs {
                        let o = run_limited(&args, &root.join("stderr"));
                        let why = judge(&o).or_else(|| {
                            // A refusal must name the file it refuses.
                            (o.code == Some(2) && !o.stderr.contains(&name)).then(|| {
                                format!("error without the file name: {}", o.stderr.trim())
                            })
                        });
                        match why {
                            None => {
                                counts.lock().expect("counts")[usize::from(o.code != Some(0))] += 1
                            }
                            Some(why) => {
                                let keep = d.join(format!("failed-{fi}-{name}"));
                                let _ = std::fs::write(&keep, bytes);
                                failures
                                    .lock()
                                    .expect("failures")
                                    .push(format!("{name} ({what}), `{}`: {why}", args[0]));
                            }
                        }
                    }
                }
            });
        }
    });
    let failures = failures.into_inner().expect("failures");
    let [succeeded, refused] = counts.into_inner().expect("counts");
    eprintln!(
        "{} {label} mutants of {} files: {succeeded} command runs succeeded, {refused} refused with exit 2, {} failed",
        jobs.len(),
        files.len(),
        failures.len()
    );
    if !failures.is_empty() {
        let kept = dir.keep();
        panic!(
            "{} {label} mutant runs misbehaved (bytes kept in {}):\n{}",
            failures.len(),
            kept.display(),
            failures[..failures.len().min(30)].join("\n")
        );
    }
}
