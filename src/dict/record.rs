//! The records `train` writes and `output` stores: the parameters that decide a model
//! ([`Params`], [`InputId`], in `train.json`, checkpoints and `dictionary.parquet`), one
//! metrics row ([`Metric`], in `metrics.csv` and checkpoints) and the outcome
//! ([`TrainSummary`], in `train.json`).
//!
//! A leaf: it imports nothing from `dict`, so [`super::train`] and [`super::output`] both
//! use it without using each other both ways. Re-exported as `dict::train::{…}`.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What a finished (or already complete) training reports.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// The model folder.
    pub out: PathBuf,
    /// K, n, s.
    pub atoms: usize,
    /// Signal dimension.
    pub dim: usize,
    /// s.
    pub sparsity: usize,
    /// Steps (mini-batches or K-SVD iterations) done in total.
    pub steps: u64,
    /// Full passes over the training rows completed (online) or iterations (batch).
    pub epochs: u32,
    /// Signals coded / training rows: passes made, fractional when training converged
    /// mid-epoch.
    pub passes: f64,
    /// Training signals coded in total.
    pub signals_seen: u64,
    /// Training rows and held-out rows.
    pub train_rows: u64,
    /// Held-out rows.
    pub holdout_rows: u64,
    /// The last batch RMSE.
    pub rmse: f64,
    /// The last held-out RMSE (NaN without a held-out set).
    pub heldout_rmse: f64,
    /// The held-out rows' relative surface error ‖Φ(x − x̂)‖/‖Φx‖ of the final s-atom codes
    /// over the patch disc (the plane alone scores 1); NaN when the inputs do not say their
    /// basis (`patchdict.grid`, `patchdict.rbf_width`, `patchdict.radius`).
    pub heldout_surface_error: f64,
    /// The same for PCA with s components fitted on the training rows about the origin
    /// (NaN when the rows were streamed, or longer than `train::MAX_BASELINE_DIM`).
    pub pca_surface_error: f64,
    /// The step this run resumed from, if it did.
    pub resumed_from: Option<u64>,
    /// True when the model was already complete and nothing was done.
    pub already_complete: bool,
    /// Seconds this process trained.
    pub seconds: f64,
    /// Signals coded per second by this process.
    pub signals_per_sec: f64,
    /// The memory plan.
    pub memory: Vec<(String, u64)>,
    /// The mini-batch size used.
    pub batch_size: usize,
}

/// One input's identity in the parameters.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct InputId {
    /// File name.
    pub name: String,
    /// Path as given.
    pub path: String,
    /// Rows.
    pub rows: u64,
    /// Size in bytes.
    pub bytes: u64,
    /// XXH64 of the last 64 KiB.
    pub footer_hash: String,
}

/// Everything that decides the result; a resume must match it exactly.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Params {
    /// `online` or `batch`.
    pub algorithm: String,
    /// K.
    pub atoms: usize,
    /// s.
    pub sparsity: usize,
    /// Signal column.
    pub column: String,
    /// n.
    pub dim: usize,
    /// G when the inputs carry `patchdict.grid`.
    pub grid: Option<usize>,
    /// Online epoch cap.
    pub epochs: u32,
    /// Batch iterations, or the online step cap.
    pub iterations: Option<u64>,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Seed.
    pub seed: u64,
    /// Held-out rows actually held out.
    pub holdout: u64,
    /// ρ.
    pub forgetting: f64,
    /// Convergence tolerance.
    pub tolerance: f64,
    /// Reservoir capacity.
    pub reservoir: usize,
    /// Dead-atom window in signals.
    pub window: u64,
    /// The inputs in order.
    pub inputs: Vec<InputId>,
}

/// One metrics row (timing lives outside the state, so checkpoints stay deterministic).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metric {
    /// Step.
    pub step: u64,
    /// Epoch or iteration.
    pub epoch: u32,
    /// Signals coded so far.
    pub seen: u64,
    /// RMSE of this step's batch (online) or of all signals (batch), before the update.
    pub batch_rmse: f64,
    /// Held-out RMSE after the update, NaN when not evaluated.
    pub heldout_rmse: f64,
    /// The held-out rows' relative surface error `‖Φ(x − x̂)‖/‖Φx‖` when `heldout_rmse`
    /// was evaluated (NaN otherwise, or when the inputs do not say their basis).
    pub heldout_surface_error: f64,
    /// Atoms replaced at this step.
    pub replaced: u64,
    /// Largest |⟨d_i, d_j⟩|, i ≠ j, after the step.
    pub max_coherence: f64,
}
