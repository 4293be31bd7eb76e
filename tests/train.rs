//! `patchdict train` and `encode`: the K-SVD paper's synthetic protocol, bit-exact resume
//! after kill -9, thread-count independence, bad input, and encode's output.

use arrow_array::builder::{FixedSizeListBuilder, Float32Builder, ListBuilder};
use arrow_array::{ArrayRef, RecordBatch, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use patchdict::dict::train::{train, Algorithm, TrainParams};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

const BIN: &str = env!("CARGO_BIN_EXE_patchdict");

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = patchdict::hash::lcg(self.0);
        patchdict::hash::unit(self.0)
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-300), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A random unit-norm dictionary (k × n) and `m` signals of `s` atoms with N(0,1)
/// coefficients plus white noise at `snr_db`, as in the K-SVD paper's §V.A.
fn synthetic(
    n: usize,
    k: usize,
    m: usize,
    s: usize,
    snr_db: f64,
    seed: u64,
) -> (Vec<f64>, Vec<f32>) {
    let mut rng = Rng(seed.wrapping_mul(0x9e3779b97f4a7c15) ^ 0x1234_5678);
    let mut d = vec![0f64; k * n];
    for a in d.chunks_mut(n) {
        a.iter_mut().for_each(|v| *v = rng.normal());
        let norm = a.iter().map(|v| v * v).sum::<f64>().sqrt();
        a.iter_mut().for_each(|v| *v /= norm);
    }
    let mut x = vec![0f32; m * n];
    for i in 0..m {
        let mut sup: Vec<usize> = Vec::new();
        while sup.len() < s {
            let j = (rng.next() * k as f64) as usize % k;
            if !sup.contains(&j) {
                sup.push(j);
            }
        }
        let mut sig = vec![0f64; n];
        for &j in &sup {
            let c = rng.normal();
            for t in 0..n {
                sig[t] += c * d[j * n + t];
            }
        }
        let noise: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let sn = sig.iter().map(|v| v * v).sum::<f64>().sqrt();
        let nn = noise.iter().map(|v| v * v).sum::<f64>().sqrt();
        let scale = sn / nn * 10f64.powf(-snr_db / 20.0);
        for t in 0..n {
            x[i * n + t] = (sig[t] + scale * noise[t]) as f32;
        }
    }
    (d, x)
}

/// Writes signals as `coeffs` (fixed_size_list<f32, n>) plus `patch_id`, in row groups of
/// `rg` rows.
fn write_signals(path: &Path, n: usize, x: &[f32], rg: usize) {
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let schema = Arc::new(Schema::new(vec![
        Field::new("patch_id", DataType::UInt64, false),
        Field::new("coeffs", DataType::FixedSizeList(item, n as i32), true),
    ]));
    let file = std::fs::File::create(path).expect("create");
    let props = parquet::file::properties::WriterProperties::builder()
        .set_max_row_group_row_count(Some(rg))
        .build();
    let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props)).expect("writer");
    let m = x.len() / n;
    let mut start = 0;
    while start < m {
        let end = (start + rg).min(m);
        let mut b = FixedSizeListBuilder::new(Float32Builder::new(), n as i32);
        for i in start..end {
            b.values().append_slice(&x[i * n..(i + 1) * n]);
            b.append(true);
        }
        let ids = UInt64Array::from_iter_values((start as u64..end as u64).map(|i| 1000 + i));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![Arc::new(ids) as ArrayRef, Arc::new(b.finish()) as ArrayRef],
        )
        .expect("batch");
        w.write(&batch).expect("write");
        start = end;
    }
    w.close().expect("close");
}

fn read_npy(path: &Path) -> (usize, usize, Vec<f32>) {
    patchdict::dict::output::read_npy(path).expect("npy")
}

