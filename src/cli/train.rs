//! `patchdict train` and `patchdict encode`: the command-line face of [`patchdict::dict`].

use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use patchdict::dict::encode::{encode, EncodeOptions};
use patchdict::dict::train::{
    train, Algorithm, TrainOptions, DEFAULT_EPOCHS, DEFAULT_FORGETTING, DEFAULT_TOLERANCE,
};
use patchdict::error::{Error, Result};
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub(crate) struct TrainArgs {
    /// Parquet files or folders of signals (e.g. the output of `patchdict patches`).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// The model folder: dictionary.parquet, dictionary.npy, metrics.csv, train.json,
    /// checkpoints/.
    #[arg(long, short)]
    out: PathBuf,
    /// K: the number of atoms.
    #[arg(long)]
    atoms: usize,
    /// s (L): the most atoms per signal's code.
    #[arg(long)]
    sparsity: usize,
    /// The signal column: a fixed-size list or list of float32/float64.
    #[arg(long, default_value = "coeffs")]
    column: String,
    /// online: streaming mini-batch K-SVD, any data size. batch: exact K-SVD, data must
    /// fit --memory-budget.
    #[arg(long, default_value = "online", value_parser = ["online", "batch"])]
    algorithm: String,
    /// Online: the most passes over the data. Training stops earlier on convergence (see
    /// --tolerance).
    #[arg(long, default_value_t = DEFAULT_EPOCHS, value_parser = clap::value_parser!(u32).range(1..))]
    epochs: u32,
    /// Batch: K-SVD iterations (default 30). Online: a cap on mini-batch steps.
    #[arg(long)]
    iterations: Option<u64>,
    /// Signals per mini-batch. Default: 1024, or less if the budget needs it.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Memory the trainer may hold, e.g. 128MiB; refused up front if it cannot fit.
    #[arg(long, default_value = "512MiB")]
    memory_budget: patchdict::params::ByteSize,
    /// Checkpoint every N mini-batches (or iterations).
    #[arg(long, conflicts_with = "checkpoint_secs")]
    checkpoint_every: Option<u64>,
    /// Checkpoint every S seconds (default 60).
    #[arg(long)]
    checkpoint_secs: Option<f64>,
    /// Continue from the newest good checkpoint in --out (starts afresh if there is none).
    #[arg(long)]
    resume: bool,
    /// Seeds the held-out rows, the initial atoms and every other choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Rows held out for the held-out RMSE (at most 5% of the rows).
    #[arg(long, default_value_t = 10_000)]
    holdout: usize,
    /// ρ of the forgetting schedule: a signal seen at count s weighs (s/t)^ρ at count t.
    #[arg(long, default_value_t = DEFAULT_FORGETTING)]
    forgetting: f64,
    /// Online: converged when the mean batch RMSE (each batch coded before the update
    /// that uses it) of a window of 64·K signals improves on the window before by less
    /// than this fraction. 0: run all --epochs.
    #[arg(long, default_value_t = DEFAULT_TOLERANCE)]
    tolerance: f64,
    /// Threads. Default: all cores. The result is the same for every value.
    #[arg(long)]
    threads: Option<usize>,
    /// Stream every epoch from Parquet even when the rows would fit in memory (same
    /// result; for tests and for sharing the machine).
    #[arg(long, hide = true)]
    no_cache: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct EncodeArgs {
    /// Parquet files or folders of signals.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// A model folder written by `patchdict train`.
    #[arg(long)]
    model: PathBuf,
    /// The output folder: part-NNNNN.parquet and _manifest.json.
    #[arg(long, short)]
    out: PathBuf,
    /// The most atoms per code. Default: the training sparsity.
    #[arg(long)]
    sparsity: Option<usize>,
    /// The signal column. Default: the training column.
    #[arg(long)]
    column: Option<String>,
    /// Rows per output shard.
    #[arg(long, default_value_t = 4_000_000)]
    shard_rows: u64,
    /// Threads. Default: all cores. The output is the same for every value.
    #[arg(long)]
    threads: Option<usize>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

fn bar(quiet: bool, unit: &'static str) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(&format!(
        "{{msg}} [{{bar:30}}] {{human_pos}}/{{human_len}} {unit}, {{per_sec}}, ETA {{eta}}"
    )) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

fn print_json<T: serde::Serialize>(v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v)
        .map_err(|e| Error::Internal(format!("cannot encode the summary: {e}")))?;
    println!("{text}");
    Ok(())
}

