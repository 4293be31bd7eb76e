//! Kill -9 across the stages (RELIABILITY.md); the other faults are in `faults.rs`, the
//! harness in `common/stages.rs`.
//!
//! - The kill harness runs `tile`, `patches`, `train` and `run` on generated data, sends
//!   SIGKILL at seeded random moments (at least [`KILLS`] per stage), checks after every
//!   kill that each output that exists is whole, reruns to completion, and compares the
//!   final bytes with an uninterrupted run's.

mod common;
use common::stages::*;
use std::collections::BTreeMap;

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