/// Fraction of true atoms found: 1 − |⟨d, d₀⟩| < 0.01 for some learned atom.
fn recovered(truth: &[f64], learned: &[f32], n: usize) -> f64 {
    let k0 = truth.len() / n;
    let mut found = 0;
    for a in truth.chunks(n) {
        let best = learned
            .chunks(n)
            .map(|d| {
                let norm = d.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
                let dot: f64 = d.iter().zip(a).map(|(&x, y)| x as f64 * y).sum();
                (dot / norm.max(1e-300)).abs()
            })
            .fold(0.0, f64::max);
        if 1.0 - best < 0.01 {
            found += 1;
        }
    }
    found as f64 / k0 as f64
}

/// Trains `data` into `out`, printing warnings only.
fn quiet_train(data: &Path, out: &Path, p: TrainParams) -> patchdict::dict::train::TrainSummary {
    /// Prints warnings, ignores progress.
    struct Stderr;
    impl patchdict::progress::Observer for Stderr {
        fn warn(&self, w: &str) {
            eprintln!("warning: {w}");
        }
    }
    let p = p.check().expect("parameters");
    train(&[data.to_path_buf()], out, &p, false, &Stderr).expect("train")
}

#[test]
fn ksvd_paper_synthetic_protocol_over_ten_seeds() {
    // Aharon, Elad & Bruckstein (2006) §V.A: 20×50 dictionary, 1,500 signals, L = 3,
    // 20 dB, initialised from data; an atom is found when 1 − |dᵀd₀| < 0.01.
    let dir = tempfile::tempdir().expect("tmp");
    let (mut batch, mut online) = (Vec::new(), Vec::new());
    for seed in 0..10u64 {
        let (d0, x) = synthetic(20, 50, 1500, 3, 20.0, seed);
        let data = dir.path().join(format!("s{seed}.parquet"));
        write_signals(&data, 20, &x, 512);
        let k_s = TrainParams {
            atoms: 50,
            sparsity: 3,
            seed,
            ..Default::default()
        };
        let out = dir.path().join(format!("b{seed}"));
        quiet_train(
            &data,
            &out,
            TrainParams {
                algorithm: Algorithm::Batch,
                iterations: Some(80),
                // The protocol trains on all 1,500 signals.
                holdout: 0,
                ..k_s.clone()
            },
        );
        let (_, _, d) = read_npy(&out.join("dictionary.npy"));
        batch.push(recovered(&d0, &d, 20));
        let out = dir.path().join(format!("o{seed}"));
        quiet_train(&data, &out, k_s);
        let (_, _, d) = read_npy(&out.join("dictionary.npy"));
        online.push(recovered(&d0, &d, 20));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "batch {batch:?} mean {:.3}; online {online:?} mean {:.3}",
        mean(&batch),
        mean(&online)
    );
    // (1e-9: ten fractions of 50 summed in floating point.)
    assert!(
        mean(&batch) >= 0.93 - 1e-9,
        "batch K-SVD mean recovery {:.3}",
        mean(&batch)
    );
    assert!(
        mean(&online) >= 0.90,
        "online mean recovery {:.3}",
        mean(&online)
    );
    for (i, (b, o)) in batch.iter().zip(&online).enumerate() {
        assert!(*b >= 0.8 && *o >= 0.8, "seed {i}: batch {b}, online {o}");
    }
}

/// `train` on the list column `v` with a tiny dictionary.
fn list_train(out: &Path, data: &Path) -> Command {
    let mut c = Command::new(BIN);
    c.args([
        "train",
        "--column",
        "v",
        "--atoms",
        "4",
        "--sparsity",
        "2",
        "-q",
        "--out",
    ])
    .arg(out)
    .arg(data);
    c
}

fn train_cmd(data: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.arg("train")
        .arg(data)
        .arg("--out")
        .arg(out)
        .args(["--atoms", "32", "--sparsity", "4", "-q"])
        .args(extra);
    c
}

fn run_ok(mut c: Command) -> String {
    let o = c.output().expect("spawn");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "failed: {err}");
    err
}

