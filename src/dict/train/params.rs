//! The training parameters (paper §II.B), declared once: the command line, the `[[run]]`
//! tables of `patchdict run` and the library all use [`TrainParams`], and
//! [`TrainParams::check`] turns it into the [`ValidTrainParams`] that [`super::train`] runs
//! on. What a model records ([`Params`], in `train.json`, checkpoints and
//! `dictionary.parquet`) is built from the checked parameters and the inputs
//! ([`ValidTrainParams::record`]); resources (budget, threads, cache) and the checkpoint
//! cadence are not recorded, since they never change the result.

use crate::dict::omp::MAX_ATOMS;
use crate::dict::record::{InputId, Params};
use crate::dict::signals::SignalSet;
use crate::params::{at_least, non_negative, threads_or_all, within, ByteSize, ParamError};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The default signal column (what `patchdict patches` writes).
pub const DEFAULT_COLUMN: &str = "coeffs";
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
/// The default memory budget of the trainer.
pub const DEFAULT_BUDGET: ByteSize = ByteSize::mib(512);
/// The default checkpoint interval in seconds (when no step interval is given).
pub const DEFAULT_CHECKPOINT_SECS: f64 = 60.0;
/// The default most held-out rows (at most 5% of the rows are held out).
pub const DEFAULT_HOLDOUT: usize = 10_000;

/// Which learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Algorithm {
    /// Streaming mini-batch K-SVD.
    #[default]
    Online,
    /// Exact (batch) K-SVD.
    Batch,
}

impl FromStr for Algorithm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "online" => Ok(Algorithm::Online),
            "batch" => Ok(Algorithm::Batch),
            _ => Err(format!("{s:?}: expected online or batch")),
        }
    }
}

impl fmt::Display for Algorithm {
    /// The name a config, the command line and `train.json` use.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Algorithm::Online => "online",
            Algorithm::Batch => "batch",
        })
    }
}

impl From<Algorithm> for String {
    fn from(a: Algorithm) -> String {
        a.to_string()
    }
}

