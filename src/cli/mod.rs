//! The `patchdict` command line: parses arguments, wires the library together, prints.
//!
//! Exit codes: 0 success, 2 bad input or bad usage, 1 internal or I/O failure. Errors go to
//! stderr as `error: ...`, naming the file and what is wrong.

mod bars;
mod info;
mod patches;
mod tile;
mod train;

use bars::Bars;
use clap::{Parser, Subcommand};
use patchdict::error::{Error, Result};
use patchdict::points::ReadOptions;
use patchdict::progress::{Observer, Phase};
use std::path::PathBuf;
use std::process::ExitCode;

/// Learn a dictionary of local surface shapes from huge LAS/LAZ/PLY scans.
///
/// Every stage streams with bounded memory, so files far larger than RAM work.
#[derive(Debug, Parser)]
#[command(name = "patchdict", version, about, long_about = None)]
#[command(after_help = "Examples:\n  \
    patchdict info scan.laz\n  \
    patchdict info --verify --json bunny.ply\n  \
    patchdict convert scan.laz --out points.parquet\n  \
    patchdict tile survey/ --out tiles --halo 2.0")]
pub struct Cli {
    /// No progress bars.
    #[arg(long, short, global = true)]
    quiet: bool,

    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Show what a LAS, LAZ or PLY file holds: format, version, point count, bounds, CRS,
    /// attributes, VLRs.
    #[command(
        after_help = "The format is detected from the file's first bytes, not its name.\n\n\
        Examples:\n  \
        patchdict info simple.laz\n  \
        patchdict info --json --verify scan.las   # stream every point, report the real bounds"
    )]
    Info {
        /// The LAS, LAZ or PLY file.
        file: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Also stream every point: adds `points_read` and the actual bounds, and fails
        /// (exit 2) on a truncated or corrupt file.
        #[arg(long)]
        verify: bool,
        /// Points per chunk read under --verify (memory grows with it).
        #[arg(long, default_value_t = 1 << 19, value_parser = clap::value_parser!(u64).range(1..))]
        chunk_points: u64,
    },
    /// Stream a file's points to Parquet (zstd, row groups of 128Ki rows).
    #[command(
        after_help = "Columns: x, y, z (f64); when present nx, ny, nz (f32), intensity (u16),\n\
        classification (u8), red, green, blue (u16). A mesh without normals gets area-weighted\n\
        normals from its faces. File metadata: patchdict.source, patchdict.format, patchdict.crs.\n\
        The output appears only when complete.\n\n\
        Example:\n  \
        patchdict convert autzen.laz --out autzen.parquet\n  \
        duckdb -c \"select count(*), avg(z) from 'autzen.parquet'\""
    )]
    Convert {
        /// The LAS, LAZ or PLY file.
        file: PathBuf,
        /// The Parquet file to write.
        #[arg(long, short)]
        out: PathBuf,
        /// Points per chunk read (memory grows with it).
        #[arg(long, default_value_t = 1 << 19, value_parser = clap::value_parser!(u64).range(1..))]
        chunk_points: u64,
        /// Write GeoParquet 1.1: add a WKB `geometry` column (Point Z) with its `bbox`
        /// covering and the `geo` metadata with the input's CRS, for GeoPandas, DuckDB
        /// spatial and QGIS. Off by default: it makes the file about 3 times larger.
        #[arg(long)]
        geoparquet: bool,
        /// Keep only the points in this box, bounds included: xmin,ymin,xmax,ymax or
        /// xmin,ymin,xmax,ymax,zmin,zmax, in the file's coordinates.
        #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX[,ZMIN,ZMAX]")]
        bounds: Option<patchdict::points::window::Window>,
        /// Print the summary as JSON on stdout (points read, written, dropped, outside the
        /// window, row groups; for a COPC window read the nodes and bytes read).
        #[arg(long)]
        json: bool,
    },
    /// Tile scans on disk into a regular grid with halos, out of core and resumably.
    #[command(
        after_help = "Every point goes to the core of exactly one tile and to the halo of each\n\
        other tile within --halo of it. Output: DIR/manifest.json (grid, counts, CRS, inputs,\n\
        tiles; written last, so its presence means complete) and DIR/tiles/*.pdt (the\n\
        binary tile format in ARCHITECTURE.md). Killed runs resume: rerun the same command.\n\
        The output is the same whatever --threads or --memory-budget.\n\n\
        Examples:\n  \
        patchdict tile autzen.laz --out autzen-tiles --halo 2.0\n  \
        patchdict tile survey/ --out tiles --halo 1.5 --tile-size 100 --memory-budget 4GiB\n  \
        patchdict tile bunny.ply --out bunny-tiles --normalize unit --halo 0.3 --json"
    )]
    Tile(tile::TileArgs),
    /// Extract local surface patches from tiles and write their RBF signals to Parquet.
    #[command(
        after_help = "Per tile: normals (the input's, or PCA over k neighbours), seeds (a\n\
        deterministic Poisson-disk rule of spacing S, independent of the tiling), every point\n\
        to its nearest seed within R, a local frame from the mean normal, the height field\n\
        above it, and a G×G Gaussian RBF least-squares fit whose coefficients are the signal.\n\
        The tiles' halo must be at least 2R + 7S. --radius auto measures R from the tiles:\n\
        the median distance from a sampled core point to its 64th nearest point (4 ×\n\
        --min-points), so the median patch is fitted from about 64 points; it prints the R\n\
        chosen, records it in _manifest.json, and refuses tiles whose halo is too small for\n\
        it, naming the halo to retile with. Output: DIR/part-NNNNN.parquet and\n\
        DIR/_manifest.json; a killed run resumes when rerun.\n\n\
        Examples:\n  \
        patchdict patches sphere-tiles --out sphere-patches --radius 0.5\n  \
        patchdict patches autzen-tiles --out autzen-patches --radius auto\n  \
        patchdict patches tiles --out patches --radius 1.0 --rotations 36 --json\n  \
        duckdb -c \"select count(*), avg(fit_rmse) from 'patches/*.parquet'\""
    )]
    Patches(patches::PatchArgs),
    /// Learn a dictionary from Parquet signals: Batch-OMP coding with online (streaming
    /// mini-batch) or batch K-SVD, under a memory budget, with checkpoints.
    #[command(
        after_help = "Output in --out: dictionary.parquet (atom, coeffs, usage; training parameters\n\
        in its metadata), dictionary.npy (K × n float32), metrics.csv (one row per step: RMSE,\n\
        held-out RMSE, atoms replaced, coherence, signals/s) and train.json. A killed run\n\
        continues with --resume and ends with the same bytes as an uninterrupted one.\n\n\
        Examples:\n  \
        patchdict train patches/ --out model --atoms 256 --sparsity 8\n  \
        patchdict train patches/ --out model --atoms 256 --sparsity 8 --resume\n  \
        patchdict train sphere-patches --out m --atoms 64 --sparsity 4 --algorithm batch --iterations 25\n  \
        duckdb -c \"select step, heldout_rmse from 'model/metrics.csv' where heldout_rmse is not null\""
    )]
    Train(train::TrainArgs),
    /// Sparse-code every row of Parquet signals with a trained dictionary.
    #[command(
        after_help = "Output: DIR/part-NNNNN.parquet with source (input file name), row, patch_id\n\
        (when the input has it), atoms (list<u16>), values (list<f32>) and residual_norm,\n\
        then DIR/_manifest.json.\n\n\
        Examples:\n  \
        patchdict encode patches/ --model model --out codes\n  \
        duckdb -c \"select avg(residual_norm) from 'codes/*.parquet'\""
    )]
    Encode(train::EncodeArgs),
    /// The whole pipeline from one TOML config: tile → patches → train → report. With no
    /// config, the built-in demo (a generated terrain) into ./patchdict-demo/.
    #[command(
        after_help = "A config has [[dataset]] tables (inputs = [...] or generate = {kind, points},\n\
        mode, normalize, tile_size) and [[run]] tables (datasets = [...], radius, grid,\n\
        rotations, seed_spacing, normals, knn, atoms, sparsity, algorithm, epochs, iterations,\n\
        batch_size, memory_budget, seed, and any other train option with _ for -); see\n\
        configs/*.toml. The halo is 2R + 7S, or the run's halo key, which radius = \"auto\"\n\
        needs (R is measured from the tiles). Stages that are complete with the same\n\
        parameters are skipped; a killed run continues when rerun.\n\
        After changing a run's parameters, rerun with --force (or delete its folder).\n\n\
        Examples:\n  \
        patchdict run                                # the demo\n  \
        patchdict run configs/paper-scales.toml --work experiments\n  \
        patchdict run my.toml --from train           # retrain on existing patches"
    )]
    Run {
        /// The config (default: the built-in demo, configs/demo.toml).
        config: Option<PathBuf>,
        /// The work folder (default: the config's `work`, else ./patchdict-work).
        #[arg(long)]
        work: Option<PathBuf>,
        /// Start at this stage; earlier stages' outputs must exist.
        #[arg(long, default_value_t = patchdict::pipeline::From::Tile)]
        from: patchdict::pipeline::From,
        /// Discard each run's outputs from the --from stage onwards (after a parameter
        /// change) and redo them; generated data is kept when its parameters are unchanged.
        #[arg(long)]
        force: bool,
        /// Print a JSON summary on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Draw what a model learned: atoms, singular values, principal atoms, convergence.
    #[command(
        after_help = "Writes atoms.png (every atom as a G×G heat map, most used first, viridis scale\n\
        with a colour bar), singular_values.png (top 4 highlighted), principal_atoms.png (the\n\
        right singular vectors of the 4 largest), convergence.png (batch and held-out RMSE)\n\
        and report.md, which embeds them with a table of the figures. G comes from the\n\
        model's metadata, else from a square dimension; other atoms are drawn as profiles.\n\
        When the model records its basis (W/R), atoms are drawn as the surfaces they stand\n\
        for over the patch's disc, seen from above; --coefficients draws the grids.\n\n\
        Examples:\n  \
        patchdict report model\n  \
        patchdict report model --out model-report"
    )]
    Report {
        /// A model folder written by `patchdict train`.
        model: PathBuf,
        /// Where to write the report (default: the model folder).
        #[arg(long, short)]
        out: Option<PathBuf>,
        /// Print a JSON summary on stdout.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        params: patchdict::report::ReportParams,
    },
}