fn run_err(mut c: Command) -> (i32, String) {
    let o = c.output().expect("spawn");
    assert!(!o.status.success(), "unexpectedly succeeded");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn medium_data(dir: &Path) -> (PathBuf, Vec<f64>) {
    let (d0, x) = synthetic(24, 32, 12_000, 4, 25.0, 99);
    let p = dir.join("medium.parquet");
    write_signals(&p, 24, &x, 1000);
    (p, d0)
}

#[test]
fn kill_and_resume_gives_the_same_bytes() {
    let dir = tempfile::tempdir().expect("tmp");
    let (data, _) = medium_data(dir.path());
    // Small batches, a checkpoint every step, several epochs: long enough to be killed.
    let args = [
        "--batch-size",
        "64",
        "--epochs",
        "3",
        "--tolerance",
        "0",
        "--checkpoint-every",
        "1",
    ];
    let reference = dir.path().join("ref");
    run_ok(train_cmd(&data, &reference, &args));
    let want = std::fs::read(reference.join("dictionary.npy")).expect("ref npy");
    let want_pq = std::fs::read(reference.join("dictionary.parquet")).expect("ref pq");

    let out = dir.path().join("killed");
    let mut rng = Rng(7);
    let mut kills = 0;
    let mut resumes_mid_run = 0;
    for attempt in 0..40 {
        let mut c = train_cmd(&data, &out, &args);
        c.args(["--threads", if attempt % 2 == 0 { "1" } else { "2" }]);
        // Switch between cached and streamed rows across resumes too.
        if attempt % 3 == 1 {
            c.arg("--no-cache");
        }
        if attempt > 0 {
            c.arg("--resume");
        }
        let mut child = c
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        std::thread::sleep(Duration::from_millis(20 + (rng.next() * 200.0) as u64));
        match child.try_wait().expect("wait") {
            Some(status) => {
                assert!(status.success(), "run {attempt} failed");
                break;
            }
            None => {
                child.kill().expect("kill -9");
                let _ = child.wait();
                kills += 1;
                let ckpts = patchdict::dict::checkpoint::list(&out).expect("list");
                // Every checkpoint that is visible verifies: none is ever half-written.
                for (_, p) in &ckpts {
                    patchdict::dict::checkpoint::read(p).expect("visible checkpoint verifies");
                }
                if !ckpts.is_empty() {
                    resumes_mid_run += 1;
                }
            }
        }
    }
    // Finish (a no-op when the last attempt completed).
    run_ok({
        let mut c = train_cmd(&data, &out, &args);
        c.arg("--resume");
        c
    });
    assert!(kills >= 3, "only {kills} kills landed");
    assert!(
        resumes_mid_run >= 2,
        "only {resumes_mid_run} resumes from a checkpoint"
    );
    assert_eq!(
        std::fs::read(out.join("dictionary.npy")).expect("npy"),
        want,
        "dictionary.npy after {kills} kills differs from the uninterrupted run's"
    );
    assert_eq!(
        std::fs::read(out.join("dictionary.parquet")).expect("pq"),
        want_pq
    );
    let m1 = std::fs::read_to_string(reference.join("metrics.csv")).expect("m");
    let m2 = std::fs::read_to_string(out.join("metrics.csv")).expect("m");
    let strip = |m: &str| -> Vec<String> {
        m.lines()
            .map(|l| l.rsplit_once(',').map_or(l, |p| p.0).to_string())
            .collect()
    };
    assert_eq!(strip(&m1), strip(&m2), "metrics (timings aside) differ");
    // No temporary left behind.
    for e in walk(&out) {
        let name = e
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        assert!(!name.contains(".partial-"), "left behind: {}", e.display());
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).expect("dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else {
            v.push(p);
        }
    }
    v
}

