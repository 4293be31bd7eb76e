//! `patchdict train`: dictionary learning for the paper's eq. 1 (§II.B),
//! min ‖F − DX‖²_F s.t. ‖x_i‖₀ ≤ s, on data far larger than memory.
//!
//! Two learners share one state, one checkpoint format and one output writer:
//! - `online` (default): a streaming mini-batch K-SVD. Each batch is coded by Batch-OMP
//!   with the current dictionary, its sufficient statistics A = Σ x̂x̂ᵀ, B = Σ f x̂ᵀ are
//!   folded in with a forgetting factor, and every atom takes the K-SVD rank-1 step computed
//!   from A and B, u_j = b_j − D a_j + d_j A_jj, normalised to unit norm.
//! - `batch`: exact K-SVD (Aharon, Elad & Bruckstein 2006) for data that fits the budget,
//!   each atom replaced by the leading singular pair of its restricted residual.
//!
//! Everything that decides the result is in [`State`], which a checkpoint stores bit for
//! bit, and every computation is identical for any thread count, so a resumed run ends
//! with the same bytes as an uninterrupted one.

use super::checkpoint::{self, Writer};
use super::omp::{self, Codes, Dictionary};
use super::output;
use super::rng::{name_hash, row_hash, SplitMix};
use super::signals::{self, Cursor, Decoded, SignalSet, SignalStream};
use super::simd::{self, multiversion};
use crate::error::{Error, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BinaryHeap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Algorithm {
    /// Streaming mini-batch K-SVD.
    Online,
    /// Exact (batch) K-SVD.
    Batch,
}

impl Algorithm {
    fn name(self) -> &'static str {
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
    /// ρ of the forgetting schedule (see [`forgetting`]).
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
/// Batch K-SVD replaces an atom used by fewer signals than this (KSVD-Box's threshold).
pub const MIN_USERS: usize = 4;
/// Two atoms more coherent than this are duplicates (KSVD-Box's threshold).
pub const MAX_COHERENCE: f64 = 0.99;

/// The forgetting factor applied to A and B before a batch of `m` signals is added when
/// `seen` have been added before: β = (seen / (seen + m))^ρ.
///
/// Why: the product of these factors gives a signal seen at count s the weight (s/t)^ρ at
/// count t, so the statistics remember about t/(ρ+1) signals: a fixed fraction of the
/// stream, growing without bound. Mairal et al.'s β (scikit-learn, SPAMS) saturates at a
/// memory of about batch² + steps signals, ~0.1–0.2M even after 10M, which throws away most
/// of a long stream. ρ > 0 still discounts the codes made early with a poor dictionary,
/// whose weight falls as (s/t)^ρ; ρ = 0 is a plain running sum.
pub fn forgetting(seen: u64, m: u64, rho: f64) -> f64 {
    if seen == 0 {
        return 0.0;
    }
    (seen as f64 / (seen + m) as f64).powf(rho)
}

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

impl Params {
    fn differences(&self, other: &Params) -> Vec<String> {
        let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) =
            (serde_json::to_value(self), serde_json::to_value(other))
        else {
            return vec!["parameters".into()];
        };
        a.iter()
            .filter(|(k, v)| b.get(*k) != Some(v))
            .map(|(k, v)| {
                let was = b.get(k).map(|w| w.to_string()).unwrap_or_default();
                if k == "inputs" {
                    let names = |p: &Params| -> Vec<String> {
                        p.inputs
                            .iter()
                            .map(|i| {
                                format!(
                                    "{} ({} rows, {} bytes, footer {})",
                                    i.path, i.rows, i.bytes, i.footer_hash
                                )
                            })
                            .collect()
                    };
                    let (a, b) = (names(self), names(other));
                    let changed: Vec<&String> = a.iter().filter(|x| !b.contains(x)).collect();
                    let gone: Vec<&String> = b.iter().filter(|x| !a.contains(x)).collect();
                    return format!("inputs: now {changed:?} where the checkpoint had {gone:?}");
                }
                format!("{k}: {was} in the checkpoint, {v} now")
            })
            .collect()
    }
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
    /// Atoms replaced at this step.
    pub replaced: u64,
    /// Largest |⟨d_i, d_j⟩|, i ≠ j, after the step.
    pub max_coherence: f64,
}

/// The worst-represented recent signals, from which dead and duplicate atoms are replaced.
#[derive(Debug, Clone, Default, PartialEq)]
struct Reservoir {
    cap: usize,
    /// (squared error, order, signal), largest error first after `offer`.
    items: Vec<(f64, u64, Vec<f32>)>,
}

impl Reservoir {
    fn offer(&mut self, signals: &[f32], n: usize, codes: &Codes, order0: u64) {
        let mut cand: Vec<(f64, u64, usize)> = codes
            .residual2
            .iter()
            .enumerate()
            .map(|(i, &e)| (e, order0 + i as u64, i))
            .collect();
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        cand.truncate(self.cap);
        for (e, o, i) in cand {
            self.items
                .push((e, o, signals[i * n..(i + 1) * n].to_vec()));
        }
        self.items
            .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        self.items.truncate(self.cap);
    }

    fn take(&mut self) -> Option<Vec<f32>> {
        while !self.items.is_empty() {
            let (_, _, x) = self.items.remove(0);
            if x.iter().any(|&v| v != 0.0) {
                return Some(x);
            }
        }
        None
    }
}

/// The whole training state.
#[derive(Debug, Clone, PartialEq)]
struct State {
    step: u64,
    epoch: u32,
    /// Next row of the current epoch, and its ordinal among training rows.
    cursor: Cursor,
    ordinal: u64,
    seen: u64,
    d: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
    usage_window: Vec<u64>,
    window_signals: u64,
    usage_epoch: Vec<u64>,
    usage_last: Vec<u64>,
    reservoir: Reservoir,
    rng: SplitMix,
    metrics: Vec<Metric>,
    done: bool,
}

/// Reads a checkpoint file as `--resume` does: the frame and checksum, the parameters JSON,
/// then the state for a K × n dictionary. For the fuzz target (`fuzz/`); never panics.
#[doc(hidden)]
pub fn read_checkpoint_for_fuzzing(path: &Path, k: usize, n: usize) -> Result<()> {
    let payload = checkpoint::read(path)?;
    let (params, _state) = State::decode(path, &payload, k, n)?;
    let _ = serde_json::from_slice::<Params>(&params);
    Ok(())
}

impl State {
    fn encode(&self, params_json: &[u8]) -> Vec<u8> {
        let mut w = Writer::default();
        w.bytes(params_json);
        w.u64(self.step);
        w.u64(self.epoch as u64);
        w.u64(self.cursor.file as u64);
        w.u64(self.cursor.row);
        w.u64(self.ordinal);
        w.u64(self.seen);
        w.f64s(&self.d);
        w.f64s(&self.a);
        w.f64s(&self.b);
        w.u64s(&self.usage_window);
        w.u64(self.window_signals);
        w.u64s(&self.usage_epoch);
        w.u64s(&self.usage_last);
        w.u64(self.reservoir.cap as u64);
        w.u64(self.reservoir.items.len() as u64);
        for (e, o, x) in &self.reservoir.items {
            w.f64(*e);
            w.u64(*o);
            w.f32s(x);
        }
        w.u64(self.rng.0);
        w.u64(self.metrics.len() as u64);
        for m in &self.metrics {
            w.u64(m.step);
            w.u64(m.epoch as u64);
            w.u64(m.seen);
            w.f64(m.batch_rmse);
            w.f64(m.heldout_rmse);
            w.u64(m.replaced);
            w.f64(m.max_coherence);
        }
        w.u64(self.done as u64);
        w.0
    }

    fn decode(path: &Path, payload: &[u8], k: usize, n: usize) -> Result<(Vec<u8>, State)> {
        let mut r = checkpoint::reader(path, payload);
        let params = r.bytes()?.to_vec();
        let step = r.u64()?;
        let epoch = r.u64()? as u32;
        let cursor = Cursor {
            file: r.u64()? as usize,
            row: r.u64()?,
        };
        let ordinal = r.u64()?;
        let seen = r.u64()?;
        let d = r.f64s(Some(k * n))?;
        let a = r.f64s(Some(k * k))?;
        let b = r.f64s(Some(k * n))?;
        let usage_window = r.u64s(Some(k))?;
        let window_signals = r.u64()?;
        let usage_epoch = r.u64s(Some(k))?;
        let usage_last = r.u64s(Some(k))?;
        let cap = r.u64()? as usize;
        let count = r.u64()?;
        if count > cap as u64 || cap > 1 << 20 {
            return Err(Error::malformed(
                path,
                crate::error::Location::File,
                "checkpoint reservoir holds more than its capacity",
            ));
        }
        let mut items = Vec::new();
        for _ in 0..count {
            let e = r.f64()?;
            let o = r.u64()?;
            items.push((e, o, r.f32s(Some(n))?));
        }
        let rng = SplitMix(r.u64()?);
        let count = r.u64()?;
        let mut metrics = Vec::new();
        for _ in 0..count {
            metrics.push(Metric {
                step: r.u64()?,
                epoch: r.u64()? as u32,
                seen: r.u64()?,
                batch_rmse: r.f64()?,
                heldout_rmse: r.f64()?,
                replaced: r.u64()?,
                max_coherence: r.f64()?,
            });
        }
        let done = r.u64()? != 0;
        r.finish()?;
        Ok((
            params,
            State {
                step,
                epoch,
                cursor,
                ordinal,
                seen,
                d,
                a,
                b,
                usage_window,
                window_signals,
                usage_epoch,
                usage_last,
                reservoir: Reservoir { cap, items },
                rng,
                metrics,
                done,
            },
        ))
    }

    fn dictionary(&self, n: usize, k: usize) -> Dictionary {
        Dictionary::new(n, k, self.d.iter().map(|&v| v as f32).collect())
    }
}

/// The memory plan: what the trainer holds, in bytes.
#[derive(Debug, Clone)]
pub struct MemoryPlan {
    /// (what, bytes), summed against the budget.
    pub items: Vec<(String, u64)>,
    /// True when the training rows are held in memory (no re-reading per epoch).
    pub in_memory: bool,
    /// Mini-batch size.
    pub batch: usize,
}

impl MemoryPlan {
    /// Bytes in total.
    pub fn total(&self) -> u64 {
        self.items.iter().map(|i| i.1).sum()
    }
}

#[allow(clippy::too_many_arguments)]
fn plan_memory(
    k: usize,
    n: usize,
    s: usize,
    threads: usize,
    holdout: u64,
    train_rows: u64,
    reservoir: usize,
    algorithm: Algorithm,
    batch: Option<usize>,
    budget: u64,
    cache: bool,
) -> Result<MemoryPlan> {
    let (k64, n64) = (k as u64, n as u64);
    let code = Codes::bytes_per_signal(s);
    let mut fixed = vec![
        (
            "dictionary (f64 master, f32 copy)".to_string(),
            k64 * n64 * 12,
        ),
        ("Gram matrix G".to_string(), k64 * k64 * 4),
        ("statistics A (f64)".to_string(), k64 * k64 * 8),
        ("statistics B (f64)".to_string(), k64 * n64 * 8),
        (
            "coding scratch".to_string(),
            threads as u64 * omp::scratch_bytes(n, k, s),
        ),
        (
            "decode buffers".to_string(),
            signals::decode_bytes(n) + n64 * 4 * signals::DECODE_ROWS as u64,
        ),
        (
            "reservoir".to_string(),
            reservoir as u64 * (n64 * 4 + 64) * 2,
        ),
        (
            "held-out rows and codes".to_string(),
            holdout * (n64 * 4 + code + 16),
        ),
        (
            "initial-atom candidates".to_string(),
            2 * k64 * (n64 * 4 + 16),
        ),
        ("atom sweep P = A·D (f64)".to_string(), k64 * n64 * 8),
        (
            "dictionary being rebuilt".to_string(),
            k64 * n64 * 4 + k64 * k64 * 4,
        ),
        (
            // The encoded state and its framed copy; the metrics it also holds grow by
            // 56 bytes a step and are not counted.
            "checkpoint being written (×2)".to_string(),
            2 * ((2 * k64 * n64 + k64 * k64 + 3 * k64) * 8 + reservoir as u64 * (n64 * 4 + 32)),
        ),
    ];
    let fixed_sum: u64 = fixed.iter().map(|i| i.1).sum();
    let per_batch_row = n64 * 4 + code;
    let data = train_rows * (n64 * 4 + 12);
    if algorithm == Algorithm::Batch {
        // All signals, their codes, the per-atom index, and the worst-case restricted
        // residual (an atom used by every signal).
        fixed.push(("training signals".into(), data));
        fixed.push(("codes of all signals".into(), train_rows * code));
        // The per-atom lists may hold up to twice their length while they grow.
        fixed.push(("atom → signal index".into(), 2 * train_rows * s as u64 * 8));
        fixed.push(("worst-signal order".into(), train_rows * 8));
        fixed.push((
            "restricted residual (worst case)".into(),
            train_rows * n64 * 8,
        ));
        let plan = MemoryPlan {
            items: fixed,
            in_memory: true,
            batch: train_rows as usize,
        };
        if plan.total() > budget {
            return Err(refusal(
                &plan,
                budget,
                "batch K-SVD holds every signal; use --algorithm online or raise --memory-budget",
            ));
        }
        return Ok(plan);
    }
    // The default batch is chosen without the per-thread scratch, so that it (and with it
    // the result) does not depend on the thread count; the full plan is checked below.
    let scratch = threads as u64 * omp::scratch_bytes(n, k, s);
    let fit = |b: usize| {
        (b as u64)
            .checked_mul(per_batch_row)
            .is_some_and(|v| fixed_sum - scratch + v <= budget)
    };
    let b = match batch {
        Some(b) => b.min(train_rows.max(1) as usize),
        None => {
            // At most 1/8 of the data, so that even a small set gets several updates an
            // epoch.
            let mut b = DEFAULT_BATCH.min((train_rows / 8).max(64) as usize);
            while b > 64 && !fit(b) {
                b /= 2;
            }
            b
        }
    };
    fixed.push((
        format!("mini-batch ({b} signals and codes)"),
        (b as u64).saturating_mul(per_batch_row),
    ));
    let mut plan = MemoryPlan {
        items: fixed,
        in_memory: false,
        batch: b,
    };
    if plan.total() > budget {
        return Err(refusal(
            &plan,
            budget,
            "lower --batch-size or --atoms, or raise --memory-budget",
        ));
    }
    // Whole training set in memory when it fits beside everything else: later epochs then
    // cost no decoding. The result is the same either way.
    if cache && plan.total() + data <= budget {
        plan.items.push(("training signals (cached)".into(), data));
        plan.in_memory = true;
    }
    Ok(plan)
}

fn mib(b: u64) -> String {
    format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64)
}