/// Runs the command line and returns the process exit code.
pub fn main() -> ExitCode {
    quiet_decoder_panics();
    ignore_sigxfsz();
    tune_malloc();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // clap prints help and version itself; usage errors exit 2.
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            match &e {
                // A parameter in command-line words: `--grid 128: expected …`.
                Error::Param(p) => eprintln!("error: {}", p.for_cli()),
                e => eprintln!("error: {e}"),
            }
            ExitCode::from(if e.is_input_error() { 2 } else { 1 })
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info {
            file,
            json,
            verify,
            chunk_points,
        } => info::run(&file, json, verify, read_options(chunk_points)?, cli.quiet),
        Command::Convert {
            file,
            out,
            chunk_points,
            geoparquet,
            bounds,
            json,
        } => convert(
            &file,
            &out,
            chunk_points,
            geoparquet,
            bounds,
            json,
            cli.quiet,
        ),
        Command::Tile(args) => tile::run(args, cli.quiet),
        Command::Patches(args) => patches::run_cli(args, cli.quiet),
        Command::Train(args) => train::run_train(args, cli.quiet),
        Command::Encode(args) => train::run_encode(args, cli.quiet),
        Command::Run {
            config,
            work,
            from,
            force,
            json,
        } => run_pipeline(config, work, from, force, json, cli.quiet),
        Command::Report {
            model,
            out,
            json,
            params,
        } => {
            let s = patchdict::report::report(&model, out.as_deref(), &params)?;
            if json {
                print_json(&s)?;
            } else if !cli.quiet {
                eprintln!("wrote {} in {}", s.files.join(", "), s.out.display());
            }
            Ok(())
        }
    }
}

