//! Entry points for the cargo-fuzz targets in `fuzz/` (see `RELIABILITY.md`).
//!
//! Each takes the fuzzer's bytes, writes them to a scratch file and runs the real reader on
//! it. The readers are path-based (they map or stream files), and the path a user's file
//! takes is the one worth fuzzing. An `Err` is the expected outcome for most inputs; a panic,
//! a hang or an allocation sized by an unchecked field is the bug the fuzzer looks for.

use crate::io::{parse_json, read_json};
use crate::points::{open_with, PointChunk, ReadOptions};
use crate::tiles::format::TileFile;
use crate::tiles::manifest::{Journal, Manifest};
use std::path::{Path, PathBuf};

/// One scratch file per process and extension, in RAM where `/dev/shm` exists.
fn scratch(ext: &str, bytes: &[u8]) -> PathBuf {
    let dir = Path::new("/dev/shm");
    let dir = if dir.is_dir() {
        dir.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let path = dir.join(format!("patchdict-fuzz-{}.{ext}", std::process::id()));
    // A failed write is the harness's problem, not the reader's: fail loudly.
    std::fs::write(&path, bytes).expect("cannot write the fuzz scratch file");
    path
}

/// Opens `bytes` as a point file (format from the magic, as always) and reads every point in
/// small chunks, as `info --verify` does.
fn read_points(bytes: &[u8], ext: &str) {
    let path = scratch(ext, bytes);
    let options = ReadOptions {
        chunk_points: 4096,
        ..Default::default()
    };
    if let Ok(mut reader) = open_with(&path, &options) {
        let mut chunk = PointChunk::default();
        while let Ok(n) = reader.read_chunk(&mut chunk) {
            if n == 0 {
                break;
            }
        }
    }
}

/// LAS/LAZ: the header, VLRs, EVLRs and point records.
pub fn las(bytes: &[u8]) {
    if bytes.starts_with(b"LASF") {
        read_points(bytes, "las");
    }
}

/// PLY: the header, then the ASCII or binary body (vertices and faces).
pub fn ply(bytes: &[u8]) {
    if bytes.starts_with(b"ply") {
        read_points(bytes, "ply");
    }
}

/// A tile file: the header, every record's accessors, then the checksum. The accessors run
/// before the checksum on purpose: the header alone must make them safe.
pub fn tile_file(bytes: &[u8]) {
    let path = scratch("tile", bytes);
    if let Ok(t) = TileFile::open(&path) {
        let mut acc = 0.0f64;
        for i in 0..t.len() {
            acc += t.point(i)[0];
            acc += t.source(i) as f64;
            acc += t.normal(i).map_or(0.0, |n| f64::from(n[0]));
        }
        std::hint::black_box(acc);
        let _ = t.verify();
    }
}

/// A training checkpoint. With the first byte even, the bytes are the file as is (the frame
/// checks); odd, the rest is wrapped in a valid frame so that the payload decoder is reached,
/// for a K × n dictionary with K and n from the next two bytes.
pub fn checkpoint(bytes: &[u8]) {
    let Some((&mode, rest)) = bytes.split_first() else {
        return;
    };
    if mode & 1 == 0 {
        let path = scratch("ckpt", rest);
        let _ = crate::dict::train::read_checkpoint_for_fuzzing(&path, 4, 4);
    } else if let [k, n, payload @ ..] = rest {
        let path = scratch("ckpt", &crate::dict::checkpoint::frame(payload));
        let (k, n) = (1 + usize::from(*k % 8), 1 + usize::from(*n % 8));
        let _ = crate::dict::train::read_checkpoint_for_fuzzing(&path, k, n);
    }
}

/// The JSON manifests: the checksum seal, then (checksum or not, so that the fuzzer gets past
/// it) a tiling's `manifest.json` with the checks `patches` makes before using one, a
/// tiling's journal, and a patch folder's `_manifest.json`.
pub fn manifest(bytes: &[u8]) {
    let path = scratch("json", bytes);
    let _ = read_json::<Manifest>(&path);
    if let Ok(m) = parse_json::<Manifest>(&path, bytes) {
        let _ = crate::patches::manifest::check_entries(&path, &m);
    }
    let _ = parse_json::<Journal>(&path, bytes);
    let _ = parse_json::<crate::patches::PatchManifest>(&path, bytes);
}

/// A signal file: the footer checks of `SignalSet::open`, then every row through the direct
/// page decoder (with its hand-over to the Arrow path) and through the Arrow path alone.
/// Where both read the file they must agree bit for bit: a direct decoder that accepts a
/// page the Arrow path reads differently is a bug even without a panic.
pub fn signals(bytes: &[u8]) {
    let_parquet_panics_unwind();
    if !bytes.starts_with(b"PAR1") {
        return;
    }
    let path = scratch("parquet", bytes);
    let Ok(set) = crate::dict::signals::SignalSet::open(&[path], "coeffs") else {
        return;
    };
    let direct = crate::dict::pages::direct_rows(&set, 0);
    let arrow = crate::dict::pages::arrow_rows(&set, 0);
    if let (Ok((d, _)), Ok(a)) = (direct, arrow) {
        assert!(
            d.len() == a.len() && d.iter().zip(&a).all(|(x, y)| x.to_bits() == y.to_bits()),
            "the direct decoder and the Arrow path disagree"
        );
    }
}

/// patchdict catches panics inside the parquet crate where it calls it (`dict::signals`,
/// `dict::pages`) and turns them into errors naming the file. libFuzzer's panic hook aborts
/// on every panic, caught or not, so without this the target would stop at each of the
/// crate's known panics instead of looking for ours. This hook lets a panic located in the
/// parquet crate unwind to that guard and keeps libFuzzer's abort for every other panic;
/// one that escapes the guard still crashes the target (libfuzzer-sys catches it).
fn let_parquet_panics_unwind() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let fuzzer = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !crate::error::panicked_in(info.location(), &["parquet"]) {
                fuzzer(info);
            }
        }));
    });
}
