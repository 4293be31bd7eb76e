//! What to train: [`TrainOptions`], the learner ([`Algorithm`]), the defaults, and the
//! [`Progress`] a run reports as it goes.

use std::path::PathBuf;

/// Which learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Algorithm {
    /// Streaming mini-batch K-SVD.
    Online,
    /// Exact (batch) K-SVD.
    Batch,
}

impl Algorithm {
    /// The name `train.json` records.
    pub(super) fn name(self) -> &'static str {
        match self {
            Algorithm::Online => "online",
            Algorithm::Batch => "batch",
        }
    }
}

/// What to train.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Parquet files or folders.
    pub inputs: Vec<PathBuf>,
    /// The model folder.
    pub out: PathBuf,
    /// K.
    pub atoms: usize,
    /// s (L): non-zeros per code.
    pub sparsity: usize,
    /// The signal column.
    pub column: String,
    /// The learner.
    pub algorithm: Algorithm,
    /// Online: the most passes over the data (it may stop earlier on convergence).
    pub epochs: u32,
    /// Batch: K-SVD iterations. Online: a cap on mini-batch steps.
    pub iterations: Option<u64>,
    /// Signals per mini-batch; `None` chooses from the budget.
    pub batch_size: Option<usize>,
    /// Bytes the trainer may hold.
    pub memory_budget: u64,
    /// Checkpoint every N steps.
    pub checkpoint_every: Option<u64>,
    /// Checkpoint every S seconds.
    pub checkpoint_secs: f64,
    /// Continue from the newest good checkpoint.
    pub resume: bool,
    /// Seeds the held-out choice, the initial atoms and the generator.
    pub seed: u64,
    /// The most held-out rows.
    pub holdout: usize,
    /// ρ of the forgetting schedule (see [`forgetting`](super::forgetting)).
    pub forgetting: f64,
    /// Online: stop when the mean batch RMSE of a window of 64·K signals improves on the
    /// window before by less than this fraction (0: never).
    pub tolerance: f64,
    /// Worker threads (0: all cores).
    pub threads: usize,
    /// Hold the training rows in memory when they fit the budget (the result is the same
    /// either way; off, every epoch streams from Parquet).
    pub cache: bool,
}

impl TrainOptions {
    /// Defaults for everything but the inputs, output, K and s.
    pub fn new(inputs: Vec<PathBuf>, out: PathBuf, atoms: usize, sparsity: usize) -> Self {
        TrainOptions {
            inputs,
            out,
            atoms,
            sparsity,
            column: "coeffs".into(),
            algorithm: Algorithm::Online,
            epochs: DEFAULT_EPOCHS,
            iterations: None,
            batch_size: None,
            memory_budget: 512 << 20,
            checkpoint_every: None,
            checkpoint_secs: 60.0,
            resume: false,
            seed: 0,
            holdout: 10_000,
            forgetting: DEFAULT_FORGETTING,
            tolerance: DEFAULT_TOLERANCE,
            threads: 0,
            cache: true,
        }
    }
}

/// Most online epochs by default.
pub const DEFAULT_EPOCHS: u32 = 50;
/// Default ρ.
pub const DEFAULT_FORGETTING: f64 = 20.0;
/// Default convergence tolerance.
pub const DEFAULT_TOLERANCE: f64 = 5e-3;
/// Default batch K-SVD iterations (the paper's Fig. 3 runs 25–30).
pub const DEFAULT_ITERATIONS: u64 = 30;
/// Default mini-batch size, lowered when the budget needs it.
pub const DEFAULT_BATCH: usize = 1024;

/// A progress report.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Signals coded so far in the current epoch (online) or in all iterations (batch).
    pub seen: u64,
    /// Signals in an epoch (online; training may stop before the epoch cap) or in all
    /// iterations (batch).
    pub total: u64,
    /// The latest batch RMSE.
    pub rmse: f64,
    /// Epoch (online) or iteration (batch), 0-based.
    pub epoch: u32,
}