impl TryFrom<String> for Algorithm {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

/// What `patchdict train` is asked to do: every parameter of the learner, the checkpoint
/// cadence and the resources it may use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default)]
pub struct TrainParams {
    /// K: the number of atoms.
    #[arg(long)]
    pub atoms: usize,
    /// s (L): the most atoms per signal's code.
    #[arg(long)]
    pub sparsity: usize,
    /// The signal column: a fixed-size list or list of float32/float64.
    #[arg(long, default_value = DEFAULT_COLUMN)]
    pub column: String,
    /// online: streaming mini-batch K-SVD, any data size. batch: exact K-SVD, data must
    /// fit --memory-budget.
    #[arg(long, default_value_t = Algorithm::Online)]
    pub algorithm: Algorithm,
    /// Online: the most passes over the data. Training stops earlier on convergence (see
    /// --tolerance).
    #[arg(long, default_value_t = DEFAULT_EPOCHS)]
    pub epochs: u32,
    /// Batch: K-SVD iterations (default 30). Online: a cap on mini-batch steps.
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Signals per mini-batch. Default: 1024, or less if the budget needs it.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Memory the trainer may hold, e.g. 128MiB; refused up front if it cannot fit.
    #[arg(long, default_value_t = DEFAULT_BUDGET)]
    pub memory_budget: ByteSize,
    /// Checkpoint every N mini-batches (or iterations).
    #[arg(long, conflicts_with = "checkpoint_secs")]
    pub checkpoint_every: Option<u64>,
    /// Checkpoint every S seconds (default 60).
    #[arg(long)]
    pub checkpoint_secs: Option<f64>,
    /// Seeds the held-out rows, the initial atoms and every other choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rows held out for the held-out RMSE (at most 5% of the rows).
    #[arg(long, default_value_t = DEFAULT_HOLDOUT)]
    pub holdout: usize,
    /// ρ of the forgetting schedule: a signal seen at count s weighs (s/t)^ρ at count t.
    #[arg(long, default_value_t = DEFAULT_FORGETTING)]
    pub forgetting: f64,
    /// Online: converged when the mean batch RMSE (each batch coded before the update
    /// that uses it) of a window of 64·K signals improves on the window before by less
    /// than this fraction. 0: run all --epochs.
    #[arg(long, default_value_t = DEFAULT_TOLERANCE)]
    pub tolerance: f64,
    /// Threads. Default: all cores. The result is the same for every value.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Hold the training rows in memory when they fit the budget (the result is the same
    /// either way; `--no-cache` streams every epoch from Parquet, for tests and for
    /// sharing the machine).
    #[arg(long = "no-cache", action = clap::ArgAction::SetFalse, hide = true)]
    pub cache: bool,
}

impl Default for TrainParams {
    /// The defaults, with no K or s (they have none: [`TrainParams::check`] asks for them).
    fn default() -> Self {
        TrainParams {
            atoms: 0,
            sparsity: 0,
            column: DEFAULT_COLUMN.into(),
            algorithm: Algorithm::Online,
            epochs: DEFAULT_EPOCHS,
            iterations: None,
            batch_size: None,
            memory_budget: DEFAULT_BUDGET,
            checkpoint_every: None,
            checkpoint_secs: None,
            seed: 0,
            holdout: DEFAULT_HOLDOUT,
            forgetting: DEFAULT_FORGETTING,
            tolerance: DEFAULT_TOLERANCE,
            threads: None,
            cache: true,
        }
    }
}

/// Checked training parameters, with the defaults that depend on others resolved: what
/// [`super::train`] runs on.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidTrainParams {
    /// K, 1..=[`MAX_ATOMS`].
    pub atoms: usize,
    /// s, 1..=K (and at most the signal dimension, which `train` checks once it has the
    /// inputs).
    pub sparsity: usize,
    /// The signal column.
    pub column: String,
    /// The learner.
    pub algorithm: Algorithm,
    /// Online: the most passes over the data, ≥ 1.
    pub epochs: u32,
    /// Batch: K-SVD iterations ([`DEFAULT_ITERATIONS`] unless given). Online: a cap on
    /// mini-batch steps, if any.
    pub iterations: Option<u64>,
    /// Signals per mini-batch; `None` chooses from the budget.
    pub batch_size: Option<usize>,
    /// Bytes the trainer may hold.
    pub memory_budget: ByteSize,
    /// Checkpoint at every step that is a multiple of this.
    pub checkpoint_every: Option<u64>,
    /// Checkpoint when this many seconds have passed since the last one (infinite when
    /// `checkpoint_every` is given).
    pub checkpoint_secs: f64,
    /// Seeds the held-out choice, the initial atoms and the generator.
    pub seed: u64,
    /// The most held-out rows.
    pub holdout: usize,
    /// ρ of the forgetting schedule (see [`super::forgetting`]), ≥ 0.
    pub forgetting: f64,
    /// Online: the convergence tolerance (see [`super::convergence_window`]), ≥ 0; 0 runs
    /// every epoch.
    pub tolerance: f64,
    /// Worker threads, ≥ 1.
    pub threads: usize,
    /// Hold the training rows in memory when they fit the budget.
    pub cache: bool,
}

