//! `patchdict patches`: the command-line face of [`patchdict::patches`].

use super::bars::Bars;
use clap::Args;
use patchdict::error::Result;
use patchdict::params::{threads_or_all, ByteSize};
use patchdict::patches::{auto, params::DEFAULT_BUDGET, resolve, run, PatchParams};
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
    let bars = Bars::new(quiet);
    let threads = threads_or_all(a.threads);
    // `--radius auto` is measured from the tiles here, before any output is touched.
    let params = resolve(&a.tiles, &a.params, threads, &bars)?;
    if let (Some(how), false) = (&params.radius_auto, quiet) {
        eprintln!("{}", auto::describe(params.radius, how));
    }
    let s = run(&a.tiles, &a.out, &params, a.memory_budget, threads, &bars)?;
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
