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
//! Everything that decides the result is in `State`, which a checkpoint stores bit for
//! bit, and every computation is identical for any thread count, so a resumed run ends
//! with the same bytes as an uninterrupted one.
//!
//! Where each step lives:
//! - this file: [`train`], the entry point: the checks that need the data, the stage
//!   protocol, held-out rows, resume or start, the learner, the model files.
//! - `params`: [`TrainParams`] → [`TrainParams::check`] → [`ValidTrainParams`], the
//!   learner ([`Algorithm`]) and the defaults, and building the recorded [`Params`] (the
//!   record types themselves are in `dict::record`, shared with `dict::output`).
//! - `resume`: which checkpoint to continue from, and the refusal of one trained with
//!   other parameters.
//! - `state`: the training state and its checkpoint encoding.
//! - `plan`: the [`MemoryPlan`] against `--memory-budget`.
//! - `source`: held-out and candidate rows, cached or streamed training rows.
//! - `ctx`: what both learners share: the run context, checkpoint cadence, RMSE.
//! - `online`: the online learner, the [`forgetting`] factor and the convergence rule
//!   ([`convergence_window`]).
//! - `sweep`: the online atom update (GEMM-blocked K-SVD rank-1 sweep).
//! - `atoms` and `reservoir`: initial atoms, and replacing dead and duplicate ones.
//! - `batch`: the exact K-SVD learner.

mod atoms;
mod batch;
mod ctx;
mod online;
mod params;
mod plan;
mod reservoir;
mod resume;
mod source;
mod state;
mod sweep;

pub use super::record::{InputId, Metric, Params, TrainSummary};
pub use atoms::MAX_COHERENCE;
pub use batch::MIN_USERS;
pub use online::{code_part, convergence_window, forgetting, CodedPart, StepCoder, SUB_BATCH};
pub use params::{
    Algorithm, TrainParams, ValidTrainParams, DEFAULT_BATCH, DEFAULT_BUDGET,
    DEFAULT_CHECKPOINT_SECS, DEFAULT_COLUMN, DEFAULT_EPOCHS, DEFAULT_FORGETTING, DEFAULT_HOLDOUT,
    DEFAULT_ITERATIONS, DEFAULT_TOLERANCE,
};
pub use plan::MemoryPlan;
pub use state::read_checkpoint_for_fuzzing;

use super::checkpoint;
use super::output;
use super::signals::{Cursor, SignalSet};
use super::surface::{Moments, SurfaceError, SurfaceNorm};
use crate::error::{Error, Result};
use crate::io::OutputFolder;
use crate::params::ParamError;
use crate::progress::{Observer, Phase};
use atoms::initial_atoms;
use batch::run_batch;
use ctx::Ctx;
use online::run_online;
use plan::plan_memory;
use source::{load_all, read_rows, smallest_rows, Source};
use state::State;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Trains a dictionary on the signals in `inputs` (Parquet files or folders) into the
/// model folder `out`. Without `resume` a folder that already holds a run is refused; with
/// it, training continues from the newest good checkpoint (or starts, if there is none).
/// Progress ([`Phase::Train`]) counts signals, with the epoch and the latest RMSE as the
/// status; warnings (a corrupt newest checkpoint, for one) go to `observer` too.
pub fn train(
    inputs: &[PathBuf],
    out: &Path,
    params: &ValidTrainParams,
    resume: bool,
    observer: &dyn Observer,
) -> Result<TrainSummary> {
    train_with(inputs, out, params, resume, observer, None)
}

