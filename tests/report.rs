//! `patchdict report`: valid PNGs of the expected size, `report.md`, profiles for
//! non-square atoms, and clear errors for missing or corrupt model files.

use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_patchdict");

fn png_size(path: &Path) -> (u32, u32) {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let dec = png::Decoder::new(std::io::BufReader::new(f));
    let mut r = dec.read_info().expect("a valid PNG header");
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).expect("valid PNG data");
    // Not blank: a chart draws more than one colour.
    let first = &buf[..3];
    assert!(
        buf[..info.buffer_size()].chunks(3).any(|p| p != first),
        "{}: a single colour",
        path.display()
    );
    (info.width, info.height)
}

fn write_model(dir: &Path, k: usize, n: usize, with_metrics: bool) {
    std::fs::create_dir_all(dir).expect("dir");
    let mut d = vec![0f32; k * n];
    for (j, a) in d.chunks_mut(n).enumerate() {
        for (i, v) in a.iter_mut().enumerate() {
            *v = ((i * (j + 1)) as f32 * 0.37).sin();
        }
        let norm = a.iter().map(|v| v * v).sum::<f32>().sqrt();
        a.iter_mut().for_each(|v| *v /= norm);
    }
    std::fs::write(
        dir.join("dictionary.npy"),
        patchdict::dict::output::npy_bytes(k, n, &d),
    )
    .expect("npy");
    if with_metrics {
        let mut m = String::from(
            "step,epoch,signals_seen,batch_rmse,heldout_rmse,atoms_replaced,max_coherence,signals_per_s\n",
        );
        for s in 1..=20 {
            let held = if s % 5 == 0 {
                format!("{}", 0.9 / s as f64)
            } else {
                String::new()
            };
            m.push_str(&format!(
                "{s},0,{},{},{held},0,0.5,1000\n",
                s * 100,
                1.0 / s as f64
            ));
        }
        std::fs::write(dir.join("metrics.csv"), m).expect("metrics");
    }
}

fn report(model: &Path, out: &Path) -> std::process::Output {
    Command::new(BIN)
        .arg("report")
        .arg(model)
        .arg("--out")
        .arg(out)
        .arg("--json")
        .output()
        .expect("spawn")
}

#[test]
fn report_of_a_trained_model_writes_every_picture() {
    let dir = tempfile::tempdir().expect("tmp");
    // A real model: a small training run on synthetic 8×8 signals.
    let data = dir.path().join("signals.parquet");
    {
        use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
        let item = std::sync::Arc::new(arrow_schema::Field::new(
            "item",
            arrow_schema::DataType::Float32,
            true,
        ));
        let schema =
            std::sync::Arc::new(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
                "coeffs",
                arrow_schema::DataType::FixedSizeList(item, 64),
                true,
            )]));
        let mut b = FixedSizeListBuilder::new(Float32Builder::new(), 64);
        for r in 0..3000u32 {
            for i in 0..64u32 {
                let v = ((r % 17) as f32 * 0.3 + i as f32 * 0.1 * ((r % 5) as f32 + 1.0)).sin();
                b.values().append_value(v);
            }
            b.append(true);
        }
        let batch = arrow_array::RecordBatch::try_new(
            schema.clone(),
            vec![std::sync::Arc::new(b.finish()) as arrow_array::ArrayRef],
        )
        .expect("batch");
        let mut w = parquet::arrow::ArrowWriter::try_new(
            std::fs::File::create(&data).expect("f"),
            schema,
            None,
        )
        .expect("writer");
        w.write(&batch).expect("write");
        w.close().expect("close");
    }
    let model = dir.path().join("model");
    let o = Command::new(BIN)
        .arg("train")
        .arg(&data)
        .arg("--out")
        .arg(&model)
        .args([
            "--atoms",
            "20",
            "--sparsity",
            "3",
            "--algorithm",
            "batch",
            "--iterations",
            "5",
            "-q",
        ])
        .output()
        .expect("train");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.path().join("rep");
    let o = report(&model, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["grid"], 8, "G from the square dimension");
    for (f, w, h) in [
        ("atoms.png", 0, 0),
        ("singular_values.png", 720, 420),
        ("principal_atoms.png", 0, 0),
        ("convergence.png", 720, 420),
    ] {
        let (pw, ph) = png_size(&out.join(f));
        if w > 0 {
            assert_eq!((pw, ph), (w, h), "{f}");
        } else {
            assert!(pw >= 300 && ph >= 150, "{f}: {pw}×{ph}");
        }
    }
    // atoms.png: 20 atoms → 5 columns × 4 rows of 72-px cells plus margins and the bar.
    assert_eq!(
        png_size(&out.join("atoms.png")),
        (16 + 5 * 76 + 90, 44 + 4 * 76 + 16)
    );
    let md = std::fs::read_to_string(out.join("report.md")).expect("md");
    for f in [
        "atoms.png",
        "singular_values.png",
        "principal_atoms.png",
        "convergence.png",
    ] {
        assert!(md.contains(&format!("({f})")), "report.md embeds {f}");
    }
    assert!(
        md.contains("| algorithm | batch |") && md.contains("top 4 singular values"),
        "{md}"
    );
    // Singular values are sorted and positive.
    let sv: Vec<f64> = j["singular_values"]
        .as_array()
        .expect("sv")
        .iter()
        .map(|v| v.as_f64().expect("f"))
        .collect();
    assert!(sv.windows(2).all(|w| w[0] >= w[1]) && sv[sv.len() - 1] >= 0.0);
}