#[test]
fn same_bytes_for_any_thread_count_and_memory_mode() {
    let dir = tempfile::tempdir().expect("tmp");
    let (data, d0) = medium_data(dir.path());
    let mut outs = Vec::new();
    for (i, extra) in [
        vec!["--threads", "1"],
        vec!["--threads", "2"],
        // Too small to cache the training rows: they stream from Parquet every epoch.
        vec!["--threads", "2", "--no-cache"],
    ]
    .iter()
    .enumerate()
    {
        let out = dir.path().join(format!("m{i}"));
        let mut c = train_cmd(&data, &out, extra);
        c.arg("--json");
        let o = c.output().expect("spawn");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        let cached = j["memory"]
            .as_array()
            .expect("plan")
            .iter()
            .any(|p| p[0].as_str().is_some_and(|s| s.contains("cached")));
        assert_eq!(cached, i < 2, "memory mode of run {i}");
        outs.push(out);
    }
    let bytes = |o: &PathBuf, f: &str| std::fs::read(o.join(f)).expect("read");
    for f in ["dictionary.npy", "dictionary.parquet"] {
        assert_eq!(
            bytes(&outs[0], f),
            bytes(&outs[1], f),
            "{f}: 1 vs 2 threads"
        );
        assert_eq!(
            bytes(&outs[0], f),
            bytes(&outs[2], f),
            "{f}: cached vs streamed"
        );
    }
    // Crash while cached, resume streaming (and the other way round): the same bytes.
    for (i, (first, then)) in [("", "--no-cache"), ("--no-cache", "")].iter().enumerate() {
        let out = dir.path().join(format!("switch{i}"));
        let mut c = train_cmd(&data, &out, &["--checkpoint-every", "3"]);
        if !first.is_empty() {
            c.arg(first);
        }
        c.env("PATCHDICT_TEST_ABORT_AFTER_STEPS", "9");
        run_err(c);
        let mut c = train_cmd(&data, &out, &["--checkpoint-every", "3", "--resume"]);
        if !then.is_empty() {
            c.arg(then);
        }
        run_ok(c);
        assert_eq!(
            bytes(&out, "dictionary.npy"),
            bytes(&outs[0], "dictionary.npy"),
            "resume after switching from {first:?} to {then:?}"
        );
    }
    let (_, _, d) = read_npy(&outs[0].join("dictionary.npy"));
    let r = recovered(&d0, &d, 24);
    // A smoke check that training learned the generating atoms (n = 24, K = 32 is close to
    // square, so this is a harder problem than the paper's 20 × 50 one).
    assert!(r >= 0.75, "medium problem recovery {r}");
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tmp");
    let (data, _) = medium_data(dir.path());
    let out = |n: &str| dir.path().join(n);

    // A column that does not exist: names the file and lists the columns.
    let mut c = train_cmd(&data, &out("a"), &["--column", "nope"]);
    c.arg("--json");
    let (code, e) = run_err(c);
    assert_eq!(code, 2, "{e}");
    assert!(
        e.contains("medium.parquet") && e.contains("no column `nope`") && e.contains("coeffs"),
        "{e}"
    );

    // Ragged list rows and NaN: name the file and the row.
    let item = Arc::new(Field::new("item", DataType::Float64, true));
    let schema = Arc::new(Schema::new(vec![Field::new(
        "v",
        DataType::List(item),
        true,
    )]));
    let write_list = |name: &str, rows: Vec<Vec<f64>>| -> PathBuf {
        let p = dir.path().join(name);
        let mut b = ListBuilder::new(arrow_array::builder::Float64Builder::new());
        for r in rows {
            b.values().append_slice(&r);
            b.append(true);
        }
        let batch = RecordBatch::try_new(schema.clone(), vec![Arc::new(b.finish()) as ArrayRef])
            .expect("batch");
        let mut w =
            ArrowWriter::try_new(std::fs::File::create(&p).expect("f"), schema.clone(), None)
                .expect("w");
        w.write(&batch).expect("write");
        w.close().expect("close");
        p
    };
    let good: Vec<Vec<f64>> = (0..200)
        .map(|i| vec![1.0, (i as f64).sin(), 0.5, -1.0])
        .collect();
    let mut ragged = good.clone();
    ragged[137] = vec![1.0, 2.0, 3.0];
    let p = write_list("ragged.parquet", ragged);
    let c = list_train(&out("b"), &p);
    let (code, e) = run_err(c);
    assert_eq!(code, 2, "{e}");
    assert!(
        e.contains("ragged.parquet") && e.contains("row 137") && e.contains("3 values"),
        "{e}"
    );
    let mut nan = good.clone();
    nan[42][2] = f64::NAN;
    let p = write_list("nan.parquet", nan);
    let c = list_train(&out("c"), &p);
    let (code, e) = run_err(c);
    assert_eq!(code, 2, "{e}");
    assert!(
        e.contains("nan.parquet") && e.contains("row 42") && e.contains("NaN"),
        "{e}"
    );
    // The list column itself trains fine when sound.
    let p = write_list("good.parquet", good);
    let c = list_train(&out("d"), &p);
    run_ok(c);

    // A budget that cannot hold the trainer is refused up front, with the numbers.
    let (code, e) = run_err(train_cmd(&data, &out("e"), &["--memory-budget", "1MiB"]));
    assert_eq!(code, 2, "{e}");
    assert!(
        e.contains("--memory-budget 1.0 MiB: expected room for the trainer") && e.contains("MiB"),
        "{e}"
    );
    assert!(!out("e").join("dictionary.npy").exists());

    // A model dir is not silently overwritten; other parameters cannot resume it.
    run_ok(train_cmd(&data, &out("f"), &["--checkpoint-every", "5"]));
    let (code, e) = run_err(train_cmd(&data, &out("f"), &[]));
    assert_eq!(code, 2);
    assert!(e.contains("--resume"), "{e}");
    let mut c = Command::new(BIN);
    c.arg("train").arg(&data).arg("--out").arg(out("f"));
    c.args(["--atoms", "33", "--sparsity", "4", "--resume", "-q"]);
    let (code, e) = run_err(c);
    assert_eq!(code, 2);
    assert!(e.contains("atoms: 32 recorded, 33 now"), "{e}");

    // An input changed under a run: refused, naming it.
    let data2 = dir.path().join("changing.parquet");
    std::fs::copy(&data, &data2).expect("copy");
    let mut c = train_cmd(&data2, &out("f2"), &["--checkpoint-every", "5"]);
    c.env("PATCHDICT_TEST_ABORT_AFTER_STEPS", "5");
    run_err(c);
    let (_, x) = synthetic(24, 32, 12_000, 4, 25.0, 1234);
    write_signals(&data2, 24, &x, 1000);
    let mut c = train_cmd(&data2, &out("f2"), &["--checkpoint-every", "5"]);
    c.arg("--resume");
    let (code, e) = run_err(c);
    assert_eq!(code, 2, "{e}");
    assert!(
        e.contains("inputs.0: ") && e.contains("changing.parquet"),
        "{e}"
    );

    // A corrupt newest checkpoint: warn, fall back to the previous one, and still end with
    // the uninterrupted result. The test hook aborts (like kill -9) after step 30's
    // checkpoint.
    let args = [
        "--batch-size",
        "100",
        "--epochs",
        "1",
        "--tolerance",
        "0",
        "--checkpoint-every",
        "10",
    ];
    run_ok(train_cmd(&data, &out("g"), &args));
    let want = std::fs::read(out("g").join("dictionary.npy")).expect("npy");
    let mut c = train_cmd(&data, &out("h"), &args);
    c.env("PATCHDICT_TEST_ABORT_AFTER_STEPS", "30");
    run_err(c);
    let ck = patchdict::dict::checkpoint::list(&out("h")).expect("list");
    assert_eq!(
        ck.iter().map(|c| c.0).collect::<Vec<_>>(),
        vec![30, 20],
        "the last two are kept"
    );
    assert!(
        !out("h").join("dictionary.npy").exists(),
        "no final output after a crash"
    );
    let mut b = std::fs::read(&ck[0].1).expect("read");
    let mid = b.len() / 2;
    b[mid] ^= 0x10;
    std::fs::write(&ck[0].1, &b).expect("corrupt");
    let mut c = train_cmd(&data, &out("h"), &args);
    c.arg("--resume");
    let e = run_ok(c);
    assert!(
        e.contains("ckpt-0000000030.bin") && e.contains("checksum") && e.contains("falling back"),
        "{e}"
    );
    assert_eq!(
        std::fs::read(out("h").join("dictionary.npy")).expect("npy"),
        want
    );
    // Every checkpoint unreadable: a clear error, not a fresh start over the old run.
    let mut c = train_cmd(&data, &out("i"), &args);
    c.env("PATCHDICT_TEST_ABORT_AFTER_STEPS", "10");
    run_err(c);
    for (_, p) in patchdict::dict::checkpoint::list(&out("i")).expect("list") {
        std::fs::write(&p, b"PDCKPT\0\ntruncated").expect("clobber");
    }
    let mut c = train_cmd(&data, &out("i"), &args);
    c.arg("--resume");
    let (code, e) = run_err(c);
    assert_eq!(code, 2, "{e}");
    assert!(e.contains("no checkpoint is readable"), "{e}");
    // A checkpoint interval of 0 would never checkpoint: refused.
    let (code, e) = run_err(train_cmd(&data, &out("j"), &["--checkpoint-every", "0"]));
    assert_eq!(code, 2, "{e}");
    assert!(
        e.contains("--checkpoint-every 0: expected at least 1"),
        "{e}"
    );
}