/// [`train`], with the online learner's steps coded by `coder` when given (a distributed
/// runner: [`StepCoder`]); the model folder is the same bits. The batch learner
/// ([`Algorithm::Batch`]) always codes here.
pub fn train_with(
    inputs: &[PathBuf],
    out: &Path,
    params: &ValidTrainParams,
    resume: bool,
    observer: &dyn Observer,
    coder: Option<&dyn StepCoder>,
) -> Result<TrainSummary> {
    let (k, s) = (params.atoms, params.sparsity);
    let started = Instant::now();
    let set = SignalSet::open(inputs, &params.column)?;
    let n = set.dim;
    if s > n {
        return Err(ParamError::new(
            "sparsity",
            s,
            format!(
                "at most the signal dimension {n} of {}",
                set.files
                    .first()
                    .map_or_else(String::new, |f| f.path.display().to_string())
            ),
        )
        .into());
    }
    // The stage protocol (lock, a killed run's temporaries here and in checkpoints/):
    // `io::folder`. The parameters are compared with the resumed checkpoint's below.
    let _folder = OutputFolder::open(out, &[checkpoint::SUBFOLDER])?;
    // A finished model reads no training data again (unless its newest checkpoint turns out
    // corrupt and training resumes from an older one, checked below); anything else checks
    // its shards first.
    let complete = output::read_train_json(out).is_ok_and(|t| t.complete);
    if !complete {
        super::signals::verify_patch_folders(inputs)?;
    }
    let pool = super::pool(params.threads)?;
    let threads = pool.current_num_threads();

    // Held-out rows: the smallest seeded hashes of (file, row), at most 5% of the data.
    let h = (params.holdout as u64).min(set.total_rows / 20) as usize;
    let held = smallest_rows(&set, params.seed ^ 0x68656c64, h, &[]);
    let train_rows = set.total_rows - held.len() as u64;
    if train_rows < k as u64 {
        return Err(Error::Param(ParamError::new(
            "atoms",
            k,
            format!(
                "at most the {train_rows} training rows (after {} held out), which initialise the atoms",
                held.len()
            ),
        )));
    }
    let reservoir = k.clamp(16, 512);
    let window = (200 * k / s).max(1) as u64;

    // Resume: the newest checkpoint that verifies.
    let restored = resume::restore(inputs, out, resume, complete, observer)?;
    let batch_hint = match (&restored, params.batch_size) {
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
        params.algorithm,
        batch_hint,
        params.memory_budget.bytes(),
        params.cache,
    )?;
    let recorded = params.record(&set, plan.batch, held.len() as u64, reservoir, window);
    let params_json = serde_json::to_vec(&recorded)
        .map_err(|e| Error::Internal(format!("cannot encode parameters: {e}")))?;
    let resumed_from = restored.as_ref().map(|r| r.2);
    if let Some((pj, _, _, _)) = &restored {
        resume::check_params(out, &recorded, pj)?;
    }
    output::write_train_json(out, &recorded, false, None)?;

    // Rows needed up front: held-out rows and initial-atom candidates.
    // Streaming, both come from one selective read (each read may decode the whole file).
    let in_memory = plan.in_memory;
    let fresh = restored.is_none();
    let cand = if fresh {
        smallest_rows(&set, params.seed ^ 0x696e6974, 2 * k, &held)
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
        None => State::fresh(
            initial_atoms(&set, &held, &cand, &data, cand_x, in_memory, k, train_rows)?,
            k,
            n,
            reservoir,
            params.seed,
        ),
    };
    let seen_at_start = st.seen;
    let surface = set
        .grid
        .zip(set.width)
        .and_then(|(g, w)| SurfaceNorm::new(g, w));
    let mut timings = output::read_timings(out, st.step);
    let metrics_log = std::sync::Mutex::new(output::MetricsLog::open(out, &st.metrics, &timings)?);
    let ctx = Ctx {
        valid: params,
        out,
        set: &set,
        held: &held,
        params: &recorded,
        params_json: &params_json,
        k,
        n,
        s,
        window,
        pool: &pool,
        metrics: &metrics_log,
        surface: surface.as_ref(),
        observer,
        coder,
    };
    // The PCA baseline's second moments: from the rows in memory now, or in a pass of
    // their own after training when they are streamed.
    let baseline = surface.is_some() && n <= MAX_BASELINE_DIM;
    let mut moments = if baseline && in_memory {
        let mut m = Moments::new(n);
        pool.install(|| m.add(&data));
        Some(m)
    } else {
        None
    };
    let result = match params.algorithm {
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
            run_online(&ctx, &mut st, &mut src, &held_x, train_rows, &mut timings)
        }
        Algorithm::Batch => run_batch(&ctx, &mut st, &data, &held_x, &mut timings),
    };
    result?;
    observer.end(Phase::Train);
    let last = st.metrics.last().copied();
    output::write_model(
        out,
        &recorded,
        &st.d,
        &st.usage_last,
        k,
        n,
        (set.grid, set.width),
    )?;
    metrics_log
        .lock()
        .map_err(|_| Error::Internal("metrics log poisoned".into()))?
        .append(&st.metrics, &timings, true)?;
    if baseline && !in_memory && !held_x.is_empty() {
        moments = Some(stream_moments(&set, &held, n, plan.batch, &pool)?);
    }
    let pca_surface_error = pca_surface_error(surface.as_ref(), &held_x, moments.as_ref(), s);
    // The last held-out evaluation coded the held-out rows with the final dictionary
    // (training evaluates when it stops), so its errors are the summary's.
    let held_last = st.metrics.iter().rev().find(|m| !m.heldout_rmse.is_nan());
    let seconds = started.elapsed().as_secs_f64();
    let coded = st.seen - seen_at_start;
    let summary = TrainSummary {
        out: out.to_path_buf(),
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
        heldout_rmse: held_last.map_or(f64::NAN, |m| m.heldout_rmse),
        heldout_surface_error: held_last.map_or(f64::NAN, |m| m.heldout_surface_error),
        pca_surface_error,
        resumed_from,
        already_complete: coded == 0 && resumed_from.is_some(),
        seconds,
        signals_per_sec: coded as f64 / seconds.max(1e-9),
        memory: plan.items.clone(),
        batch_size: plan.batch,
    };
    output::write_train_json(out, &recorded, true, Some(&summary))?;
    Ok(summary)
}