fn refusal(plan: &MemoryPlan, budget: u64, hint: &str) -> Error {
    let items: Vec<String> = plan
        .items
        .iter()
        .map(|(w, b)| format!("{w} {}", mib(*b)))
        .collect();
    Error::Usage(format!(
        "--memory-budget {} cannot hold the trainer: it needs {} ({}); {hint}",
        mib(budget),
        mib(plan.total()),
        items.join(", ")
    ))
}

/// The k rows with the smallest (hash, file, row), as (file, row) sorted by position.
fn smallest_rows(set: &SignalSet, seed: u64, k: usize, exclude: &[(u32, u64)]) -> Vec<(u32, u64)> {
    if k == 0 {
        return Vec::new();
    }
    let mut heap: BinaryHeap<(u64, u32, u64)> = BinaryHeap::with_capacity(k + 1);
    for (fi, f) in set.files.iter().enumerate() {
        let nh = name_hash(&f.name);
        for row in 0..f.rows {
            let h = row_hash(seed, nh, row);
            if heap.len() == k {
                if let Some(top) = heap.peek() {
                    if (h, fi as u32, row) >= *top {
                        continue;
                    }
                }
            }
            if exclude.binary_search(&(fi as u32, row)).is_ok() {
                continue;
            }
            heap.push((h, fi as u32, row));
            if heap.len() > k {
                heap.pop();
            }
        }
    }
    let mut v: Vec<(u32, u64)> = heap.into_iter().map(|(_, f, r)| (f, r)).collect();
    v.sort_unstable();
    v
}

