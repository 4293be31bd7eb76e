//! `patchdict patches`: the command-line face of [`patchdict::patches`].

use super::bars::Bars;
use clap::Args;
use patchdict::error::Result;
use patchdict::params::{threads_or_all, ByteSize};
use patchdict::patches::{params::DEFAULT_BUDGET, run, PatchParams};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub(crate) struct PatchArgs {
    /// The output folder of `patchdict tile` (manifest.json, tiles/).
    tiles: PathBuf,
    /// The output folder: part-NNNNN.parquet shards and _manifest.json.
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    params: PatchParams,
    /// Memory the stage may use, e.g. 1GiB.
    #[arg(long, default_value_t = DEFAULT_BUDGET)]
    memory_budget: ByteSize,
    /// Threads. Default: all cores. The output is the same for every value.
    #[arg(long)]
    threads: Option<usize>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run_cli(a: PatchArgs, quiet: bool) -> Result<()> {
    let params = a.params.check()?;
    let bars = Bars::new(quiet);
    let s = run(
        &a.tiles,
        &a.out,
        &params,
        a.memory_budget,
        threads_or_all(a.threads),
        &bars,
    )?;
    bars.clear();
    if a.json {
        super::print_json(&s)?;
    } else if !quiet {
        eprintln!(
            "{} patches ({} rows) from {} tile points in {} shard(s) in {}: {:.1} s, {:.0} patches/s",
            s.totals.patches,
            s.totals.rows,
            s.totals.points,
            s.shards,
            s.out.display(),
            s.seconds,
            s.patches_per_sec
        );
        if s.totals.normals_at_halo_edge > 0 {
            eprintln!(
                "warning: {} core points had normal neighbourhoods reaching past the halo",
                s.totals.normals_at_halo_edge
            );
        }
    }
    Ok(())
}
