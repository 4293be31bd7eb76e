//! The recorded parameters ([`Params`]): built from the options and the inputs, and
//! compared field by field with a checkpoint's when resuming.

use super::options::{Algorithm, TrainOptions, DEFAULT_ITERATIONS};
use crate::dict::record::{InputId, Params};
use crate::dict::signals::SignalSet;

/// The parameters of a run with mini-batch size `batch`, `holdout` rows held out and the
/// given reservoir capacity and dead-atom window.
pub(super) fn recorded(
    opts: &TrainOptions,
    set: &SignalSet,
    batch: usize,
    holdout: u64,
    reservoir: usize,
    window: u64,
) -> Params {
    let (k, s, n) = (opts.atoms, opts.sparsity, set.dim);
    Params {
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
        batch_size: batch,
        seed: opts.seed,
        holdout,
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
    }
}

impl Params {
    /// What differs from `other` (a checkpoint's parameters), one line per field.
    pub(super) fn differences(&self, other: &Params) -> Vec<String> {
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