/// Reads the given rows (sorted by position), in that order.
fn read_rows(set: &SignalSet, rows: &[(u32, u64)]) -> Result<Vec<f32>> {
    let n = set.dim;
    let mut sorted: Vec<(u32, u64, usize)> = rows
        .iter()
        .enumerate()
        .map(|(i, &(f, r))| (f, r, i))
        .collect();
    sorted.sort();
    let mut out = vec![0f32; rows.len() * n];
    let mut stream: Option<SignalStream> = None;
    let mut cur: Option<Decoded> = None;
    for &(f, r, i) in &sorted {
        // Reuse the decoded batch when it covers the row; else seek.
        let covered = cur.as_ref().is_some_and(|d| {
            d.file == f as usize && d.first_row <= r && r < d.first_row + d.batch.num_rows() as u64
        });
        if !covered {
            // Read on when the row is ahead in the same row group (a reopen would decode
            // that group from its start again); reopen to jump to a later group.
            let ahead = stream.as_ref().is_some_and(|s| {
                let c = s.cursor();
                let file = &set.files[f as usize];
                c.file == f as usize
                    && c.row <= r
                    && file.row_group_of(r) == file.row_group_of(c.row)
            });
            if !ahead {
                stream = Some(set.stream(
                    Cursor {
                        file: f as usize,
                        row: r,
                    },
                    false,
                ));
            }
            while let Some(s) = stream.as_mut() {
                match s.next_batch()? {
                    Some(d) => {
                        let end = d.first_row + d.batch.num_rows() as u64;
                        let hit = d.file == f as usize && d.first_row <= r && r < end;
                        cur = Some(d);
                        if hit {
                            break;
                        }
                    }
                    None => {
                        return Err(Error::malformed(
                            &set.files[f as usize].path,
                            crate::error::Location::Record {
                                what: "row",
                                index: r,
                            },
                            "the file ended before this row (it holds fewer rows than its footer \
                             says)",
                        ))
                    }
                }
            }
        }
        let Some(d) = cur.as_ref() else {
            return Err(Error::Internal("row read failed".into()));
        };
        let idx = (r - d.first_row) as usize;
        signals::row_values(set, d, idx, &mut out[i * n..(i + 1) * n])
            .map_err(|w| signals::decoded_row_error(set, d, idx, w))?;
    }
    Ok(out)
}

/// Where training rows come from: memory when they fit, else the Parquet stream.
#[allow(clippy::large_enum_variant)] // one value per run
enum Source<'a> {
    Memory {
        data: Vec<f32>,
    },
    Stream {
        set: &'a SignalSet,
        held: &'a [(u32, u64)],
        stream: Option<SignalStream<'a>>,
        pending: Option<(Decoded, usize)>,
    },
}

impl<'a> Source<'a> {
    /// Fills `out` with up to `max` training rows from `cursor`, advancing it. Returns the
    /// number of rows; 0 at the end of the epoch.
    fn fill(
        &mut self,
        n: usize,
        cursor: &mut Cursor,
        ordinal: &mut u64,
        max: usize,
        out: &mut Vec<f32>,
    ) -> Result<usize> {
        out.clear();
        match self {
            Source::Memory { data } => {
                let start = *ordinal as usize * n;
                let end = (start + max * n).min(data.len());
                if start >= end {
                    return Ok(0);
                }
                out.extend_from_slice(&data[start..end]);
                let got = (end - start) / n;
                *ordinal += got as u64;
                Ok(got)
            }
            Source::Stream {
                set,
                held,
                stream,
                pending,
            } => {
                if stream.is_none() {
                    *stream = Some(set.stream(*cursor, false));
                    *pending = None;
                }
                let mut got = 0;
                let mut row = vec![0f32; n];
                while got < max {
                    if pending.is_none() {
                        let Some(s) = stream.as_mut() else { break };
                        match s.next_batch()? {
                            Some(d) => *pending = Some((d, 0)),
                            None => break,
                        }
                    }
                    let Some((d, i)) = pending.as_mut() else {
                        break;
                    };
                    let rows = d.batch.num_rows();
                    let view = signals::Rows::new(set, d)
                        .map_err(|w| signals::decoded_row_error(set, d, *i, w))?;
                    while *i < rows && got < max {
                        let r = d.first_row + *i as u64;
                        let f = d.file as u32;
                        if held.binary_search(&(f, r)).is_err() {
                            view.get(*i, &mut row)
                                .map_err(|w| signals::decoded_row_error(set, d, *i, w))?;
                            out.extend_from_slice(&row);
                            got += 1;
                        }
                        *i += 1;
                    }
                    *cursor = Cursor {
                        file: d.file,
                        row: d.first_row + *i as u64,
                    };
                    if *i >= rows {
                        *pending = None;
                    }
                }
                *ordinal += got as u64;
                Ok(got)
            }
        }
    }

    fn rewind(&mut self) {
        if let Source::Stream {
            stream, pending, ..
        } = self
        {
            *stream = None;
            *pending = None;
        }
    }
}

/// Reads every row in one pass: the training rows in order, and the held-out rows (sorted
/// by position) apart.
fn load_all(set: &SignalSet, held: &[(u32, u64)], rows: u64) -> Result<(Vec<f32>, Vec<f32>)> {
    let n = set.dim;
    let mut data = Vec::with_capacity(rows as usize * n);
    let mut held_x = Vec::with_capacity(held.len() * n);
    let mut stream = set.stream(Cursor::default(), false);
    let mut row = vec![0f32; n];
    while let Some(d) = stream.next_batch()? {
        let view =
            signals::Rows::new(set, &d).map_err(|w| signals::decoded_row_error(set, &d, 0, w))?;
        for i in 0..d.batch.num_rows() {
            view.get(i, &mut row)
                .map_err(|w| signals::decoded_row_error(set, &d, i, w))?;
            let pos = (d.file as u32, d.first_row + i as u64);
            if held.binary_search(&pos).is_ok() {
                held_x.extend_from_slice(&row);
            } else {
                data.extend_from_slice(&row);
            }
        }
    }
    Ok((data, held_x))
}

