//! Helpers shared by the integration tests: running the binary and checking how it ended,
//! the real-data folder, and a per-file size limit for the full-disk tests. Each test
//! crate uses only some of them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub mod scans;
pub mod stages;

/// The `patchdict` binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_patchdict");

/// Runs `patchdict ARGS` and returns how it ended.
pub fn patchdict(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("spawn patchdict")
}

/// Runs `patchdict ARGS`, which must succeed without a panic; returns its stdout.
pub fn ok(args: &[&str]) -> String {
    let out = patchdict(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `patchdict ARGS`, which must exit with `code`, without a panic, with `needle` in
/// its stderr; returns the stderr.
pub fn fails(args: &[&str], code: i32, needle: &str) -> String {
    let out = patchdict(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(code), "{args:?}: {err}");
    assert!(err.contains(needle), "expected `{needle}` in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// A path as a `&str` argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// The real-data folder, `$PATCHDICT_REAL_DATA` (default `../shared/data/real`), if it
/// holds its README. Absent, the caller skips, unless `PATCHDICT_REQUIRE_REAL_DATA=1` (as
/// `.ci/run` sets), which makes that a failure.
pub fn real_data() -> Option<PathBuf> {
    let dir = std::env::var_os("PATCHDICT_REAL_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real"));
    if dir.join("README.md").is_file() {
        return Some(dir);
    }
    assert_ne!(
        std::env::var("PATCHDICT_REQUIRE_REAL_DATA").as_deref(),
        Ok("1"),
        "PATCHDICT_REQUIRE_REAL_DATA=1 but {} has no README.md: set PATCHDICT_REAL_DATA",
        dir.display()
    );
    eprintln!(
        "skipping: no real data at {} (set PATCHDICT_REAL_DATA)",
        dir.display()
    );
    None
}

/// Runs `c` under a per-file size limit of `limit` bytes, as `ulimit -f` sets it.
pub fn with_fsize_limit(c: &mut Command, limit: u64) {
    // SAFETY: setrlimit is async-signal-safe and changes only the child's own limit.
    unsafe {
        use std::os::unix::process::CommandExt;
        c.pre_exec(move || {
            let rl = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &rl) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}
