//! `patchdict train` and `patchdict encode`: the command-line face of [`patchdict::dict`].

use super::bars::Bars;
use super::print_json;
use clap::Args;
use patchdict::dict::encode::{encode, EncodeParams};
use patchdict::dict::train::{train, TrainParams};
use patchdict::error::Result;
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
    #[command(flatten)]
    params: TrainParams,
    /// Continue from the newest good checkpoint in --out (starts afresh if there is none).
    #[arg(long)]
    resume: bool,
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
    #[command(flatten)]
    params: EncodeParams,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run_train(a: TrainArgs, quiet: bool) -> Result<()> {
    // Checked before any input is read, as `patchdict run` checks it.
    let params = a.params.check()?;
    let bars = Bars::new(quiet);
    let s = train(&a.inputs, &a.out, &params, a.resume, &bars)?;
    bars.clear();
    if a.json {
        print_json(&s)?;
    } else if !quiet {
        if s.already_complete {
            eprintln!("{} is already complete; nothing to do", s.out.display());
        }
        eprintln!(
            "{} atoms of dimension {} (s = {}) in {}: {} steps, {:.2} passes, {} signals coded, \
             RMSE {:.5} (held-out {:.5}), held-out surface error {:.3} (PCA-{} {:.3}, plane 1), \
             {:.1} s, {:.0} signals/s",
            s.atoms,
            s.dim,
            s.sparsity,
            s.out.display(),
            s.steps,
            s.passes,
            s.signals_seen,
            s.rmse,
            s.heldout_rmse,
            s.heldout_surface_error,
            s.sparsity,
            s.pca_surface_error,
            s.seconds,
            s.signals_per_sec
        );
    }
    Ok(())
}

pub(crate) fn run_encode(a: EncodeArgs, quiet: bool) -> Result<()> {
    let params = a.params.check()?;
    let bars = Bars::new(quiet);
    let s = encode(&a.inputs, &a.model, &a.out, &params, &bars)?;
    bars.clear();
    if a.json {
        print_json(&s)?;
    } else if !quiet {
        eprintln!(
            "{} rows coded (s = {}) into {} shard(s) in {}: RMSE {:.5}, surface error {:.3} \
             (plane 1), {:.1} s, {:.0} rows/s ({:.0}/s coding alone)",
            s.rows,
            s.sparsity,
            s.shards.len(),
            a.out.display(),
            s.rmse,
            s.surface_error,
            s.seconds,
            s.signals_per_sec,
            s.coding_signals_per_sec
        );
    }
    Ok(())
}