/// The position of the training row with index `ordinal` (held-out rows skipped); one past
/// the last file when `ordinal` is the number of training rows.
fn train_position(set: &SignalSet, held: &[(u32, u64)], ordinal: u64) -> Cursor {
    let mut left = ordinal;
    for (fi, f) in set.files.iter().enumerate() {
        let lo = held.partition_point(|h| h.0 < fi as u32);
        let hi = held.partition_point(|h| h.0 <= fi as u32);
        let held_f = &held[lo..hi];
        let train_f = f.rows - held_f.len() as u64;
        if left < train_f {
            // The left-th row of this file that is not held out.
            let mut r = left;
            for h in held_f {
                if h.1 <= r {
                    r += 1;
                } else {
                    break;
                }
            }
            return Cursor { file: fi, row: r };
        }
        left -= train_f;
    }
    Cursor {
        file: set.files.len(),
        row: 0,
    }
}

/// The index among training rows (held-out rows skipped) of a training row.
fn train_index(set: &SignalSet, held: &[(u32, u64)], pos: (u32, u64)) -> usize {
    let before: u64 = set.files[..pos.0 as usize].iter().map(|f| f.rows).sum();
    (before + pos.1) as usize - held.partition_point(|h| *h < pos)
}

fn rmse(codes: &Codes, n: usize) -> f64 {
    if codes.is_empty() {
        return f64::NAN;
    }
    (codes.residual2.iter().sum::<f64>() / (codes.len() * n) as f64).sqrt()
}

/// Folds a coded batch into A and B after scaling them by β. Rows of B (atoms) are split
/// among threads; each row sums its signals in batch order, so any thread count gives the
/// same bits.
fn accumulate(
    a: &mut [f64],
    b: &mut [f64],
    beta: f64,
    codes: &Codes,
    signals: &[f32],
    k: usize,
    n: usize,
) {
    if beta != 1.0 {
        a.iter_mut().for_each(|v| *v *= beta);
        b.par_chunks_mut(n * 64)
            .for_each(|c| c.iter_mut().for_each(|v| *v *= beta));
    }
    for i in 0..codes.len() {
        let (at, va) = codes.get(i);
        for (p, &ap) in at.iter().enumerate() {
            let row = &mut a[ap as usize * k..(ap as usize + 1) * k];
            for (q, &aq) in at.iter().enumerate() {
                row[aq as usize] += va[p] as f64 * va[q] as f64;
            }
        }
    }
    const ROWS: usize = 16;
    b.par_chunks_mut(ROWS * n)
        .enumerate()
        .for_each(|(c, chunk)| accumulate_b(chunk, (c * ROWS) as u32, codes, signals, n));
}

multiversion! {
    /// B's rows `lo..` (the atoms in `chunk`) += Σ_i x_ij f_i, signals in batch order.
    fn accumulate_b(chunk: &mut [f64], lo: u32, codes: &Codes, signals: &[f32], n: usize)
        => accumulate_b_impl
}

#[inline(always)]
fn accumulate_b_impl(chunk: &mut [f64], lo: u32, codes: &Codes, signals: &[f32], n: usize) {
    let hi = lo + (chunk.len() / n) as u32;
    for i in 0..codes.len() {
        let (at, va) = codes.get(i);
        let x = &signals[i * n..(i + 1) * n];
        for (&j, &v) in at.iter().zip(va) {
            if j >= lo && j < hi {
                let dst = &mut chunk[(j - lo) as usize * n..(j - lo + 1) as usize * n];
                simd::axpy_f64_f32(dst, v as f64, x);
            }
        }
    }
}

/// Atoms per block of the sweep below.
const SWEEP_BLOCK: usize = 32;

/// C (m×n, row stride `ldc`) = β·C + A (m×k, row stride `lda`) · B (k×n, row stride `ldb`),
/// all row-major f64.
#[allow(clippy::too_many_arguments)]
fn dgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    lda: usize,
    b: &[f64],
    ldb: usize,
    beta: f64,
    c: &mut [f64],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() >= (m - 1) * lda + k && b.len() >= k.saturating_sub(1) * ldb + n);
    assert!(c.len() >= (m - 1) * ldc + n);
    // SAFETY: the asserts above keep every element A[i*lda + p], B[p*ldb + j] and
    // C[i*ldc + j] (i < m, p < k, j < n) inside its slice; C does not alias A or B (it is
    // borrowed mutably while they are borrowed shared).
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            lda as isize,
            1,
            b.as_ptr(),
            ldb as isize,
            1,
            beta,
            c.as_mut_ptr(),
            ldc as isize,
            1,
        );
    }
}

/// One block-coordinate sweep of the K-SVD rank-1 step from the statistics,
/// d_j ← normalise(b_j − D a_j + d_j A_jj), atoms in order, each seeing the atoms updated
/// before it (Gauss–Seidel, as approximate K-SVD updates them).
///
/// P = A·D comes from one GEMM; after each block of [`SWEEP_BLOCK`] atoms the block's
/// changes reach the later rows of P through another GEMM, and within a block through a
/// few axpys. That is the same update as the plain per-atom loop with ~1/16 of its
/// scalar work.
fn update_atoms(d: &mut [f64], a: &[f64], b: &[f64], k: usize, n: usize, p: &mut Vec<f64>) {
    p.resize(k * n, 0.0);
    dgemm(k, k, n, a, k, d, n, 0.0, p, n);
    let mut delta = vec![0f64; SWEEP_BLOCK * n];
    let mut j0 = 0;
    while j0 < k {
        let j1 = (j0 + SWEEP_BLOCK).min(k);
        sweep_block(d, a, b, k, n, p, &mut delta, j0, j1);
        if j1 < k {
            let (_, later) = p.split_at_mut(j1 * n);
            dgemm(
                k - j1,
                j1 - j0,
                n,
                &a[j1 * k + j0..],
                k,
                &delta,
                n,
                1.0,
                later,
                n,
            );
        }
        j0 = j1;
    }
}

