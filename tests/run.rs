//! `patchdict run`: the built-in demo end to end, kill and rerun to the same bytes, and
//! config errors that name the key.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

const BIN: &str = env!("CARGO_BIN_EXE_patchdict");

fn run_in(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .current_dir(dir)
        .arg("run")
        .args(args)
        .output()
        .expect("spawn")
}

fn png_ok(path: &Path) -> (u32, u32) {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut r = png::Decoder::new(std::io::BufReader::new(f))
        .read_info()
        .expect("PNG header");
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).expect("PNG data");
    (info.width, info.height)
}

#[test]
fn demo_runs_with_no_arguments_and_writes_every_report_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let o = run_in(dir.path(), &["--json", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let rep = dir.path().join("patchdict-demo/demo/report");
    // 64 atoms: 8 × 8 cells of 72 px plus margins and the colour bar.
    assert_eq!(
        png_ok(&rep.join("atoms.png")),
        (16 + 8 * 76 + 90, 44 + 8 * 76 + 16)
    );
    assert_eq!(png_ok(&rep.join("singular_values.png")), (720, 420));
    // RMSE above, the held-out surface error against the plane and PCA-s below.
    assert_eq!(png_ok(&rep.join("convergence.png")), (720, 800));
    // 8 sample patches, 2 to a row of three 150-px panels and a colour bar.
    assert_eq!(
        png_ok(&rep.join("patches.png")),
        (16 + 2 * (3 * 162 + 84), 64 + 4 * 190)
    );
    // The report finds each sample's support again in the tiles: the ball within R of the
    // seed holds exactly the points the row says it was fitted from.
    let o = Command::new(env!("CARGO_BIN_EXE_patchdict"))
        .arg("report")
        .arg(dir.path().join("patchdict-demo/demo/model"))
        .arg("--out")
        .arg(dir.path().join("again"))
        .arg("--json")
        .output()
        .expect("report");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rj: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let samples = rj["samples"].as_array().expect("samples");
    assert_eq!(samples.len(), 8, "{rj}");
    for s in samples {
        assert_eq!(s["points_found"], s["support_points"], "{s}");
        assert!(s["code_error"].as_f64().expect("error") < 1.5, "{s}");
    }
    assert!(std::fs::read_to_string(rep.join("report.md"))
        .expect("md")
        .contains("(patches.png)"));
    assert_eq!(
        png_ok(&rep.join("principal_atoms.png")),
        (16 + 4 * 166 + 90, 230)
    );
    assert!(rep.join("report.md").exists());
    let r = &j["results"][0];
    assert!(r["rows"].as_u64().expect("rows") > 1000, "{r}");
    assert!(r["heldout_rmse"].as_f64().expect("rmse").is_finite());
    // A second run skips the finished stages and changes nothing.
    let before =
        std::fs::read(dir.path().join("patchdict-demo/demo/model/dictionary.npy")).expect("npy");
    let o = run_in(dir.path(), &["--json", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let train = j["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .find(|s| s["stage"] == "train")
        .expect("train stage");
    assert!(
        train["detail"]
            .as_str()
            .expect("detail")
            .contains("already complete"),
        "{train}"
    );
    assert_eq!(
        std::fs::read(dir.path().join("patchdict-demo/demo/model/dictionary.npy")).expect("npy"),
        before
    );
}

#[test]
fn killed_run_reruns_to_the_same_dictionary() {
    let dir = tempfile::tempdir().expect("tmp");
    let reference = dir.path().join("ref");
    std::fs::create_dir_all(&reference).expect("dir");
    let o = run_in(&reference, &["-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let want =
        std::fs::read(reference.join("patchdict-demo/demo/model/dictionary.npy")).expect("npy");
    let killed = dir.path().join("killed");
    std::fs::create_dir_all(&killed).expect("dir");
    let mut kills = 0;
    for (i, delay) in [60u64, 150, 250, 400, 600, 900].iter().enumerate() {
        let mut child = Command::new(BIN)
            .current_dir(&killed)
            .args(["run", "-q"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        std::thread::sleep(Duration::from_millis(*delay));
        if child.try_wait().expect("wait").is_none() {
            child.kill().expect("kill -9");
            let _ = child.wait();
            kills += 1;
        } else if i > 0 {
            break;
        }
    }
    assert!(kills >= 1, "no kill landed");
    let o = run_in(&killed, &["-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(killed.join("patchdict-demo/demo/model/dictionary.npy")).expect("npy"),
        want,
        "after {kills} kills"
    );
}

#[test]
fn invalid_configs_name_the_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let cases: [(&str, &str); 10] = [
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"..\"\ndatasets = [\"x\"]\nradius = 1.0\natoms = 8\nsparsity = 2\n", "name: must be"),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"missing.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = 1.0\natoms = 8\nsparsity = 2\n", "missing.las does not exist"),
        ("[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = 1\natoms = 8\nsparsity = 2\nbogus = 3\n", "bogus"),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"y\"]\nradius = 1.0\natoms = 8\nsparsity = 2\n", "datasets: no dataset named \"y\""),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = -1.0\natoms = 8\nsparsity = 2\n", "radius = -1: expected a finite number > 0"),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = 1.0\natoms = 8\nsparsity = 9\n", "sparsity"),
        ("[[dataset]]\nname = \"x\"\ngenerate = { kind = \"cube\", points = 10 }\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = 1.0\natoms = 8\nsparsity = 2\n", "generate.kind"),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = \"big\"\natoms = 8\nsparsity = 2\n", "radius"),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = \"auto\"\natoms = 8\nsparsity = 2\n", "halo = none: expected a number with radius = \"auto\""),
        ("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = 1.0\nhalo = 2.0\natoms = 8\nsparsity = 2\n", "halo = 2: expected at least 2R + 7S"),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("c{i}.toml"));
        std::fs::write(&p, text).expect("write");
        let o = run_in(dir.path(), &[p.to_str().expect("utf8"), "-q"]);
        assert_eq!(o.status.code(), Some(2), "case {i}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains(want) && e.contains(&format!("c{i}.toml")),
            "case {i}: {e}"
        );
        // Validated before any work: nothing was created.
        assert!(
            !dir.path().join("patchdict-work").exists(),
            "case {i} started work"
        );
    }
}

/// A `[[dataset]]`'s tiling keys are the tile stage's own types: a bad value names the
/// dataset and the key, before any work.
#[test]
fn invalid_dataset_tiling_names_the_dataset_and_the_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let run = "[[run]]\nname = \"a\"\ndatasets = [\"x\"]\nradius = 1.0\natoms = 8\nsparsity = 2\n";
    let cases = [
        ("mode = \"xz\"", "mode = \"xz\""),
        (
            "normalize = \"scaled\"",
            "normalize = \"scaled\": \"scaled\": expected none or unit",
        ),
        (
            "tile_size = -1.0",
            "tile_size = -1: expected a finite number > 0",
        ),
        ("tiles = 3", "unknown key \"tiles\""),
    ];
    for (i, (line, want)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("d{i}.toml"));
        let text = format!("[[dataset]]\nname = \"x\"\ninputs = [\"a.las\"]\n{line}\n{run}");
        std::fs::write(&p, text).expect("write");
        let o = run_in(dir.path(), &[p.to_str().expect("utf8"), "-q"]);
        assert_eq!(o.status.code(), Some(2), "case {i}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains(&format!("d{i}.toml: [[dataset]] \"x\": {want}")),
            "case {i}: {e}"
        );
        assert!(!dir.path().join("patchdict-work").exists(), "case {i}");
    }
}

