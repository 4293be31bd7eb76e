//! `patchdict tile`: the command-line face of [`patchdict::tiles`].

use super::bars::Bars;
use clap::Args;
use patchdict::error::Result;
use patchdict::tiles::{tile, TileParams};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub(crate) struct TileArgs {
    /// LAS, LAZ or PLY files, or folders (searched recursively for *.las, *.laz, *.ply).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// The output folder: manifest.json and tiles/*.pdt.
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    params: TileParams,
    /// Print a JSON summary (tiles, points, seconds, points/s) on stdout.
    #[arg(long)]
    json: bool,
    /// Discard a tiling in --out made with other inputs or parameters and start over.
    #[arg(long)]
    force: bool,
}

pub(crate) fn run(args: TileArgs, quiet: bool) -> Result<()> {
    let params = args.params.check()?;
    let bars = Bars::new(quiet);
    let summary = tile(&args.inputs, &args.out, &params, args.force, &bars)?;
    bars.clear();
    if args.json {
        super::print_json(&summary)?;
    } else if !quiet {
        if summary.already_complete {
            eprintln!(
                "{} already holds this tiling ({} tiles, {} points); nothing to do",
                summary.out.display(),
                summary.tiles,
                summary.points
            );
        } else {
            eprintln!(
                "tiled {} points ({} halo copies, {} dropped{}) from {} input(s) into {} {} tiles of size {} in {}: {:.1} s, {:.1} M points/s",
                summary.points,
                summary.halo_points,
                summary.dropped,
                summary
                    .outside
                    .map_or(String::new(), |o| format!(", {o} outside --bounds")),
                summary.inputs,
                summary.tiles,
                summary.mode.name(),
                summary.tile_size,
                summary.out.display(),
                summary.seconds,
                summary.points_per_sec / 1e6
            );
        }
    }
    Ok(())
}
