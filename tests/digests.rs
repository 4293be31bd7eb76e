//! Byte identity of every output across refactors: `benches/digests.py` runs the demo,
//! `configs/paper-scales.toml` and the README tour's stages on `autzen_trim.laz` with this build's
//! binary, and its digests (timings and input mtimes normalised, see the script) must equal
//! `benches/digests.expected`. A change that is meant to change outputs regenerates that
//! file in the same commit and says why:
//!
//! ```sh
//! python3 benches/digests.py --patchdict target/debug/patchdict --work target/digests > benches/digests.expected
//! ```

use std::path::Path;
use std::process::Command;

mod common;

#[test]
fn outputs_match_the_recorded_digests() {
    let Some(data) = common::real_data() else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let work = Path::new(env!("CARGO_TARGET_TMPDIR")).join("digests");
    let out = Command::new("python3")
        .arg(root.join("benches/digests.py"))
        .arg("--patchdict")
        .arg(env!("CARGO_BIN_EXE_patchdict"))
        .arg("--work")
        .arg(&work)
        .arg("--data")
        .arg(&data)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "digests.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let now = String::from_utf8(out.stdout).expect("utf-8");
    let want = std::fs::read_to_string(root.join("benches/digests.expected")).expect("expected");
    let differ: Vec<String> = want
        .lines()
        .zip(now.lines())
        .filter(|(a, b)| a != b)
        .map(|(a, b)| format!("  expected {a}\n  got      {b}"))
        .collect();
    assert!(
        differ.is_empty() && want.lines().count() == now.lines().count(),
        "{} of {} outputs differ from benches/digests.expected ({} now):\n{}",
        differ.len(),
        want.lines().count(),
        now.lines().count(),
        differ.join("\n")
    );
}