/// Checks that `value` is a finite number of at least zero.
impl TrainParams {
    /// Validates every parameter that can be judged without the data, and resolves the
    /// defaults that depend on others (batch iterations, the checkpoint interval).
    pub fn check(&self) -> Result<ValidTrainParams, ParamError> {
        let atoms = within("atoms", self.atoms, 1, MAX_ATOMS)?;
        let sparsity = within("sparsity", self.sparsity, 1, atoms)?;
        let epochs = at_least("epochs", self.epochs, 1)?;
        if let Some(i) = self.iterations {
            at_least("iterations", i, 1)?;
        }
        if let Some(b) = self.batch_size {
            at_least("batch_size", b, 1)?;
        }
        if let Some(e) = self.checkpoint_every {
            at_least("checkpoint_every", e, 1)?;
        }
        let secs = match self.checkpoint_secs {
            Some(s) => non_negative("checkpoint_secs", s)?,
            None => DEFAULT_CHECKPOINT_SECS,
        };
        Ok(ValidTrainParams {
            atoms,
            sparsity,
            column: self.column.clone(),
            algorithm: self.algorithm,
            epochs,
            iterations: match self.algorithm {
                Algorithm::Batch => Some(self.iterations.unwrap_or(DEFAULT_ITERATIONS)),
                Algorithm::Online => self.iterations,
            },
            batch_size: self.batch_size,
            memory_budget: self.memory_budget,
            checkpoint_every: self.checkpoint_every,
            // A step interval replaces the time-based one (the command line refuses both).
            checkpoint_secs: if self.checkpoint_every.is_some() {
                f64::INFINITY
            } else {
                secs
            },
            seed: self.seed,
            holdout: self.holdout,
            forgetting: non_negative("forgetting", self.forgetting)?,
            tolerance: non_negative("tolerance", self.tolerance)?,
            threads: threads_or_all(self.threads),
            cache: self.cache,
        })
    }
}