#[test]
fn rank_deficient_dictionaries_draw_finite_pictures() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = dir.path().join("m");
    std::fs::create_dir_all(&model).expect("dir");
    // Eight copies of one atom: rank 1, so σ₂..σ₄ are zero.
    let mut d = vec![0f32; 8 * 16];
    for a in d.chunks_mut(16) {
        a[3] = 1.0;
    }
    std::fs::write(
        model.join("dictionary.npy"),
        patchdict::dict::output::npy_bytes(8, 16, &d),
    )
    .expect("npy");
    write_model(&dir.path().join("tmp"), 1, 16, true);
    std::fs::copy(
        dir.path().join("tmp/metrics.csv"),
        model.join("metrics.csv"),
    )
    .expect("metrics");
    let out = dir.path().join("r");
    let o = report(&model, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("report.md")).expect("md");
    assert!(!md.contains("inf") && !md.contains("NaN"), "{md}");
    png_size(&out.join("principal_atoms.png"));
}

#[test]
fn non_square_atoms_are_drawn_as_profiles() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = dir.path().join("m");
    write_model(&model, 6, 10, true);
    let out = dir.path().join("r");
    let o = report(&model, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert!(j["grid"].is_null());
    png_size(&out.join("atoms.png"));
    let md = std::fs::read_to_string(out.join("report.md")).expect("md");
    assert!(md.contains("none (profiles)"), "{md}");
}

#[test]
fn missing_or_corrupt_model_files_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tmp");
    let err = |model: &Path| {
        let o = report(model, &dir.path().join("out"));
        assert!(!o.status.success());
        assert_eq!(
            o.status.code(),
            Some(2),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    // No dictionary at all.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    let e = err(&empty);
    assert!(e.contains("dictionary.npy"), "{e}");
    // A truncated dictionary.
    let m = dir.path().join("trunc");
    write_model(&m, 4, 16, true);
    let b = std::fs::read(m.join("dictionary.npy")).expect("read");
    std::fs::write(m.join("dictionary.npy"), &b[..b.len() - 7]).expect("write");
    let e = err(&m);
    assert!(e.contains("dictionary.npy") && e.contains("needs"), "{e}");
    // NaN in the atoms.
    let m = dir.path().join("nan");
    write_model(&m, 4, 16, true);
    let mut b = std::fs::read(m.join("dictionary.npy")).expect("read");
    let at = b.len() - 4;
    b[at..].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(m.join("dictionary.npy"), &b).expect("write");
    let e = err(&m);
    assert!(e.contains("NaN"), "{e}");
    // No metrics, and garbage metrics.
    let m = dir.path().join("nometrics");
    write_model(&m, 4, 16, false);
    let e = err(&m);
    assert!(e.contains("metrics.csv"), "{e}");
    std::fs::write(m.join("metrics.csv"), "hello\n1,2,3\n").expect("write");
    let e = err(&m);
    assert!(e.contains("metrics.csv") && e.contains("line 1"), "{e}");
    // A train.json that is there must be sound.
    let m = dir.path().join("badjson");
    write_model(&m, 4, 16, true);
    std::fs::write(m.join("train.json"), b"{ not json").expect("write");
    let e = err(&m);
    assert!(e.contains("train.json"), "{e}");
    // More atoms than a model can have: refused before any drawing.
    let m = dir.path().join("huge");
    std::fs::create_dir_all(&m).expect("dir");
    std::fs::write(
        m.join("dictionary.npy"),
        patchdict::dict::output::npy_bytes(70_000, 1, &vec![1.0; 70_000]),
    )
    .expect("npy");
    let e = err(&m);
    assert!(e.contains("70000 atoms"), "{e}");
    assert!(!dir.path().join("out/atoms.png").exists());
    // A dictionary.parquet that is not Parquet.
    let m = dir.path().join("badpq");
    write_model(&m, 4, 16, true);
    std::fs::write(m.join("dictionary.parquet"), b"not parquet").expect("write");
    let e = err(&m);
    assert!(e.contains("dictionary.parquet"), "{e}");
}
