//! `report.md`: a table of the model's figures and the four charts embedded below it.

use super::model::{MetricRow, Model};
use super::spectrum::{max_coherence, MAX_COHERENCE_ATOMS};
use crate::error::{Error, Result};
use crate::io::AtomicFile;
use std::io::Write;
use std::path::Path;

/// The text of `report.md` for the model folder `model`, read as `m`, with its metrics and
/// singular values `sv` (largest first).
pub(super) fn render(
    model: &Path,
    m: &Model,
    metrics: &[MetricRow],
    sv: &[(f64, usize)],
    samples: bool,
) -> String {
    let (k, n) = (m.k, m.n);
    let last = metrics.last();
    let held_last = metrics.iter().rev().find(|r| r.heldout_rmse.is_finite());
    // The K×K Gram only for dictionaries where it is cheap; the table says so otherwise.
    let coh = max_coherence(&m.d, k, n);
    let used = m.usage.iter().filter(|&&u| u > 0).count();
    let mut md = String::new();
    md.push_str(&format!("# Dictionary report: {}\n\n", model.display()));
    md.push_str("| figure | value |\n|---|---|\n");
    let mut row = |a: &str, b: String| md.push_str(&format!("| {a} | {b} |\n"));
    row("atoms K × dimension n", format!("{k} × {n}"));
    row(
        "grid",
        m.grid
            .map_or("none (profiles)".into(), |g| format!("{g} × {g}")),
    );
    if let Some(t) = &m.train {
        row("algorithm", t.params.algorithm.clone());
        row("sparsity s", t.params.sparsity.to_string());
        row(
            "inputs",
            t.params
                .inputs
                .iter()
                .map(|i| i.name.clone())
                .collect::<Vec<_>>()
                .join(", "),
        );
        row("complete", t.complete.to_string());
    }
    row("steps", last.map_or("0".into(), |r| r.step.to_string()));
    row(
        "signals coded",
        last.map_or("0".into(), |r| r.seen.to_string()),
    );
    row(
        "last batch RMSE",
        last.map_or("–".into(), |r| format!("{:.6}", r.batch_rmse)),
    );
    row(
        "last held-out RMSE",
        held_last.map_or("–".into(), |r| format!("{:.6}", r.heldout_rmse)),
    );
    // Surface-space errors on the held-out rows (train.json's summary): the code's, PCA's
    // with as many components, and the plane's (1 by definition).
    let (ours, pca) = (
        m.summary_f64("heldout_surface_error"),
        m.summary_f64("pca_surface_error"),
    );
    if let Some(t) = &m.train {
        let s = t.params.sparsity;
        row(
            "held-out surface error ‖Φ(x − x̂)‖ / ‖Φx‖",
            ours.map_or("–".into(), |e| format!("{e:.4}")),
        );
        row(
            &format!("the same for PCA-{s} / the plane alone"),
            format!("{} / 1", pca.map_or("–".into(), |e| format!("{e:.4}"))),
        );
        if let (Some(o), Some(p)) = (ours, pca) {
            row(
                "dictionary vs PCA",
                if o < p {
                    format!(
                        "beats PCA-{s}: {:.0}% less surface error",
                        100.0 * (1.0 - o / p)
                    )
                } else {
                    format!(
                        "does not beat PCA-{s}: {:.0}% more surface error",
                        100.0 * (o / p - 1.0)
                    )
                },
            );
        }
    }
    row(
        "top 4 singular values",
        sv.iter()
            .take(4)
            .map(|s| format!("{:.4}", s.0))
            .collect::<Vec<_>>()
            .join(", "),
    );
    row(
        "max coherence \\|⟨dᵢ, dⱼ⟩\\|",
        coh.map_or(format!("not computed (K > {MAX_COHERENCE_ATOMS})"), |c| {
            format!("{c:.4}")
        }),
    );
    row("atoms used in the last pass", format!("{used} of {k}"));
    md.push_str("\n## Atoms, most used first (Fig. 4)\n\n![atoms](atoms.png)\n");
    md.push_str("\n## Singular values (Fig. 6, 7)\n\n![singular values](singular_values.png)\n");
    md.push_str("\n## Principal atoms (Fig. 6, 7)\n\n![principal atoms](principal_atoms.png)\n");
    md.push_str("\n## Convergence (Fig. 3)\n\n![convergence](convergence.png)\n");
    if samples {
        md.push_str(
            "\n## Sample patches\n\nEach row: the support points in the patch's local frame \
             (seen along the normal, coloured by height), the surface fitted to them, and the \
             surface of its code, on one height scale.\n\n![sample patches](patches.png)\n",
        );
    } else if m.basis.is_some() && m.train.is_some() {
        md.push_str(
            "\n## Sample patches\n\nNot drawn: the training shards that train.json names \
             were not found from here.\n",
        );
    }
    md
}

/// Writes `md` to `path` atomically.
pub(super) fn write(path: &Path, md: &str) -> Result<()> {
    let file = AtomicFile::create(path)?;
    let mut hdl = file.handle()?;
    hdl.write_all(md.as_bytes())
        .map_err(|e| Error::io(file.temp_path(), "cannot write", e))?;
    drop(hdl);
    file.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_without_train_json() {
        let m = Model {
            npy: "m/dictionary.npy".into(),
            k: 2,
            n: 2,
            d: vec![1.0, 0.0, 0.6, 0.8],
            usage: vec![3, 0],
            grid: None,
            basis: None,
            train: None,
        };
        let metrics = [
            MetricRow {
                step: 1,
                seen: 10,
                batch_rmse: 0.5,
                heldout_rmse: 0.4,
                heldout_surface_error: 0.3,
            },
            MetricRow {
                step: 2,
                seen: 20,
                batch_rmse: 0.25,
                heldout_rmse: f64::NAN,
                heldout_surface_error: f64::NAN,
            },
        ];
        let md = render(Path::new("m"), &m, &metrics, &[(2.0, 0), (1.0, 1)], false);
        let want = "# Dictionary report: m\n\n| figure | value |\n|---|---|\n\
                    | atoms K × dimension n | 2 × 2 |\n\
                    | grid | none (profiles) |\n\
                    | steps | 2 |\n\
                    | signals coded | 20 |\n\
                    | last batch RMSE | 0.250000 |\n\
                    | last held-out RMSE | 0.400000 |\n\
                    | top 4 singular values | 2.0000, 1.0000 |\n\
                    | max coherence \\|⟨dᵢ, dⱼ⟩\\| | 0.6000 |\n\
                    | atoms used in the last pass | 1 of 2 |\n";
        assert!(md.starts_with(want), "{md}");
        assert!(md.ends_with("![convergence](convergence.png)\n"), "{md}");
    }

    #[test]
    fn the_table_without_metrics() {
        let m = Model {
            npy: "m/dictionary.npy".into(),
            k: 1,
            n: 4,
            d: vec![0.5; 4],
            usage: vec![1],
            grid: Some(2),
            basis: None,
            train: None,
        };
        let md = render(Path::new("m"), &m, &[], &[], false);
        assert!(md.contains("| grid | 2 × 2 |\n"), "{md}");
        assert!(
            md.contains("| steps | 0 |\n| signals coded | 0 |\n"),
            "{md}"
        );
        assert!(md.contains("| last batch RMSE | – |\n| last held-out RMSE | – |\n"));
        assert!(md.contains("| top 4 singular values |  |\n"), "{md}");
    }
}