multiversion! {
    #[allow(clippy::too_many_arguments)]
    fn sweep_block(
        d: &mut [f64],
        a: &[f64],
        b: &[f64],
        k: usize,
        n: usize,
        p: &mut [f64],
        delta: &mut [f64],
        j0: usize,
        j1: usize,
    ) => sweep_block_impl
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sweep_block_impl(
    d: &mut [f64],
    a: &[f64],
    b: &[f64],
    k: usize,
    n: usize,
    p: &mut [f64],
    delta: &mut [f64],
    j0: usize,
    j1: usize,
) {
    for j in j0..j1 {
        let pj = &mut p[j * n..(j + 1) * n];
        // Changes of this block's earlier atoms.
        for i in j0..j {
            let aji = a[j * k + i];
            if aji != 0.0 {
                simd::axpy_f64(pj, aji, &delta[(i - j0) * n..(i - j0 + 1) * n]);
            }
        }
        let dl = &mut delta[(j - j0) * n..(j - j0 + 1) * n];
        dl.iter_mut().for_each(|v| *v = 0.0);
        let ajj = a[j * k + j];
        if ajj <= 0.0 {
            // Unused since it was (re)set: keep it.
            continue;
        }
        let dj = &mut d[j * n..(j + 1) * n];
        // u = b_j − P_j + A_jj d_j, kept in delta's row until normalised.
        for ((u, (&bv, &pv)), &dv) in dl
            .iter_mut()
            .zip(b[j * n..].iter().zip(pj.iter()))
            .zip(dj.iter())
        {
            *u = bv - pv + ajj * dv;
        }
        let norm = simd::dot_f64(dl, dl).sqrt();
        if norm > 1e-12 && norm.is_finite() {
            for (u, dv) in dl.iter_mut().zip(dj.iter_mut()) {
                let new = *u / norm;
                *u = new - *dv;
                *dv = new;
            }
        } else {
            dl.iter_mut().for_each(|v| *v = 0.0);
        }
    }
}

fn set_atom(d: &mut [f64], j: usize, n: usize, x: &[f32]) -> bool {
    let norm = x.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
    if norm <= 0.0 || !norm.is_finite() {
        return false;
    }
    for (dv, &xv) in d[j * n..(j + 1) * n].iter_mut().zip(x) {
        *dv = xv as f64 / norm;
    }
    true
}

/// Replaces duplicates (coherence above [`MAX_COHERENCE`]) and, when `dead` is set, atoms
/// unused over the window, from the reservoir; resets their rows and columns of A and B.
/// Returns how many were replaced.
fn replace_atoms(st: &mut State, dict: &Dictionary, k: usize, n: usize, dead: bool) -> u64 {
    let mut doomed = vec![false; k];
    for i in 0..k {
        for j in i + 1..k {
            if (dict.gram[i * k + j] as f64).abs() > MAX_COHERENCE && !doomed[i] && !doomed[j] {
                // Keep the more used of the pair.
                let loser = if st.usage_window[j] <= st.usage_window[i] {
                    j
                } else {
                    i
                };
                doomed[loser] = true;
            }
        }
    }
    if dead {
        for (doom, &u) in doomed.iter_mut().zip(&st.usage_window) {
            *doom |= u == 0;
        }
    }
    let mut replaced = 0;
    for (j, _) in doomed.iter().enumerate().filter(|(_, &d)| d) {
        let Some(x) = st.reservoir.take() else { break };
        if set_atom(&mut st.d, j, n, &x) {
            for i in 0..k {
                st.a[j * k + i] = 0.0;
                st.a[i * k + j] = 0.0;
            }
            st.b[j * n..(j + 1) * n].iter_mut().for_each(|v| *v = 0.0);
            st.usage_window[j] = 0;
            replaced += 1;
        }
    }
    replaced
}

fn heldout_rmse(ctx: &Ctx, dict: &Dictionary, held: &[f32], codes: &mut Codes) -> f64 {
    if held.is_empty() {
        return f64::NAN;
    }
    ctx.pool.install(|| omp::encode(dict, held, ctx.s, codes));
    rmse(codes, dict.n)
}

/// Trains a dictionary into `opts.out`. `progress` is called after every step; `warn`
/// receives warnings (a corrupt newest checkpoint, for one).
pub fn train(
    opts: &TrainOptions,
    progress: &mut dyn FnMut(Progress),
    warn: &mut dyn FnMut(String),
) -> Result<TrainSummary> {
    let (k, s) = (opts.atoms, opts.sparsity);
    if k == 0 || k > u16::MAX as usize + 1 {
        return Err(Error::Usage(format!(
            "--atoms {k}: must be between 1 and 65536 (codes store atoms as u16)"
        )));
    }
    if s == 0 || s > k {
        return Err(Error::Usage(format!(
            "--sparsity {s}: must be between 1 and --atoms ({k})"
        )));
    }
    if opts.batch_size == Some(0) {
        return Err(Error::Usage("--batch-size must be at least 1".into()));
    }
    if !(opts.forgetting >= 0.0 && opts.forgetting.is_finite()) {
        return Err(Error::Usage("--forgetting must be ≥ 0".into()));
    }
    let started = Instant::now();
    let set = SignalSet::open(&opts.inputs, &opts.column)?;
    let n = set.dim;
    if s > n {
        return Err(Error::Usage(format!(
            "--sparsity {s} exceeds the signal dimension {n}"
        )));
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, "cannot create", e))?;
    let _lock = crate::io::lock(&opts.out)?;
    // Temporaries of a killed run: nobody else can be writing them while we hold the lock.
    crate::atomic::remove_stale_temporaries(&[&opts.out, &checkpoint::dir(&opts.out)])?;
    // A finished model reads no training data again (unless its newest checkpoint turns out
    // corrupt and training resumes from an older one, checked below); anything else checks
    // its shards first.
    let complete = output::read_train_json(&opts.out).is_ok_and(|t| t.complete);
    if !complete {
        super::signals::verify_patch_folders(&opts.inputs)?;
    }
    let pool = super::pool(opts.threads)?;
    let threads = pool.current_num_threads();

    // Held-out rows: the smallest seeded hashes of (file, row), at most 5% of the data.
    let h = (opts.holdout as u64).min(set.total_rows / 20) as usize;
    let held = smallest_rows(&set, opts.seed ^ 0x68656c64, h, &[]);
    let train_rows = set.total_rows - held.len() as u64;
    if train_rows < k as u64 {
        return Err(Error::Usage(format!(
            "{} training rows (after {} held out) cannot initialise {k} atoms; lower --atoms",
            train_rows,
            held.len()
        )));
    }
    let reservoir = k.clamp(16, 512);
    let window = (200 * k / s).max(1) as u64;

    // Resume: the newest checkpoint that verifies.
    let existing = checkpoint::list(&opts.out)?;
    if !opts.resume && (!existing.is_empty() || opts.out.join("train.json").exists()) {
        return Err(Error::Usage(format!(
            "{} already holds a training run; pass --resume to continue it, or choose \
             another --out",
            opts.out.display()
        )));
    }
    // The newest checkpoint whose checksum holds; its state is decoded only once its
    // parameters are known to match (a different K would not even fit).
    let mut restored: Option<(Vec<u8>, Vec<u8>, u64, PathBuf)> = None;
    for (step, path) in &existing {
        match checkpoint::read(path).and_then(|p| {
            let pj = checkpoint::reader(path, &p).bytes()?.to_vec();
            Ok((pj, p))
        }) {
            Ok((pj, payload)) => {
                restored = Some((pj, payload, *step, path.clone()));
                break;
            }
            Err(e) => {
                // Set aside, so that pruning after the next checkpoint keeps the good one.
                let aside = path.with_extension("bin.corrupt");
                let _ = std::fs::rename(path, &aside);
                warn(format!(
                    "{e}; falling back to the previous checkpoint (moved to {})",
                    aside.display()
                ));
            }
        }
    }
    let fell_back = restored
        .as_ref()
        .is_some_and(|r| existing.first().is_some_and(|(newest, _)| *newest != r.2));
    if complete && fell_back {
        super::signals::verify_patch_folders(&opts.inputs)?;
    }
    if restored.is_none() && !existing.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no checkpoint is readable; remove the folder to start over",
            checkpoint::dir(&opts.out).display()
        )));
    }
    let batch_hint = match (&restored, opts.batch_size) {
        (_, Some(b)) => Some(b),
        (Some((pj, _, _, _)), None) => serde_json::from_slice::<Params>(pj)
            .ok()
            .map(|p| p.batch_size),
        _ => None,
    };
    let plan = plan_memory(
        k,
        n,
        s,
        threads,
        held.len() as u64,
        train_rows,
        reservoir,
        opts.algorithm,
        batch_hint,
        opts.memory_budget,
        opts.cache,
    )?;
    let params = Params {
        algorithm: opts.algorithm.name().into(),
        atoms: k,
        sparsity: s,
        column: opts.column.clone(),
        dim: n,
        grid: set.grid,
        epochs: opts.epochs,
        iterations: match opts.algorithm {
            Algorithm::Batch => Some(opts.iterations.unwrap_or(DEFAULT_ITERATIONS)),
            Algorithm::Online => opts.iterations,
        },
        batch_size: plan.batch,
        seed: opts.seed,
        holdout: held.len() as u64,
        forgetting: opts.forgetting,
        tolerance: opts.tolerance,
        reservoir,
        window,
        inputs: set
            .files
            .iter()
            .map(|f| InputId {
                name: f.name.clone(),
                path: f.path.display().to_string(),
                rows: f.rows,
                bytes: f.bytes,
                footer_hash: format!("{:016x}", f.footer_hash),
            })
            .collect(),
    };
    let params_json = serde_json::to_vec(&params)
        .map_err(|e| Error::Internal(format!("cannot encode parameters: {e}")))?;
    let resumed_from = restored.as_ref().map(|r| r.2);
    if let Some((pj, _, _, _)) = &restored {
        let old: Params = serde_json::from_slice(pj).map_err(|e| {
            Error::Usage(format!(
                "{}: checkpoint parameters unreadable: {e}",
                opts.out.display()
            ))
        })?;
        let diff = params.differences(&old);
        if !diff.is_empty() {
            return Err(Error::Usage(format!(
                "{} was trained with other parameters or inputs, so it cannot be resumed: {}",
                opts.out.display(),
                diff.join("; ")
            )));
        }
    }
    output::write_train_json(&opts.out, &params, false, None)?;

    // Rows needed up front: held-out rows and initial-atom candidates.
    // Streaming, both come from one selective read (each read may decode the whole file).
    let in_memory = plan.in_memory;
    let fresh = restored.is_none();
    let cand = if fresh {
        smallest_rows(&set, opts.seed ^ 0x696e6974, 2 * k, &held)
    } else {
        Vec::new()
    };
    let mut data = Vec::new();
    let mut cand_x = Vec::new();
    let held_x = if in_memory {
        let (d, h) = load_all(&set, &held, train_rows)?;
        data = d;
        h
    } else {
        let mut both = held.clone();
        both.extend_from_slice(&cand);
        let mut x = read_rows(&set, &both)?;
        cand_x = x.split_off(held.len() * n);
        x
    };
    let mut st = match restored {
        Some((_, payload, _, path)) => State::decode(&path, &payload, k, n)?.1,
        None => {
            let cx = if in_memory {
                let mut v = Vec::with_capacity(cand.len() * n);
                for &c in &cand {
                    let i = train_index(&set, &held, c);
                    v.extend_from_slice(&data[i * n..(i + 1) * n]);
                }
                v
            } else {
                std::mem::take(&mut cand_x)
            };
            let mut d = vec![0f64; k * n];
            let mut j = 0;
            for x in cx.chunks_exact(n) {
                if j < k && set_atom(&mut d, j, n, x) {
                    j += 1;
                }
            }
            if j < k {
                // Mostly zero signals (flat patches, duplicated points): take the first
                // non-zero training rows in order instead.
                j = 0;
                if in_memory {
                    for x in data.chunks_exact(n) {
                        if j < k && set_atom(&mut d, j, n, x) {
                            j += 1;
                        }
                    }
                } else {
                    let mut src = Source::Stream {
                        set: &set,
                        held: &held,
                        stream: None,
                        pending: None,
                    };
                    let (mut c, mut o, mut buf) = (Cursor::default(), 0u64, Vec::new());
                    while j < k && src.fill(n, &mut c, &mut o, 4096, &mut buf)? > 0 {
                        for x in buf.chunks_exact(n) {
                            if j < k && set_atom(&mut d, j, n, x) {
                                j += 1;
                            }
                        }
                    }
                }
            }
            if j < k {
                return Err(Error::Usage(format!(
                    "only {j} of the {train_rows} training signals are non-zero, too few to \
                     initialise {k} atoms; lower --atoms"
                )));
            }
            State {
                step: 0,
                epoch: 0,
                cursor: Cursor::default(),
                ordinal: 0,
                seen: 0,
                d,
                a: vec![0.0; k * k],
                b: vec![0.0; k * n],
                usage_window: vec![0; k],
                window_signals: 0,
                usage_epoch: vec![0; k],
                usage_last: vec![0; k],
                reservoir: Reservoir {
                    cap: reservoir,
                    items: Vec::new(),
                },
                rng: SplitMix(opts.seed),
                metrics: Vec::new(),
                done: false,
            }
        }
    };
    let seen_at_start = st.seen;
    let mut timings = output::read_timings(&opts.out, st.step);
    let metrics_log =
        std::sync::Mutex::new(output::MetricsLog::open(&opts.out, &st.metrics, &timings)?);
    let ctx = Ctx {
        opts,
        set: &set,
        held: &held,
        params: &params,
        params_json: &params_json,
        k,
        n,
        s,
        window,
        pool: &pool,
        metrics: &metrics_log,
    };
    let result = match opts.algorithm {
        Algorithm::Online => {
            let mut src = if in_memory {
                Source::Memory {
                    data: std::mem::take(&mut data),
                }
            } else {
                Source::Stream {
                    set: &set,
                    held: &held,
                    stream: None,
                    pending: None,
                }
            };
            run_online(
                &ctx,
                &mut st,
                &mut src,
                &held_x,
                train_rows,
                &mut timings,
                progress,
            )
        }
        Algorithm::Batch => run_batch(&ctx, &mut st, &data, &held_x, &mut timings, progress),
    };
    result?;
    let last = st.metrics.last().copied();
    output::write_model(&opts.out, &params, &st.d, &st.usage_last, k, n, set.grid)?;
    metrics_log
        .lock()
        .map_err(|_| Error::Internal("metrics log poisoned".into()))?
        .append(&st.metrics, &timings, true)?;
    let seconds = started.elapsed().as_secs_f64();
    let coded = st.seen - seen_at_start;
    let summary = TrainSummary {
        out: opts.out.clone(),
        atoms: k,
        dim: n,
        sparsity: s,
        steps: st.step,
        epochs: st.epoch,
        passes: st.seen as f64 / train_rows.max(1) as f64,
        signals_seen: st.seen,
        train_rows,
        holdout_rows: held.len() as u64,
        rmse: last.map_or(f64::NAN, |m| m.batch_rmse),
        heldout_rmse: st
            .metrics
            .iter()
            .rev()
            .find(|m| !m.heldout_rmse.is_nan())
            .map_or(f64::NAN, |m| m.heldout_rmse),
        resumed_from,
        already_complete: coded == 0 && resumed_from.is_some(),
        seconds,
        signals_per_sec: coded as f64 / seconds.max(1e-9),
        memory: plan.items.clone(),
        batch_size: plan.batch,
    };
    output::write_train_json(&opts.out, &params, true, Some(&summary))?;
    Ok(summary)
}

