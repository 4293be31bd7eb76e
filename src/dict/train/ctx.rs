//! What both learners share: the run context ([`Ctx`]) with its checkpoint writer, the
//! checkpoint cadence ([`Cadence`]), and the RMSE of a coded set.

use super::params::ValidTrainParams;
use super::source::train_position;
use super::state::State;
use crate::dict::checkpoint;
use crate::dict::omp::{self, Codes, Dictionary};
use crate::dict::output;
use crate::dict::record::Params;
use crate::dict::signals::SignalSet;
use crate::dict::surface::{SurfaceError, SurfaceNorm};
use crate::error::{Error, Result};
use crate::progress::{Observer, Phase};
use std::path::Path;
use std::time::Instant;

/// The RMSE of coded signals of dimension `n` (NaN for none).
pub(super) fn rmse(codes: &Codes, n: usize) -> f64 {
    if codes.is_empty() {
        return f64::NAN;
    }
    (codes.residual2.iter().sum::<f64>() / (codes.len() * n) as f64).sqrt()
}

/// The RMSE of the held-out rows `held` coded with `dict`, and their relative surface
/// error (both NaN without rows; the second also without a basis to render).
pub(super) fn heldout(ctx: &Ctx, dict: &Dictionary, held: &[f32], codes: &mut Codes) -> (f64, f64) {
    if held.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    ctx.pool.install(|| omp::encode(dict, held, ctx.s, codes));
    let surface = ctx.surface.map_or(f64::NAN, |norm| {
        let mut e = SurfaceError::default();
        ctx.pool
            .install(|| norm.add_codes(&dict.atoms, held, codes, &mut e));
        e.relative()
    });
    (rmse(codes, dict.n), surface)
}

/// What a learner needs besides the state: the checked and the recorded parameters, the
/// model folder, inputs, sizes, threads, the metrics log and whom to report progress to.
pub(super) struct Ctx<'a> {
    pub(super) valid: &'a ValidTrainParams,
    pub(super) out: &'a Path,
    pub(super) set: &'a SignalSet,
    pub(super) held: &'a [(u32, u64)],
    pub(super) params: &'a Params,
    pub(super) params_json: &'a [u8],
    pub(super) k: usize,
    pub(super) n: usize,
    pub(super) s: usize,
    pub(super) window: u64,
    pub(super) pool: &'a rayon::ThreadPool,
    pub(super) metrics: &'a std::sync::Mutex<output::MetricsLog>,
    /// The norm that judges codes as surfaces, when the inputs say their basis.
    pub(super) surface: Option<&'a SurfaceNorm>,
    pub(super) observer: &'a dyn Observer,
    /// Where the online learner's steps are coded when not here (a distributed runner).
    pub(super) coder: Option<&'a dyn super::online::StepCoder>,
}

impl Ctx<'_> {
    /// Writes `st` as a checkpoint and appends its settled metrics to `metrics.csv`.
    pub(super) fn checkpoint(&self, st: &mut State, timings: &output::Timings) -> Result<()> {
        // The cursor is derived from the ordinal, so a checkpoint is the same whether the
        // rows were cached or streamed, and a resume may switch between the two.
        st.cursor = train_position(self.set, self.held, st.ordinal);
        checkpoint::write(self.out, st.step, &st.encode(self.params_json))?;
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

    /// Reports a step: `done` of the `total` signals the learner announced with
    /// [`Observer::begin`] ([`Phase::Train`]), and the epoch (or iteration, 0-based) and
    /// the latest RMSE as the status line.
    pub(super) fn progress(&self, done: u64, total: u64, epoch: u32, rmse: f64) {
        self.observer.position(Phase::Train, done.min(total));
        self.observer
            .status(Phase::Train, &format!("epoch {} rmse {rmse:.5}", epoch + 1));
    }
}

/// When to checkpoint: every `--checkpoint-every` steps or `--checkpoint-secs` seconds.
pub(super) struct Cadence {
    pub(super) last: Instant,
}

impl Cadence {
    /// Whether to checkpoint after `step`. `--checkpoint-every N` counts absolute steps
    /// (multiples of N), not steps since the last checkpoint, so that a resumed run writes
    /// its checkpoints at the same steps as an uninterrupted one (and keeps the same two).
    pub(super) fn due(&mut self, ctx: &Ctx, step: u64) -> bool {
        let by_steps = ctx
            .valid
            .checkpoint_every
            .is_some_and(|e| e > 0 && step.is_multiple_of(e));
        let by_time = self.last.elapsed().as_secs_f64() >= ctx.valid.checkpoint_secs;
        if by_steps || by_time {
            self.last = Instant::now();
            true
        } else {
            false
        }
    }
}
