//! `patchdict tile`: the command-line face of [`patchdict::tiles`].

use clap::{Args, ValueEnum};
use indicatif::{MultiProgress, ProgressDrawTarget};
use patchdict::error::{Error, Result};
use patchdict::params::ByteSize;
use patchdict::tiles::grid::Mode;
use patchdict::tiles::{tile, Pass, Progress, TileOptions, DEFAULT_CHECKPOINT_POINTS};
use std::io::IsTerminal;
use std::path::PathBuf;

/// The tiling mode on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum ModeArg {
    /// Columns over x and y (aerial scans; the default for LAS/LAZ).
    Xy,
    /// Cubes (objects; the default when any input is PLY).
    Xyz,
}

/// The normalisation on the command line.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum NormalizeArg {
    /// Keep input coordinates.
    None,
    /// Scale and centre so the bounding box fits [-1, 1] on its longest axis (paper §II.A).
    Unit,
}

#[derive(Debug, Args)]
pub(crate) struct TileArgs {
    /// LAS, LAZ or PLY files, or folders (searched recursively for *.las, *.laz, *.ply).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// The output folder: manifest.json and tiles/*.pdt.
    #[arg(long, short)]
    out: PathBuf,
    /// Halo width: each tile also gets every point within this distance of its core box.
    /// The patch stage needs at least 2R plus the seed rule's reach plus the normal
    /// neighbourhood. In normalised units under --normalize unit.
    #[arg(long)]
    halo: f64,
    /// Tile edge length. Default: chosen from the point density so a tile plus its halo
    /// holds about 4 million points.
    #[arg(long)]
    tile_size: Option<f64>,
    /// xy: columns (aerial scans). xyz: cubes (objects). Default: xy for LAS/LAZ, xyz when
    /// any input is PLY.
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// none: input units. unit: scale and centre everything into [-1, 1] first.
    #[arg(long, value_enum, default_value = "none")]
    normalize: NormalizeArg,
    /// Memory the tiler may use, e.g. 512MiB, 4GiB (peak RSS stays within it plus ~64 MiB).
    #[arg(long, default_value = "1GiB")]
    memory_budget: ByteSize,
    /// Threads for decoding and writing tiles. Default: all cores. The output is the same
    /// for every value.
    #[arg(long)]
    threads: Option<usize>,
    /// Print a JSON summary (tiles, points, seconds, points/s) on stdout.
    #[arg(long)]
    json: bool,
    /// Discard a tiling in --out made with other inputs or parameters and start over.
    #[arg(long)]
    force: bool,
    /// Points between checkpoints (resume granularity).
    #[arg(long, hide = true, default_value_t = DEFAULT_CHECKPOINT_POINTS)]
    checkpoint_points: u64,
}

/// The tiler's bars (one per pass) in one multi-progress view, hidden off a terminal or
/// under `--quiet`.
pub(crate) fn tile_progress(quiet: bool) -> (MultiProgress, Progress) {
    let visible = !quiet && std::io::stderr().is_terminal();
    let multi = MultiProgress::with_draw_target(if visible {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    });
    let bars = multi.clone();
    let progress = Progress::new(move |total, pass| {
        if !visible {
            return indicatif::ProgressBar::hidden();
        }
        let what = match pass {
            Pass::Bounds => "pass 1 bounds ",
            Pass::Read => "pass 2 read   ",
            Pass::Written => "pass 2 written",
            Pass::Tiles => "pass 3 tiles  ",
        };
        bars.add(super::progress_bar(total, false, what))
    });
    (multi, progress)
}

pub(crate) fn run(args: TileArgs, quiet: bool) -> Result<()> {
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        return Err(Error::Usage("--threads must be at least 1".into()));
    }
    let opts = TileOptions {
        inputs: args.inputs,
        out: args.out,
        halo: args.halo,
        tile_size: args.tile_size,
        mode: args.mode.map(|m| match m {
            ModeArg::Xy => Mode::Xy,
            ModeArg::Xyz => Mode::Xyz,
        }),
        normalize: args.normalize == NormalizeArg::Unit,
        memory_budget: args.memory_budget.bytes(),
        threads,
        force: args.force,
        checkpoint_points: args.checkpoint_points,
    };
    let visible = !quiet && std::io::stderr().is_terminal();
    let (multi, progress) = tile_progress(quiet);
    let warn = |w: String| {
        let _ = multi.println(format!("warning: {w}"));
        if !visible {
            eprintln!("warning: {w}");
        }
    };
    let summary = tile(&opts, &progress, &warn)?;
    let _ = multi.clear();
    if args.json {
        let text = serde_json::to_string_pretty(&summary)
            .map_err(|e| Error::Usage(format!("cannot encode the summary: {e}")))?;
        println!("{text}");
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
                "tiled {} points ({} halo copies, {} dropped) from {} input(s) into {} {} tiles of size {} in {}: {:.1} s, {:.1} M points/s",
                summary.points,
                summary.halo_points,
                summary.dropped,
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