fn run_pipeline(
    config: Option<PathBuf>,
    work: Option<PathBuf>,
    from: patchdict::pipeline::From,
    force: bool,
    json: bool,
    quiet: bool,
) -> Result<()> {
    use patchdict::pipeline;
    let (cfg, base, work) = pipeline::load(config.as_deref(), work)?;
    let bars = Bars::new(quiet).with_info(!quiet);
    let s = pipeline::run(&cfg, &base, &work, from, force, &bars)?;
    bars.clear();
    if json {
        print_json(&s)?;
    } else if !quiet {
        eprintln!("\nsummary ({}):", s.work.display());
        for st in &s.stages {
            eprintln!(
                "  {:<10} {:<8} {:<14} {:>7.2} s  {}",
                st.run,
                st.stage,
                st.dataset.as_deref().unwrap_or(""),
                st.seconds,
                st.detail
            );
        }
        for r in &s.results {
            eprintln!(
                "  run {}: {} patch rows, RMSE {:.5}, held-out {:.5}, held-out surface error \
                 {:.3} (PCA {:.3}, plane 1); report: {}",
                r.run,
                r.rows,
                r.rmse,
                r.heldout_rmse,
                r.heldout_surface_error,
                r.pca_surface_error,
                r.report.display()
            );
        }
    }
    Ok(())
}