/// The most signal length for which `train` computes the PCA baseline (its n×n second
/// moments, 8 MiB at n = 1024, sit outside the memory plan).
pub const MAX_BASELINE_DIM: usize = 1024;

/// The second moments of every training row, read in a pass of `batch` rows at a time
/// (the memory plan's batch, so the pass fits the budget training had).
fn stream_moments(
    set: &SignalSet,
    held: &[(u32, u64)],
    n: usize,
    batch: usize,
    pool: &rayon::ThreadPool,
) -> Result<Moments> {
    let mut m = Moments::new(n);
    let mut src = Source::Stream {
        set,
        held,
        stream: None,
        pending: None,
    };
    let (mut cursor, mut ordinal) = (Cursor::default(), 0u64);
    let mut buf = Vec::with_capacity(batch.max(1) * n);
    while src.fill(n, &mut cursor, &mut ordinal, batch.max(1), &mut buf)? > 0 {
        pool.install(|| m.add(&buf));
    }
    Ok(m)
}

/// The held-out rows' relative surface error `‖Φ(x − x̂)‖/‖Φx‖` for PCA with s components
/// (NaN where the inputs do not say their basis, where there are no held-out rows, or
/// where the signals are longer than [`MAX_BASELINE_DIM`]).
fn pca_surface_error(
    norm: Option<&SurfaceNorm>,
    held_x: &[f32],
    moments: Option<&Moments>,
    s: usize,
) -> f64 {
    match (norm, moments) {
        (Some(norm), Some(m)) if !held_x.is_empty() => {
            let mut e = SurfaceError::default();
            norm.add(held_x, &m.pca(s).reconstruct(held_x), &mut e);
            e.relative()
        }
        _ => f64::NAN,
    }
}
