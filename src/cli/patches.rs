//! `patchdict patches`: the command-line face of [`crate::patches`].

use crate::error::{Error, Result};
use crate::patches::extract::NormalSource;
use crate::patches::{run, OrientChoice, PatchOptions};
use clap::Args;
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub(crate) struct PatchArgs {
    /// The output folder of `patchdict tile` (manifest.json, tiles/).
    tiles: PathBuf,
    /// The output folder: part-NNNNN.parquet shards and _manifest.json.
    #[arg(long, short)]
    out: PathBuf,
    /// Patch radius R, in the tiles' units (normalised ones after --normalize unit).
    #[arg(long)]
    radius: f64,
    /// RBF grid size G: each patch's signal has G×G coefficients.
    #[arg(long, default_value_t = 16)]
    grid: usize,
    /// Rotated copies per patch, 360°/N apart about the normal (the paper uses 36).
    #[arg(long, default_value_t = 1)]
    rotations: usize,
    /// Minimum distance between seeds. Default: 0.66 R (calibrated to the paper's counts).
    #[arg(long)]
    seed_spacing: Option<f64>,
    /// auto: the input's normals where present, PCA elsewhere. input: only the input's.
    /// pca: always estimate.
    #[arg(long, default_value = "auto", value_parser = ["auto", "input", "pca"])]
    normals: String,
    /// Neighbours for PCA normals.
    #[arg(long, default_value_t = 16)]
    knn: usize,
    /// Orientation of estimated normals: auto (up for xy tilings, outward for xyz), up,
    /// outward (away from the input's centroid), or viewpoint:X,Y,Z.
    #[arg(long, default_value = "auto")]
    orient: String,
    /// Gaussian RBF width W. Default: the grid spacing 2R/(G−1).
    #[arg(long)]
    rbf_width: Option<f64>,
    /// Ridge λ of the least-squares fit (ΦᵀΦ + λI)c = Φᵀh.
    #[arg(long, default_value_t = 1e-3)]
    lambda: f64,
    /// Rows per shard; shards close at a tile boundary once they reach it.
    #[arg(long, default_value_t = 1_000_000)]
    shard_rows: u64,
    /// Memory the stage may use, e.g. 1GiB.
    #[arg(long, default_value = "1GiB", value_parser = super::tile::parse_bytes)]
    memory_budget: u64,
    /// Threads. Default: all cores. The output is the same for every value.
    #[arg(long)]
    threads: Option<usize>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

fn orient(s: &str) -> Result<OrientChoice> {
    Ok(match s {
        "auto" => OrientChoice::Auto,
        "up" => OrientChoice::Up,
        "outward" => OrientChoice::Outward,
        v => {
            let bad = || {
                Error::Usage(format!(
                    "--orient {v:?}: expected auto, up, outward or viewpoint:X,Y,Z"
                ))
            };
            let rest = v.strip_prefix("viewpoint:").ok_or_else(bad)?;
            let c: Vec<f64> = rest
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| bad())?;
            if c.len() != 3 || !c.iter().all(|x| x.is_finite()) {
                return Err(bad());
            }
            OrientChoice::Viewpoint([c[0], c[1], c[2]])
        }
    })
}

pub(crate) fn run_cli(a: PatchArgs, quiet: bool) -> Result<()> {
    let opts = PatchOptions {
        tiles: a.tiles,
        out: a.out,
        radius: a.radius,
        grid: a.grid,
        rotations: a.rotations,
        seed_spacing: a.seed_spacing,
        normals: match a.normals.as_str() {
            "input" => NormalSource::Input,
            "pca" => NormalSource::Pca,
            _ => NormalSource::Auto,
        },
        knn: a.knn,
        orient: orient(&a.orient)?,
        rbf_width: a.rbf_width,
        lambda: a.lambda,
        shard_rows: a.shard_rows,
        memory_budget: a.memory_budget,
        threads: a
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
    };
    let bar = super::progress_bar(0, quiet || !std::io::stderr().is_terminal(), "patches");
    let s = run(&opts, &bar, &|w| eprintln!("warning: {w}"))?;
    bar.finish_and_clear();
    if a.json {
        let text = serde_json::to_string_pretty(&s)
            .map_err(|e| Error::Internal(format!("cannot encode the summary: {e}")))?;
        println!("{text}");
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