/// A write past `ulimit -f` raises SIGXFSZ, whose default action kills the process with no
/// message. Ignored, the write fails with EFBIG instead, which we report naming the file
/// and leave the output folder resumable.
fn ignore_sigxfsz() {
    // SAFETY: `signal` with SIG_IGN installs no handler code, so there is nothing that
    // could run in signal context; it is called once at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// glibc serves allocations above its mmap threshold with fresh mappings that are zeroed
/// on first touch and unmapped on free. The decoders allocate megabyte buffers per batch,
/// so every batch paid page faults and page clearing; keeping them in the heap lets freed
/// buffers be reused. (Memory stays bounded: the buffers are the same few sizes.)
fn tune_malloc() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` only sets allocator parameters; it is called once at start-up,
    // before any thread exists or any large allocation is made.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
}

fn convert(
    file: &std::path::Path,
    out: &std::path::Path,
    chunk_points: u64,
    geoparquet: bool,
    bounds: Option<patchdict::points::window::Window>,
    json: bool,
    quiet: bool,
) -> Result<()> {
    let options = ReadOptions {
        window: bounds,
        ..read_options(chunk_points)?
    };
    let mut reader = patchdict::points::open_with(file, &options)?;
    warn_all(&reader.info().warnings);
    let geo = geoparquet.then(|| {
        let crs = match reader.info().crs.as_deref().map(patchdict::crs::projjson) {
            Some(Ok(v)) => Some(v),
            Some(Err(why)) => {
                eprintln!(
                    "warning: {}: its CRS cannot be written as PROJJSON ({why}); the GeoParquet \
                     metadata says `crs: null` (unknown)",
                    file.display()
                );
                None
            }
            None => {
                eprintln!(
                    "warning: {}: no CRS recorded; the GeoParquet metadata says `crs: null` \
                     (unknown)",
                    file.display()
                );
                None
            }
        };
        patchdict::geoparquet::GeoContext {
            crs,
            normalize: None,
        }
    });
    let bars = Bars::new(quiet);
    bars.begin(Phase::Read, reader.info().points);
    let report = patchdict::points::convert::convert(&mut reader, out, geo.as_ref(), &mut |n| {
        bars.position(Phase::Read, n)
    })?;
    bars.clear();
    if report.dropped > 0 {
        eprintln!(
            "warning: {}: dropped {} points with NaN or infinite coordinates",
            file.display(),
            report.dropped
        );
    }
    if !quiet {
        eprintln!(
            "wrote {} points in {} row groups to {}{}",
            report.points_written,
            report.row_groups,
            out.display(),
            match bounds {
                Some(b) => format!(" ({} outside --bounds {b} left out)", report.outside),
                None => String::new(),
            }
        );
        if let Some(c) = &report.copc {
            eprintln!(
                "COPC: read {} of {} octree nodes ({:.1}%), {} of {} compressed bytes",
                c.nodes_read,
                c.nodes,
                100.0 * c.nodes_read as f64 / c.nodes.max(1) as f64,
                c.bytes_read,
                c.bytes
            );
        }
    }
    if json {
        print_json(&report)?;
    }
    Ok(())
}

fn read_options(chunk_points: u64) -> Result<ReadOptions> {
    Ok(ReadOptions {
        chunk_points: usize::try_from(chunk_points)
            .map_err(|_| Error::Usage(format!("--chunk-points {chunk_points} is too large")))?,
        ..Default::default()
    })
}

/// The LAZ decoder and the parquet crate's page decoders panic on some corrupt input.
/// `points` and `dict::signals` catch those panics and turn them into input errors naming
/// the file, so the default hook's "thread panicked at laz-…" (or "parquet-…") report
/// would only be noise before the real message. Every other panic, a bug of ours, is still
/// reported in full.
fn quiet_decoder_panics() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !patchdict::error::panicked_in(info.location(), &["laz", "parquet"]) {
            default(info);
        }
    }));
}

fn warn_all(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}

/// Prints a summary as pretty JSON on stdout.
fn print_json<T: serde::Serialize>(v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v)
        .map_err(|e| Error::Internal(format!("cannot encode the summary: {e}")))?;
    println!("{text}");
    Ok(())
}