struct Ctx<'a> {
    opts: &'a TrainOptions,
    set: &'a SignalSet,
    held: &'a [(u32, u64)],
    params: &'a Params,
    params_json: &'a [u8],
    k: usize,
    n: usize,
    s: usize,
    window: u64,
    pool: &'a rayon::ThreadPool,
    metrics: &'a std::sync::Mutex<output::MetricsLog>,
}

impl Ctx<'_> {
    fn checkpoint(&self, st: &mut State, timings: &output::Timings) -> Result<()> {
        // The cursor is derived from the ordinal, so a checkpoint is the same whether the
        // rows were cached or streamed, and a resume may switch between the two.
        st.cursor = train_position(self.set, self.held, st.ordinal);
        checkpoint::write(&self.opts.out, st.step, &st.encode(self.params_json))?;
        self.metrics
            .lock()
            .map_err(|_| Error::Internal("metrics log poisoned".into()))?
            .append(&st.metrics, timings, false)?;
        // Test hook: die like `kill -9` right after a given step's checkpoint, so tests can
        // crash at a known point (see tests/train.rs).
        if let Some(n) = std::env::var("PATCHDICT_TEST_ABORT_AFTER_STEPS")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
        {
            if st.step >= n && !st.done {
                std::process::abort();
            }
        }
        Ok(())
    }
}