#[test]
fn every_shipped_config_is_valid_and_the_demo_is_embedded() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("configs/") {
        let p = e.expect("entry").path();
        if p.extension().is_some_and(|x| x == "toml") {
            let text = std::fs::read_to_string(&p).expect("read");
            patchdict::pipeline::parse(&text, &p.display().to_string())
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 5, "{n} configs");
    let demo = std::fs::read_to_string(dir.join("demo.toml")).expect("demo");
    assert_eq!(
        demo,
        patchdict::pipeline::DEMO,
        "the built-in demo is configs/demo.toml"
    );
}

#[test]
fn paper_scales_reproduce_the_spheres_patch_counts() {
    // Experiment A through `run`: the sphere's 196 / 74 / 38 patches (EXPERIMENTS.md).
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper-scales.toml");
    let o = run_in(
        dir.path(),
        &[cfg.to_str().expect("utf8"), "--work", "w", "--json", "-q"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let rows: Vec<(String, u64)> = j["results"]
        .as_array()
        .expect("results")
        .iter()
        .map(|r| {
            (
                r["run"].as_str().expect("run").to_string(),
                r["rows"].as_u64().expect("rows"),
            )
        })
        .collect();
    for (run, want) in [
        ("sphere-r0.3", 196),
        ("sphere-r0.5", 74),
        ("sphere-r0.7", 38),
    ] {
        assert!(rows.contains(&(run.to_string(), want)), "{run}: {rows:?}");
    }
    assert!(dir.path().join("w/bumpy-r0.7/report/report.md").exists());
}

#[test]
fn from_checks_the_earlier_stage_and_force_restarts_after_a_change() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = dir.path().join("small.toml");
    let text = |radius: f64| {
        format!(
            "[[dataset]]\nname = \"s\"\ngenerate = {{ kind = \"sphere\", points = 3000 }}\n\
             mode = \"xyz\"\nnormalize = \"unit\"\n[[run]]\nname = \"r\"\n\
             datasets = [\"s\"]\nradius = {radius}\natoms = 8\nsparsity = 2\n\
             algorithm = \"batch\"\niterations = 3\n"
        )
    };
    std::fs::write(&cfg, text(0.5)).expect("write");
    let c = cfg.to_str().expect("utf8");
    let o = run_in(dir.path(), &[c, "--work", "w", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A killed run's temporaries beside the generated data (the stamp's, written by a
    // process now gone, and the generator's) are removed by the next run, which regenerates
    // nothing.
    let data = dir.path().join("w/data");
    let litter = [".s.json.partial-2147483000", ".s.partial.ply"];
    for f in litter {
        std::fs::write(data.join(f), b"x").expect("plant");
    }
    let before = std::fs::metadata(data.join("s.ply")).and_then(|m| m.modified());
    let o = run_in(dir.path(), &[c, "--work", "w", "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in litter {
        assert!(!data.join(f).exists(), "{f} left behind");
    }
    let after = std::fs::metadata(data.join("s.ply")).and_then(|m| m.modified());
    assert_eq!(before.expect("mtime"), after.expect("mtime"), "regenerated");
    // An unfinished patch stage is not trained on.
    let m = dir.path().join("w/r/patches-s/_manifest.json");
    let t = std::fs::read_to_string(&m).expect("manifest");
    assert!(t.contains("\"complete\": true"), "{t}");
    // Edited and resealed (an unsealed edit fails its checksum, tested in crash.rs).
    let mut v: serde_json::Value = serde_json::from_str(&t).expect("json");
    v["complete"] = serde_json::Value::Bool(false);
    v.as_object_mut().expect("object").remove("xxh64");
    let edited = serde_json::to_vec_pretty(&v).expect("json");
    std::fs::write(&m, patchdict::io::seal(&edited).expect("seal")).expect("edit");
    let o = run_in(dir.path(), &[c, "--work", "w", "--from", "train", "-q"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("not a complete patch stage"), "{e}");
    // Changing the radius changes the halo: refused, naming --force; --force restarts.
    std::fs::write(&cfg, text(0.7)).expect("write");
    let o = run_in(dir.path(), &[c, "--work", "w", "-q"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("in run \"r\", stage tile") && e.contains("--force"),
        "{e}"
    );
    let o = run_in(dir.path(), &[c, "--work", "w", "--force", "-q", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert!(j["results"][0]["rows"].as_u64().expect("rows") > 0);
}

/// The same out-of-range stage parameter is refused by `patchdict run` before any work, in
/// config words (the run and the key), and by the stage's command, in flag words (issue 13:
/// every parameter declared and checked once).
#[test]
fn out_of_range_parameters_are_refused_before_any_work_in_each_front_ends_words() {
    let dir = tempfile::tempdir().expect("tmp");
    let head = "[[dataset]]\nname = \"s\"\ngenerate = { kind = \"sphere\", points = 500 }\n\
                [[run]]\nname = \"big\"\ndatasets = [\"s\"]\nradius = 0.5\n";
    let cases = [
        (
            "grid = 128\natoms = 8\nsparsity = 2\n",
            "grid = 128",
            "--grid 128",
        ),
        (
            "rotations = 400\natoms = 8\nsparsity = 2\n",
            "rotations = 400",
            "--rotations 400",
        ),
        (
            "atoms = 70000\nsparsity = 2\n",
            "atoms = 70000",
            "--atoms 70000",
        ),
    ];
    for (i, (tail, config_words, flag_words)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("p{i}.toml"));
        std::fs::write(&p, format!("{head}{tail}")).expect("write");
        let o = run_in(dir.path(), &[p.to_str().expect("utf8"), "-q"]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "case {i}: {e}");
        assert!(
            e.contains(&format!("p{i}.toml"))
                && e.contains("[[run]] \"big\"")
                && e.contains(config_words),
            "case {i}: {e}"
        );
        assert!(
            !e.contains("--"),
            "case {i} names a flag in a config error: {e}"
        );
        assert!(
            !dir.path().join("patchdict-work").exists(),
            "case {i} started work"
        );
        // The same value on the command line names the flag.
        let flag = flag_words.split(' ').collect::<Vec<_>>();
        let args: Vec<&str> = if flag[0] == "--atoms" {
            vec![
                "train",
                "nowhere",
                "--out",
                "m",
                "--sparsity",
                "2",
                flag[0],
                flag[1],
            ]
        } else {
            vec![
                "patches", "nowhere", "--out", "p", "--radius", "0.5", flag[0], flag[1],
            ]
        };
        let o = Command::new(BIN)
            .current_dir(dir.path())
            .args(&args)
            .output()
            .expect("spawn");
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(flag_words), "{args:?}: {e}");
        assert!(
            !dir.path().join(args[3]).exists(),
            "{args:?} created its output"
        );
    }
}