#[test]
fn encode_writes_codes_that_reconstruct_and_join_back() {
    let dir = tempfile::tempdir().expect("tmp");
    let (data, _) = medium_data(dir.path());
    let model = dir.path().join("model");
    run_ok(train_cmd(&data, &model, &[]));
    let codes = dir.path().join("codes");
    let mut c = Command::new(BIN);
    c.arg("encode")
        .arg(&data)
        .arg("--model")
        .arg(&model)
        .arg("--out")
        .arg(&codes);
    c.args(["--json", "-q", "--shard-rows", "5000"]);
    let o = c.output().expect("spawn");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["rows"], 12_000);
    assert_eq!(j["shards"].as_array().map(|a| a.len()), Some(3));
    assert!(codes.join("_manifest.json").exists());
    let (k, n, d) = read_npy(&model.join("dictionary.npy"));
    assert_eq!((k, n), (32, 24));
    // Read back the first shard and check a few rows against the inputs.
    let f = std::fs::File::open(codes.join("part-00000.parquet")).expect("shard");
    let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
        .expect("reader")
        .build()
        .expect("build");
    let (_, x) = synthetic(24, 32, 12_000, 4, 25.0, 99);
    let mut seen = 0;
    for b in r {
        let b = b.expect("batch");
        let schema = b.schema();
        let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(
            names,
            [
                "source",
                "row",
                "patch_id",
                "atoms",
                "values",
                "residual_norm"
            ]
        );
        let rows = b
            .column(1)
            .as_any()
            .downcast_ref::<UInt64Array>()
            .expect("row");
        let pid = b
            .column(2)
            .as_any()
            .downcast_ref::<UInt64Array>()
            .expect("pid");
        let atoms = b
            .column(3)
            .as_any()
            .downcast_ref::<arrow_array::ListArray>()
            .expect("atoms");
        let vals = b
            .column(4)
            .as_any()
            .downcast_ref::<arrow_array::ListArray>()
            .expect("values");
        let res = b
            .column(5)
            .as_any()
            .downcast_ref::<arrow_array::Float32Array>()
            .expect("res");
        for i in (0..b.num_rows()).step_by(97) {
            let row = rows.value(i) as usize;
            assert_eq!(pid.value(i), 1000 + row as u64, "patch_id joins back");
            let a = atoms.value(i);
            let a = a
                .as_any()
                .downcast_ref::<arrow_array::UInt16Array>()
                .expect("u16");
            let v = vals.value(i);
            let v = v
                .as_any()
                .downcast_ref::<arrow_array::Float32Array>()
                .expect("f32");
            assert!(a.len() <= 4 && a.len() == v.len());
            let mut r2 = 0f64;
            for t in 0..n {
                let mut e = x[row * n + t] as f64;
                for (&j, &c) in a.values().iter().zip(v.values()) {
                    e -= c as f64 * d[j as usize * n + t] as f64;
                }
                r2 += e * e;
            }
            assert!((r2.sqrt() - res.value(i) as f64).abs() < 1e-4, "row {row}");
            seen += 1;
        }
    }
    assert!(seen > 20);
    // A model whose dimension does not match the inputs is refused.
    let (_, x2) = synthetic(16, 32, 500, 3, 20.0, 1);
    let other = dir.path().join("other.parquet");
    write_signals(&other, 16, &x2, 500);
    let mut c = Command::new(BIN);
    c.arg("encode")
        .arg(&other)
        .arg("--model")
        .arg(&model)
        .arg("--out")
        .arg(dir.path().join("x"));
    let (code, e) = run_err(c);
    assert_eq!(code, 2);
    assert!(
        e.contains("other.parquet")
            && e.contains("16 values per row")
            && e.contains("dimension 24"),
        "{e}"
    );
}