struct Cadence {
    last: Instant,
}

impl Cadence {
    /// Whether to checkpoint after `step`. `--checkpoint-every N` counts absolute steps
    /// (multiples of N), not steps since the last checkpoint, so that a resumed run writes
    /// its checkpoints at the same steps as an uninterrupted one (and keeps the same two).
    fn due(&mut self, ctx: &Ctx, step: u64) -> bool {
        let by_steps = ctx
            .opts
            .checkpoint_every
            .is_some_and(|e| e > 0 && step.is_multiple_of(e));
        let by_time = self.last.elapsed().as_secs_f64() >= ctx.opts.checkpoint_secs;
        if by_steps || by_time {
            self.last = Instant::now();
            true
        } else {
            false
        }
    }
}

fn run_online(
    ctx: &Ctx,
    st: &mut State,
    src: &mut Source,
    held_x: &[f32],
    train_rows: u64,
    timings: &mut output::Timings,
    progress: &mut dyn FnMut(Progress),
) -> Result<()> {
    let (k, n, s) = (ctx.k, ctx.n, ctx.s);
    let batch = ctx.params.batch_size;
    let mut dict = st.dictionary(n, k);
    let mut codes = Codes::default();
    let mut held_codes = Codes::default();
    let mut buf: Vec<f32> = Vec::with_capacity(batch * n);
    let mut p_buf: Vec<f64> = Vec::new();
    let mut cadence = Cadence {
        last: Instant::now(),
    };
    let step_cap = ctx.params.iterations.unwrap_or(u64::MAX);
    let w = convergence_window(k, batch, train_rows);
    while !st.done {
        let t0 = Instant::now();
        let got = src.fill(n, &mut st.cursor, &mut st.ordinal, batch, &mut buf)?;
        if got == 0 {
            // End of an epoch: held-out error, rewind.
            let e = heldout_rmse(ctx, &dict, held_x, &mut held_codes);
            if let Some(m) = st.metrics.last_mut() {
                if !e.is_nan() {
                    m.heldout_rmse = e;
                }
            }
            st.usage_last = std::mem::replace(&mut st.usage_epoch, vec![0; k]);
            st.epoch += 1;
            st.cursor = Cursor::default();
            st.ordinal = 0;
            src.rewind();
            if st.epoch >= ctx.params.epochs {
                st.done = true;
            }
            ctx.checkpoint(st, timings)?;
            continue;
        }
        let chunk = &buf[..got * n];
        ctx.pool
            .install(|| omp::encode(&dict, chunk, s, &mut codes));
        let batch_rmse = rmse(&codes, n);
        let beta = forgetting(st.seen, got as u64, ctx.params.forgetting);
        ctx.pool
            .install(|| accumulate(&mut st.a, &mut st.b, beta, &codes, chunk, k, n));
        for i in 0..got {
            for &j in codes.get(i).0 {
                st.usage_window[j as usize] += 1;
                st.usage_epoch[j as usize] += 1;
            }
        }
        st.reservoir.offer(chunk, n, &codes, st.seen);
        st.seen += got as u64;
        st.window_signals += got as u64;
        update_atoms(&mut st.d, &st.a, &st.b, k, n, &mut p_buf);
        dict = st.dictionary(n, k);
        let dead = st.window_signals >= ctx.window;
        let replaced = replace_atoms(st, &dict, k, n, dead);
        if dead {
            st.usage_window.iter_mut().for_each(|u| *u = 0);
            st.window_signals = 0;
            st.reservoir.items.clear();
        }
        if replaced > 0 {
            dict = st.dictionary(n, k);
        }
        st.step += 1;
        st.metrics.push(Metric {
            step: st.step,
            epoch: st.epoch,
            seen: st.seen,
            batch_rmse,
            heldout_rmse: f64::NAN,
            replaced,
            max_coherence: dict.max_coherence().0 as f64,
        });
        timings.insert(st.step, got as f64 / t0.elapsed().as_secs_f64().max(1e-9));
        progress(Progress {
            seen: st.ordinal,
            total: train_rows,
            rmse: batch_rmse,
            epoch: st.epoch,
        });
        let stop = st.step >= step_cap || converged(&st.metrics, w, ctx.params.tolerance);
        if stop || st.step.is_multiple_of(4 * w) {
            let e = heldout_rmse(ctx, &dict, held_x, &mut held_codes);
            if let Some(m) = st.metrics.last_mut() {
                m.heldout_rmse = e;
            }
        }
        if stop {
            // Usage over the epoch in progress (the whole of it when training stopped at
            // its end).
            st.usage_last = st.usage_epoch.clone();
            st.done = true;
            ctx.checkpoint(st, timings)?;
        } else if cadence.due(ctx, st.step) {
            ctx.checkpoint(st, timings)?;
        }
    }
    Ok(())
}

/// Steps per convergence window: 64·K signals (each atom used ~64·s times in it), at most
/// an epoch, at least one step. Convergence is judged after 8 windows at the earliest.
pub fn convergence_window(k: usize, batch: usize, train_rows: u64) -> u64 {
    let per_epoch = train_rows.div_ceil(batch as u64).max(1);
    ((64 * k as u64).div_ceil(batch as u64)).clamp(1, per_epoch)
}

/// True when the mean batch RMSE of the last window of `w` steps improved on the window
/// before by less than `tol` (relative). Checked only at window ends, so the decision is
/// a function of the metrics alone and repeats exactly on resume.
fn converged(metrics: &[Metric], w: u64, tol: f64) -> bool {
    let (w, step) = (w as usize, metrics.len());
    // At least 8 windows (and so at least one epoch, a window being at most one): batch
    // errors of spatially ordered patches vary from batch to batch, and two windows can
    // look flat long before the dictionary is.
    if tol <= 0.0 || step < 8 * w || step % w != 0 {
        return false;
    }
    let mean = |r: &[Metric]| r.iter().map(|m| m.batch_rmse).sum::<f64>() / r.len() as f64;
    let cur = mean(&metrics[step - w..]);
    let prev = mean(&metrics[step - 2 * w..step - w]);
    prev - cur < tol * prev
}

/// The leading left singular vector of E (n × m, column i at `e[i*n..]`), by power
/// iteration from `u` (the current atom), to a tolerance far below f32 resolution.
fn leading_singular(e: &[f64], n: usize, u: &mut [f64], v: &mut Vec<f64>) {
    let m = e.len() / n;
    v.resize(m, 0.0);
    let mut next = vec![0f64; n];
    for _ in 0..200 {
        for (i, vi) in v.iter_mut().enumerate() {
            *vi = e[i * n..(i + 1) * n]
                .iter()
                .zip(u.iter())
                .map(|(a, b)| a * b)
                .sum();
        }
        next.iter_mut().for_each(|x| *x = 0.0);
        for (i, &vi) in v.iter().enumerate() {
            for (x, &ev) in next.iter_mut().zip(&e[i * n..(i + 1) * n]) {
                *x += vi * ev;
            }
        }
        let norm = next.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm <= 1e-300 {
            return;
        }
        let mut change = 0.0;
        for (x, uv) in next.iter().zip(u.iter_mut()) {
            let nv = x / norm;
            change += (nv - *uv) * (nv - *uv);
            *uv = nv;
        }
        if change < 1e-24 {
            break;
        }
    }
}