pub(crate) fn run_train(a: TrainArgs, quiet: bool) -> Result<()> {
    // Checked before any input is read, as `patchdict run` checks it.
    patchdict::params::within("atoms", a.atoms, 1, patchdict::dict::omp::MAX_ATOMS)?;
    let mut o = TrainOptions::new(a.inputs, a.out, a.atoms, a.sparsity);
    o.column = a.column;
    o.algorithm = if a.algorithm == "batch" {
        Algorithm::Batch
    } else {
        Algorithm::Online
    };
    o.epochs = a.epochs;
    o.iterations = a.iterations;
    o.batch_size = a.batch_size;
    o.memory_budget = a.memory_budget.bytes();
    o.checkpoint_every = a.checkpoint_every;
    if let Some(s) = a.checkpoint_secs {
        if !(s >= 0.0 && s.is_finite()) {
            return Err(Error::Usage(format!("--checkpoint-secs {s}: must be ≥ 0")));
        }
        o.checkpoint_secs = s;
    }
    if a.checkpoint_every == Some(0) {
        return Err(Error::Usage("--checkpoint-every must be at least 1".into()));
    }
    if a.checkpoint_every.is_some() {
        o.checkpoint_secs = f64::INFINITY;
    }
    o.resume = a.resume;
    o.seed = a.seed;
    o.holdout = a.holdout;
    o.forgetting = a.forgetting;
    o.tolerance = a.tolerance;
    o.threads = a.threads.unwrap_or(0);
    o.cache = !a.no_cache;
    let pb = bar(quiet, "signals");
    let s = train(
        &o,
        &mut |p| {
            if pb.length() != Some(p.total) {
                pb.set_length(p.total);
                pb.reset_eta();
            }
            pb.set_position(p.seen.min(p.total));
            pb.set_message(format!("epoch {} rmse {:.5}", p.epoch + 1, p.rmse));
        },
        &mut |w| pb.suspend(|| eprintln!("warning: {w}")),
    )?;
    pb.finish_and_clear();
    if a.json {
        print_json(&s)?;
    } else if !quiet {
        if s.already_complete {
            eprintln!("{} is already complete; nothing to do", s.out.display());
        }
        eprintln!(
            "{} atoms of dimension {} (s = {}) in {}: {} steps, {:.2} passes, {} signals coded, \
             RMSE {:.5} (held-out {:.5}), {:.1} s, {:.0} signals/s",
            s.atoms,
            s.dim,
            s.sparsity,
            s.out.display(),
            s.steps,
            s.passes,
            s.signals_seen,
            s.rmse,
            s.heldout_rmse,
            s.seconds,
            s.signals_per_sec
        );
    }
    Ok(())
}

pub(crate) fn run_encode(a: EncodeArgs, quiet: bool) -> Result<()> {
    let o = EncodeOptions {
        inputs: a.inputs,
        model: a.model,
        out: a.out,
        sparsity: a.sparsity,
        column: a.column,
        shard_rows: a.shard_rows,
        threads: a.threads.unwrap_or(0),
    };
    let pb = bar(quiet, "rows");
    pb.set_message("encoding");
    let s = encode(&o, &mut |done, total| {
        pb.set_length(total);
        pb.set_position(done);
    })?;
    pb.finish_and_clear();
    if a.json {
        print_json(&s)?;
    } else if !quiet {
        eprintln!(
            "{} rows coded (s = {}) into {} shard(s) in {}: RMSE {:.5}, {:.1} s, {:.0} rows/s \
             ({:.0}/s coding alone)",
            s.rows,
            s.sparsity,
            s.shards.len(),
            o.out.display(),
            s.rmse,
            s.seconds,
            s.signals_per_sec,
            s.coding_signals_per_sec
        );
    }
    Ok(())
}
