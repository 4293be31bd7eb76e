//! `patchdict report MODEL_DIR`: what was learned, as pictures (§III of the paper).
//!
//! - `atoms.png`: every atom as the height field it stands for, rendered over the patch's
//!   unit disc and seen from above (`--coefficients`: its G×G coefficient grid), most used
//!   first, on one symmetric viridis-like scale with a colour bar (the paper's Fig. 4);
//! - `singular_values.png`: the dictionary's largest singular values, the top 4 highlighted
//!   (Fig. 6 and 7);
//! - `principal_atoms.png`: the right singular vectors of those 4 (Fig. 6 and 7);
//! - `convergence.png`: batch and held-out RMSE against iteration (batch) or signals seen
//!   (online) (Fig. 3);
//! - `patches.png`: sample patches, each as its support points in the local frame, the
//!   surface fitted to them and the surface of its s-atom code (`samples`);
//! - `report.md`, which embeds them beside a table of the figures.
//!
//! Text is drawn with DejaVu Sans compiled into the binary, so no system font is needed.
//! Atoms whose length is not a square, with no `patchdict.grid` in the metadata, are drawn
//! as profiles (one curve per atom) instead of heat maps.
//!
//! The pieces: `canvas` (the RGB buffer, the font, viridis, PNG encoding and atomic
//! writes), `model` (reading the model folder), `spectrum` (singular values, principal atoms,
//! coherence), `charts` (the four PNGs) and `markdown` (`report.md`). This module runs them
//! in order.

mod canvas;
mod charts;
mod markdown;
mod model;
mod samples;
pub use samples::SampleSummary;
mod spectrum;

pub use canvas::viridis;

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// What `report` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReportSummary {
    /// The output folder.
    pub out: PathBuf,
    /// Files written, in order.
    pub files: Vec<String>,
    /// K, n and G (None: drawn as profiles).
    pub atoms: usize,
    /// Signal dimension.
    pub dim: usize,
    /// Grid size used for heat maps.
    pub grid: Option<usize>,
    /// The largest singular values (up to 32).
    pub singular_values: Vec<f64>,
    /// The sample patches of `patches.png` (empty when it was not drawn).
    pub samples: Vec<samples::SampleSummary>,
}

/// What `report` writes.
const REPORT_FILES: &[&str] = &[
    "atoms.png",
    "singular_values.png",
    "principal_atoms.png",
    "convergence.png",
    "patches.png",
    "report.md",
];

/// How `report` draws.
#[derive(
    Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::Args,
)]
#[serde(default)]
pub struct ReportParams {
    /// Draw atoms as their G×G coefficient grids instead of the surfaces they stand for
    /// over the patch's disc.
    #[arg(long)]
    pub coefficients: bool,
    /// The tiles folder the training patches were cut from, for the support points of
    /// `patches.png`. Default: the one the patch stage recorded in its `_manifest.json`.
    #[arg(long)]
    pub tiles: Option<PathBuf>,
}

/// Writes the report of `model` into `out` (default: the model folder).
pub fn report(model: &Path, out: Option<&Path>, params: &ReportParams) -> Result<ReportSummary> {
    canvas::font_once()?;
    let m = model::Model::load(model)?;
    let out = out.unwrap_or(model).to_path_buf();
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, "cannot create", e))?;
    // No lock: a report may be drawn in a model folder while `train` still holds it. So only
    // the temporaries of report processes that no longer exist are removed.
    crate::io::remove_dead_temporaries(&out, REPORT_FILES)?;
    let metrics = model::read_metrics(model)?;

    let mut files = Vec::new();
    let look = charts::Look::of(&m, params.coefficients);
    charts::atoms(&out.join("atoms.png"), &m, &look)?;
    files.push("atoms.png".to_string());

    // Singular values and right singular vectors of D (K × n).
    let (sv, right) = spectrum::singular(&m.d, m.k, m.n, &m.npy)?;
    let top_n = sv.len().min(32);
    charts::singular_values(&out.join("singular_values.png"), &sv[..top_n])?;
    files.push("singular_values.png".to_string());

    charts::principal_atoms(&out.join("principal_atoms.png"), &sv, &right, &look)?;
    files.push("principal_atoms.png".to_string());

    let pca = m
        .train
        .as_ref()
        .and_then(|t| Some((t.params.sparsity, m.summary_f64("pca_surface_error")?)));
    charts::convergence(&out.join("convergence.png"), &metrics, m.is_batch(), pca)?;
    files.push("convergence.png".to_string());

    let samples = samples::pick(&m, model, params.tiles.as_deref())?;
    if let (Some(samples), Some(basis), Some(t)) = (&samples, &m.basis, &m.train) {
        samples::draw(&out.join("patches.png"), samples, basis, t.params.sparsity)?;
        files.push("patches.png".to_string());
    }

    markdown::write(
        &out.join("report.md"),
        &markdown::render(model, &m, &metrics, &sv, samples.is_some()),
    )?;
    files.push("report.md".to_string());
    Ok(ReportSummary {
        out,
        files,
        atoms: m.k,
        dim: m.n,
        grid: m.grid,
        singular_values: sv.iter().take(top_n).map(|s| s.0).collect(),
        samples: samples
            .iter()
            .flatten()
            .map(samples::Sample::summary)
            .collect(),
    })
}