/// A distributed step's coding (issue 17): the batch cut into parts at sub-batch
/// boundaries, each coded by `code_part` on its own pool (as a worker would), gives the
/// model of one machine, bit for bit; a part of the wrong size is refused.
#[test]
fn steps_coded_in_parts_give_the_same_model() {
    use patchdict::dict::omp::Dictionary;
    use patchdict::dict::train::{code_part, train_with, CodedPart, StepCoder, SUB_BATCH};
    struct Parts {
        per_part: usize,
        calls: std::sync::atomic::AtomicUsize,
    }
    impl StepCoder for Parts {
        fn code(
            &self,
            dict: &Dictionary,
            signals: &[f32],
            s: usize,
        ) -> patchdict::Result<Vec<CodedPart>> {
            self.calls
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let rows = self.per_part * SUB_BATCH;
            Ok(signals
                .chunks(rows * dict.n)
                .enumerate()
                .map(|(i, part)| {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(1 + i % 2)
                        .build()
                        .expect("pool");
                    pool.install(|| code_part(dict, part, s))
                })
                .collect())
        }
    }
    struct Quiet;
    impl patchdict::progress::Observer for Quiet {
        fn warn(&self, _: &str) {}
    }
    let dir = tempfile::tempdir().expect("tmp");
    let (data, _) = medium_data(dir.path());
    let p = TrainParams {
        atoms: 32,
        sparsity: 4,
        batch_size: Some(1000),
        ..Default::default()
    }
    .check()
    .expect("parameters");
    let whole = dir.path().join("whole");
    train(std::slice::from_ref(&data), &whole, &p, false, &Quiet).expect("train");
    let coder = Parts {
        per_part: 1,
        calls: Default::default(),
    };
    let parts = dir.path().join("parts");
    train_with(
        std::slice::from_ref(&data),
        &parts,
        &p,
        false,
        &Quiet,
        Some(&coder),
    )
    .expect("train");
    assert!(coder.calls.load(std::sync::atomic::Ordering::Relaxed) > 3);
    for f in ["dictionary.npy", "dictionary.parquet"] {
        assert_eq!(
            std::fs::read(whole.join(f)).expect("read"),
            std::fs::read(parts.join(f)).expect("read"),
            "{f}"
        );
    }
    // Parts that do not start at sub-batch boundaries are refused, not added.
    struct Ragged;
    impl StepCoder for Ragged {
        fn code(
            &self,
            dict: &Dictionary,
            signals: &[f32],
            s: usize,
        ) -> patchdict::Result<Vec<CodedPart>> {
            let cut = 100 * dict.n;
            Ok(vec![
                code_part(dict, &signals[..cut], s),
                code_part(dict, &signals[cut..], s),
            ])
        }
    }
    let ragged = dir.path().join("ragged");
    let e = train_with(&[data], &ragged, &p, false, &Quiet, Some(&Ragged)).unwrap_err();
    assert!(e.to_string().contains("do not match"), "{e}");
}