impl ValidTrainParams {
    /// What a run with these parameters on `set` records: with mini-batch size `batch`,
    /// `holdout` rows held out and the given reservoir capacity and dead-atom window.
    pub(super) fn record(
        &self,
        set: &SignalSet,
        batch: usize,
        holdout: u64,
        reservoir: usize,
        window: u64,
    ) -> Params {
        Params {
            algorithm: self.algorithm.to_string(),
            atoms: self.atoms,
            sparsity: self.sparsity,
            column: self.column.clone(),
            dim: set.dim,
            grid: set.grid,
            epochs: self.epochs,
            iterations: self.iterations,
            batch_size: batch,
            seed: self.seed,
            holdout,
            forgetting: self.forgetting,
            tolerance: self.tolerance,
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
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k_s(atoms: usize, sparsity: usize) -> TrainParams {
        TrainParams {
            atoms,
            sparsity,
            ..Default::default()
        }
    }

    #[test]
    fn defaults_check_and_resolve() {
        let v = k_s(64, 4).check().unwrap();
        assert_eq!((v.atoms, v.sparsity), (64, 4));
        assert_eq!(v.column, DEFAULT_COLUMN);
        assert_eq!(v.algorithm, Algorithm::Online);
        assert_eq!(v.iterations, None);
        assert_eq!(v.checkpoint_secs, DEFAULT_CHECKPOINT_SECS);
        assert_eq!(v.memory_budget, DEFAULT_BUDGET);
        assert!(v.threads >= 1 && v.cache);
        let b = TrainParams {
            algorithm: Algorithm::Batch,
            ..k_s(64, 4)
        };
        assert_eq!(b.check().unwrap().iterations, Some(DEFAULT_ITERATIONS));
        let every = TrainParams {
            checkpoint_every: Some(5),
            ..k_s(64, 4)
        };
        assert_eq!(every.check().unwrap().checkpoint_secs, f64::INFINITY);
        let one = TrainParams {
            threads: Some(1),
            checkpoint_secs: Some(0.0),
            tolerance: 0.0,
            forgetting: 0.0,
            ..k_s(1, 1)
        };
        let v = one.check().unwrap();
        assert_eq!((v.threads, v.checkpoint_secs), (1, 0.0));
    }

    #[test]
    fn every_refusal_names_its_key() {
        let cases: Vec<(TrainParams, &str)> = vec![
            (k_s(0, 1), "atoms"),
            (k_s(MAX_ATOMS + 1, 1), "atoms"),
            (k_s(8, 0), "sparsity"),
            (k_s(8, 9), "sparsity"),
            (
                TrainParams {
                    epochs: 0,
                    ..k_s(8, 2)
                },
                "epochs",
            ),
            (
                TrainParams {
                    iterations: Some(0),
                    ..k_s(8, 2)
                },
                "iterations",
            ),
            (
                TrainParams {
                    batch_size: Some(0),
                    ..k_s(8, 2)
                },
                "batch_size",
            ),
            (
                TrainParams {
                    checkpoint_every: Some(0),
                    ..k_s(8, 2)
                },
                "checkpoint_every",
            ),
            (
                TrainParams {
                    checkpoint_secs: Some(-1.0),
                    ..k_s(8, 2)
                },
                "checkpoint_secs",
            ),
            (
                TrainParams {
                    checkpoint_secs: Some(f64::NAN),
                    ..k_s(8, 2)
                },
                "checkpoint_secs",
            ),
            (
                TrainParams {
                    forgetting: -0.5,
                    ..k_s(8, 2)
                },
                "forgetting",
            ),
            (
                TrainParams {
                    forgetting: f64::INFINITY,
                    ..k_s(8, 2)
                },
                "forgetting",
            ),
            (
                TrainParams {
                    tolerance: -1e-3,
                    ..k_s(8, 2)
                },
                "tolerance",
            ),
        ];
        for (p, key) in cases {
            let e = p.check().unwrap_err();
            assert_eq!(e.key, key, "{p:?}: {e}");
        }
        let e = k_s(8, 9).check().unwrap_err();
        assert_eq!(e.for_cli(), "--sparsity 9: expected an integer from 1 to 8");
        let e = k_s(70_000, 2).check().unwrap_err();
        assert_eq!(
            e.to_string(),
            "atoms = 70000: expected an integer from 1 to 65536"
        );
    }

    #[test]
    fn the_algorithm_round_trips_through_text_and_json() {
        for s in ["online", "batch"] {
            let a: Algorithm = s.parse().unwrap();
            assert_eq!(a.to_string(), s);
            assert_eq!(serde_json::to_string(&a).unwrap(), format!("\"{s}\""));
        }
        assert!("kmeans".parse::<Algorithm>().is_err());
        assert!(serde_json::from_str::<Algorithm>("\"kmeans\"").is_err());
    }

    #[test]
    fn the_command_line_gives_the_same_defaults() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            params: TrainParams,
        }
        let parse = |args: &[&str]| {
            Cli::try_parse_from(
                ["train", "--atoms", "8", "--sparsity", "2"]
                    .iter()
                    .chain(args),
            )
            .map(|c| c.params)
        };
        assert_eq!(parse(&[]).unwrap(), k_s(8, 2));
        let p = parse(&[
            "--no-cache",
            "--algorithm",
            "batch",
            "--memory-budget",
            "1GiB",
        ])
        .unwrap();
        assert!(!p.cache);
        assert_eq!(p.algorithm, Algorithm::Batch);
        assert_eq!(p.memory_budget, ByteSize::mib(1024));
        assert!(parse(&["--checkpoint-every", "3", "--checkpoint-secs", "5"]).is_err());
        assert!(parse(&["--algorithm", "kmeans"]).is_err());
    }

    #[test]
    fn a_config_table_gives_the_same_parameters_as_the_defaults() {
        let p: TrainParams =
            toml::from_str("atoms = 8\nsparsity = 2\nalgorithm = \"batch\"\n").unwrap();
        assert_eq!(
            p,
            TrainParams {
                algorithm: Algorithm::Batch,
                ..k_s(8, 2)
            }
        );
        let p: TrainParams = toml::from_str("memory_budget = \"64MiB\"\ncache = false\n").unwrap();
        assert_eq!((p.memory_budget, p.cache), (ByteSize::mib(64), false));
    }
}