fn run_batch(
    ctx: &Ctx,
    st: &mut State,
    data: &[f32],
    held_x: &[f32],
    timings: &mut output::Timings,
    progress: &mut dyn FnMut(Progress),
) -> Result<()> {
    let (k, n, s) = (ctx.k, ctx.n, ctx.s);
    let rows = data.len() / n;
    let iters = ctx.params.iterations.unwrap_or(DEFAULT_ITERATIONS);
    let mut codes = Codes::default();
    let mut held_codes = Codes::default();
    let mut cadence = Cadence {
        last: Instant::now(),
    };
    let mut e: Vec<f64> = Vec::new();
    let mut v: Vec<f64> = Vec::new();
    let mut u = vec![0f64; n];
    while !st.done && st.step < iters {
        let t0 = Instant::now();
        let dict = st.dictionary(n, k);
        ctx.pool.install(|| omp::encode(&dict, data, s, &mut codes));
        let err = rmse(&codes, n);
        // Atom → (signal, slot) index.
        let mut index: Vec<Vec<(u32, u16)>> = vec![Vec::new(); k];
        let mut usage = vec![0u64; k];
        for i in 0..rows {
            for (t, &j) in codes.get(i).0.iter().enumerate() {
                index[j as usize].push((i as u32, t as u16));
                usage[j as usize] += 1;
            }
        }
        // Worst-represented signals first, for dead-atom replacement (KSVD-Box).
        let mut worst: Vec<usize> = (0..rows).collect();
        worst.sort_by(|&a, &b| {
            codes.residual2[b]
                .total_cmp(&codes.residual2[a])
                .then(a.cmp(&b))
        });
        let mut worst = worst.into_iter();
        let mut replaced = 0u64;
        for (j, users) in index.iter().enumerate() {
            // Used by fewer than KSVD-Box's 4 signals: replaced by the worst-represented
            // signal, as its `cleardict` does.
            if users.len() < MIN_USERS {
                for w in worst.by_ref() {
                    if set_atom(&mut st.d, j, n, &data[w * n..(w + 1) * n]) {
                        replaced += 1;
                        // Its few users no longer use it: later atoms' residuals must not
                        // subtract the old coefficient times the new atom.
                        for &(i, slot) in users {
                            codes.values[i as usize * codes.s + slot as usize] = 0.0;
                        }
                        break;
                    }
                }
                continue;
            }
            // E_j: each user's residual without atom j's contribution (current atoms).
            e.clear();
            e.resize(users.len() * n, 0.0);
            for (c, &(i, slot)) in users.iter().enumerate() {
                let col = &mut e[c * n..(c + 1) * n];
                for (x, &f) in col
                    .iter_mut()
                    .zip(&data[i as usize * n..(i as usize + 1) * n])
                {
                    *x = f as f64;
                }
                let base = i as usize * codes.s;
                for t in 0..codes.nnz[i as usize] as usize {
                    if t == slot as usize {
                        continue;
                    }
                    let a = codes.atoms[base + t] as usize;
                    let val = codes.values[base + t] as f64;
                    for (x, &dv) in col.iter_mut().zip(&st.d[a * n..(a + 1) * n]) {
                        *x -= val * dv;
                    }
                }
            }
            u.copy_from_slice(&st.d[j * n..(j + 1) * n]);
            leading_singular(&e, n, &mut u, &mut v);
            st.d[j * n..(j + 1) * n].copy_from_slice(&u);
            // The refreshed coefficients: x_j = E_jᵀ d_j (= σ v).
            for (c, &(i, slot)) in users.iter().enumerate() {
                let x: f64 = e[c * n..(c + 1) * n]
                    .iter()
                    .zip(&u)
                    .map(|(a, b)| a * b)
                    .sum();
                codes.values[i as usize * codes.s + slot as usize] = x as f32;
            }
        }
        // Duplicates: the less used of a pair above the coherence bound.
        let dict = st.dictionary(n, k);
        let mut doomed = vec![false; k];
        for i in 0..k {
            for j in i + 1..k {
                if (dict.gram[i * k + j] as f64).abs() > MAX_COHERENCE && !doomed[i] && !doomed[j] {
                    doomed[if usage[j] <= usage[i] { j } else { i }] = true;
                }
            }
        }
        for (j, _) in doomed.iter().enumerate().filter(|(_, &d)| d) {
            for w in worst.by_ref() {
                if set_atom(&mut st.d, j, n, &data[w * n..(w + 1) * n]) {
                    replaced += 1;
                    break;
                }
            }
        }
        let dict = st.dictionary(n, k);
        st.seen += rows as u64;
        st.step += 1;
        st.epoch = st.step as u32;
        st.usage_last = usage;
        let held = heldout_rmse(ctx, &dict, held_x, &mut held_codes);
        st.metrics.push(Metric {
            step: st.step,
            epoch: st.epoch,
            seen: st.seen,
            batch_rmse: err,
            heldout_rmse: held,
            replaced,
            max_coherence: dict.max_coherence().0 as f64,
        });
        timings.insert(st.step, rows as f64 / t0.elapsed().as_secs_f64().max(1e-9));
        progress(Progress {
            seen: st.seen,
            total: rows as u64 * iters,
            rmse: err,
            epoch: st.epoch,
        });
        if st.step >= iters {
            st.done = true;
            ctx.checkpoint(st, timings)?;
        } else if cadence.due(ctx, st.step) {
            ctx.checkpoint(st, timings)?;
        }
    }
    if !st.done {
        st.done = true;
        ctx.checkpoint(st, timings)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forgetting_keeps_a_growing_memory() {
        // Weight of the first batch after t batches is (1/t)^ρ, and the effective memory
        // Σ weights grows like t/(ρ+1).
        let (m, rho) = (100u64, 4.0);
        let mut w = vec![];
        let mut seen = 0;
        for _ in 0..1000 {
            let beta = forgetting(seen, m, rho);
            w.iter_mut().for_each(|x: &mut f64| *x *= beta);
            w.push(1.0);
            seen += m;
        }
        let memory: f64 = w.iter().sum::<f64>() * m as f64;
        let expect = (seen as f64) / (rho + 1.0);
        assert!((memory / expect - 1.0).abs() < 0.01, "{memory} vs {expect}");
        assert!((w[0] - 1e-12).abs() < 1e-13, "{}", w[0]);
    }

    #[test]
    fn state_round_trips_bit_exactly() {
        let st = State {
            step: 7,
            epoch: 1,
            cursor: Cursor { file: 2, row: 99 },
            ordinal: 55,
            seen: 1234,
            d: vec![0.5, -0.25, 1e-300, 3.0],
            a: vec![1.0; 4],
            b: vec![2.0; 4],
            usage_window: vec![1, 2],
            window_signals: 3,
            usage_epoch: vec![4, 5],
            usage_last: vec![6, 7],
            reservoir: Reservoir {
                cap: 2,
                items: vec![(0.5, 3, vec![1.0, 2.0])],
            },
            rng: SplitMix(77),
            metrics: vec![Metric {
                step: 1,
                epoch: 0,
                seen: 10,
                batch_rmse: 0.1,
                heldout_rmse: f64::NAN,
                replaced: 0,
                max_coherence: 0.3,
            }],
            done: false,
        };
        let bytes = st.encode(b"{}");
        let (p, back) = State::decode(Path::new("x"), &bytes, 2, 2).expect("decode");
        assert_eq!(p, b"{}");
        assert_eq!(back.encode(b"{}"), bytes);
        assert!(back.metrics[0].heldout_rmse.is_nan());
        assert!(State::decode(Path::new("x"), &bytes[..bytes.len() - 3], 2, 2).is_err());
    }
}