#[test]
fn encode_shards_coded_alone_in_any_order_are_the_same_files() {
    // `encode_on` with a runner (the distributed front ends' hook) that codes each shard
    // alone, last first on threads, one twice: the shards are `encode`'s byte for byte
    // and the manifest too, timings aside. Three files with other row groups, and shards
    // that start inside files and inside row groups and are no multiple of the block.
    use patchdict::dict::encode::{self, EncodeParams, EncodePlan, ShardResult, Shards};
    use patchdict::progress::Silent;
    let dir = tempfile::tempdir().expect("tmp");
    let data = dir.path().join("signals");
    std::fs::create_dir_all(&data).expect("mkdir");
    let (_, x) = synthetic(24, 32, 27_000, 4, 25.0, 7);
    let n = 24;
    let mut at = 0;
    for (i, (rows, rg)) in [(9_000usize, 1_000usize), (7_000, 3_000), (11_000, 700)]
        .into_iter()
        .enumerate()
    {
        let p = data.join(format!("s{i}.parquet"));
        write_signals(&p, n, &x[at * n..(at + rows) * n], rg);
        at += rows;
    }
    let model = dir.path().join("model");
    run_ok(train_cmd(&data, &model, &["--epochs", "1"]));

    struct Alone;
    impl Shards for Alone {
        fn run(
            &self,
            out: &Path,
            plan: &EncodePlan,
            shards: &[usize],
        ) -> patchdict::Result<Vec<ShardResult>> {
            encode::encode_shard(out, plan, shards[0], 1)?;
            let r = std::thread::scope(|s| {
                let h: Vec<_> = shards
                    .iter()
                    .rev()
                    .map(|&j| s.spawn(move || encode::encode_shard(out, plan, j, 2)))
                    .collect();
                h.into_iter()
                    .map(|h| h.join().expect("join"))
                    .collect::<patchdict::Result<Vec<_>>>()
            })?;
            Ok(r.into_iter().rev().collect())
        }
    }
    let files = |d: &Path| -> std::collections::BTreeMap<String, Vec<u8>> {
        std::fs::read_dir(d)
            .expect("ls")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .map(|p| {
                let name = p.file_name().expect("name").to_string_lossy().into_owned();
                (name, std::fs::read(&p).expect("read"))
            })
            .collect()
    };
    let manifest = |d: &Path| -> serde_json::Value {
        let mut m: serde_json::Value =
            patchdict::io::read_json(&d.join("_manifest.json")).expect("manifest");
        let s = m["summary"].as_object_mut().expect("summary");
        for k in ["seconds", "signals_per_sec", "coding_signals_per_sec"] {
            s.remove(k);
        }
        m
    };
    for shard_rows in [5_000u64, 9_001, 100_000] {
        let params = EncodeParams {
            shard_rows,
            threads: Some(2),
            ..EncodeParams::default()
        }
        .check()
        .expect("params");
        let inputs = vec![data.clone()];
        let whole = dir.path().join(format!("whole-{shard_rows}"));
        let a = encode::encode(&inputs, &model, &whole, &params, &Silent).expect("encode");
        let alone = dir.path().join(format!("alone-{shard_rows}"));
        let b = encode::encode_on(&inputs, &model, &alone, &params, &Silent, Some(&Alone))
            .expect("encode_on");
        assert_eq!(a.rows, 27_000);
        assert_eq!(a.shards.len(), 27_000usize.div_ceil(shard_rows as usize));
        assert_eq!(a.shards, b.shards);
        assert_eq!(files(&whole), files(&alone), "shard_rows {shard_rows}");
        assert_eq!(
            manifest(&whole),
            manifest(&alone),
            "shard_rows {shard_rows}"
        );
    }
}
