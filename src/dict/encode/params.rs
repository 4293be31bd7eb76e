//! The encode stage's parameters, declared once: [`EncodeParams`], for the command line
//! and the library, checked by [`EncodeParams::check`] into [`ValidEncodeParams`]. The
//! bounds that need the model (s ≤ min(K, n)) are checked by [`super::encode`] once it has
//! read it.

use crate::dict::omp::MAX_ATOMS;
use crate::params::{at_least, threads_or_all, within, ParamError};
use serde::{Deserialize, Serialize};

/// The default rows per output shard.
pub const DEFAULT_SHARD_ROWS: u64 = 4_000_000;

/// What `patchdict encode` is asked to do besides its inputs, model and output folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default)]
pub struct EncodeParams {
    /// The most atoms per code. Default: the training sparsity.
    #[arg(long)]
    pub sparsity: Option<usize>,
    /// The signal column. Default: the training column.
    #[arg(long)]
    pub column: Option<String>,
    /// Rows per output shard.
    #[arg(long, default_value_t = DEFAULT_SHARD_ROWS)]
    pub shard_rows: u64,
    /// Threads. Default: all cores. The output is the same for every value.
    #[arg(long)]
    pub threads: Option<usize>,
}

impl Default for EncodeParams {
    /// The defaults: the model's sparsity and column, [`DEFAULT_SHARD_ROWS`], every core.
    fn default() -> Self {
        EncodeParams {
            sparsity: None,
            column: None,
            shard_rows: DEFAULT_SHARD_ROWS,
            threads: None,
        }
    }
}

/// Checked encode parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidEncodeParams {
    /// Non-zeros per code (≥ 1); the training sparsity when `None`.
    pub sparsity: Option<usize>,
    /// The signal column; the training column when `None`.
    pub column: Option<String>,
    /// Rows per output shard, ≥ 1.
    pub shard_rows: u64,
    /// Worker threads, ≥ 1.
    pub threads: usize,
}

impl EncodeParams {
    /// Validates every parameter that can be judged without the model.
    pub fn check(&self) -> Result<ValidEncodeParams, ParamError> {
        if let Some(s) = self.sparsity {
            within("sparsity", s, 1, MAX_ATOMS)?;
        }
        Ok(ValidEncodeParams {
            sparsity: self.sparsity,
            column: self.column.clone(),
            shard_rows: at_least("shard_rows", self.shard_rows, 1)?,
            threads: threads_or_all(self.threads),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_check_and_refusals_name_their_key() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            params: EncodeParams,
        }
        let cli = <Cli as clap::Parser>::try_parse_from(["encode"]).unwrap();
        assert_eq!(cli.params.shard_rows, DEFAULT_SHARD_ROWS);
        assert_eq!(cli.params, EncodeParams::default());
        let empty: EncodeParams = serde_json::from_str("{}").unwrap();
        assert_eq!(empty, cli.params);
        let v = cli.params.check().unwrap();
        assert_eq!((v.sparsity, v.shard_rows), (None, DEFAULT_SHARD_ROWS));
        assert!(v.threads >= 1);
        let zero_rows = EncodeParams {
            shard_rows: 0,
            ..cli.params.clone()
        };
        assert_eq!(zero_rows.check().unwrap_err().key, "shard_rows");
        let zero_s = EncodeParams {
            sparsity: Some(0),
            ..cli.params
        };
        assert_eq!(zero_s.check().unwrap_err().key, "sparsity");
    }
}
