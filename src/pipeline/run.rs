//! The stage chain of `patchdict run`: per run, per dataset, tile then patches; then train
//! on all the run's patches, then report. Each stage resumes and skips by its own manifest.

use super::config::Config;
use super::generate::dataset_inputs;
use crate::dict::train::train_with;
use crate::error::{Error, Result};
use crate::io::{lock, unseal};
use crate::params::threads_or_all;
use crate::patches::params::DEFAULT_BUDGET as PATCH_BUDGET;
use crate::progress::Observer;
use crate::tiles::params::DEFAULT_BUDGET as TILE_BUDGET;
use crate::tiles::TileParams;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One stage's outcome for the summary.
#[derive(Debug, Clone, Serialize)]
pub struct StageReport {
    /// Run name.
    pub run: String,
    /// `data`, `tile`, `patches`, `train` or `report`.
    pub stage: String,
    /// Dataset, when the stage is per dataset.
    pub dataset: Option<String>,
    /// Seconds.
    pub seconds: f64,
    /// What it counted.
    pub detail: String,
}

/// What `run` did.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The work folder.
    pub work: PathBuf,
    /// Every stage, in order.
    pub stages: Vec<StageReport>,
    /// Per run: the final RMSE, held-out RMSE and the report folder.
    pub results: Vec<RunResult>,
}

/// One run's result.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    /// Run name.
    pub run: String,
    /// Patch rows trained on.
    pub rows: u64,
    /// Last batch RMSE.
    pub rmse: f64,
    /// Last held-out RMSE.
    pub heldout_rmse: f64,
    /// Held-out relative surface error of the s-atom codes (1 is the plane alone).
    pub heldout_surface_error: f64,
    /// The same for PCA with s components, the baseline the dictionary must beat.
    pub pca_surface_error: f64,
    /// Where `report.md` is.
    pub report: PathBuf,
}

/// Where to start: skip the stages before it (their outputs must exist).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum From {
    /// Everything.
    Tile,
    /// From patch extraction.
    Patches,
    /// From training.
    Train,
    /// Only the report.
    Report,
}

impl std::str::FromStr for From {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "tile" => Ok(From::Tile),
            "patches" => Ok(From::Patches),
            "train" => Ok(From::Train),
            "report" => Ok(From::Report),
            _ => Err(format!("{s:?}: expected tile, patches, train or report")),
        }
    }
}

impl std::fmt::Display for From {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            From::Tile => "tile",
            From::Patches => "patches",
            From::Train => "train",
            From::Report => "report",
        })
    }
}

/// Names the run and stage of an error (the error itself names the file).
fn context<T>(r: Result<T>, run: &str, stage: &'static str) -> Result<T> {
    r.map_err(|e| Error::Stage {
        run: run.to_string(),
        stage,
        source: Box::new(e),
    })
}

fn require(path: &Path, what: &str, complete: bool) -> Result<()> {
    // A manifest that exists but fails its checksum is that error, not "incomplete".
    let sealed = match std::fs::read(path) {
        Ok(b) => Some(unseal(path, &b)?),
        Err(_) => None,
    };
    let ok = sealed
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| !complete || v["complete"] == serde_json::Value::Bool(true));
    if ok {
        Ok(())
    } else {
        Err(Error::Usage(format!(
            "{}: not a complete {what} stage; start from an earlier stage (--from)",
            path.display()
        )))
    }
}

/// Runs every run of `config`. `base` resolves relative input paths; `force` discards each
/// run's previous outputs (not the generated data) first. Each stage's progress and
/// warnings go to `observer`, and a line per stage to [`Observer::info`].
pub fn run(
    config: &Config,
    base: &Path,
    work: &Path,
    from: From,
    force: bool,
    observer: &dyn Observer,
) -> Result<RunSummary> {
    run_with(config, base, work, from, force, observer, Hooks::default())
}

/// Where a run's units of work go when not on this machine; each `None` runs here.
#[derive(Clone, Copy, Default)]
pub struct Hooks<'a> {
    /// Each tile stage's inputs to bin and tiles to assemble ([`crate::tiles::tile_on`]).
    pub tile_units: Option<&'a dyn crate::tiles::units::Units>,
    /// Each patch stage's groups of tiles ([`crate::patches::run_on`]).
    pub patch_groups: Option<&'a dyn crate::patches::Groups>,
    /// The coding of each online training step ([`crate::dict::train::train_with`]).
    pub train_steps: Option<&'a dyn crate::dict::train::StepCoder>,
}

/// [`run`], with units of work handed to `hooks`: how a distributed front end runs the
/// same chain, writing the same folders.
pub fn run_with(
    config: &Config,
    base: &Path,
    work: &Path,
    from: From,
    force: bool,
    observer: &dyn Observer,
    hooks: Hooks<'_>,
) -> Result<RunSummary> {
    let say = |m: String| observer.info(&m);
    std::fs::create_dir_all(work).map_err(|e| Error::io(work, "cannot create", e))?;
    // Each stage locks its own folder; this lock covers the rest (generated data, --force's
    // removals), so that a second `run` on the same folder is refused at once.
    let _lock = lock(work)?;
    let mut stages = Vec::new();
    let mut results = Vec::new();
    let n_stages = config
        .runs
        .iter()
        .map(|r| 2 * r.head.datasets.len() + 2)
        .sum::<usize>();
    let mut k = 0;
    // "[k/n]": the stage's place in the whole config (the caller names the stage).
    let mut step = || {
        k += 1;
        format!("[{k}/{n_stages}]")
    };
    for r in &config.runs {
        let name = r.name();
        let rdir = work.join(name);
        if force && rdir.exists() {
            // Discard this run's outputs from the first stage that will run onwards.
            let doomed = |name: &str| match from {
                From::Tile => true,
                From::Patches => {
                    name.starts_with("patches-") || name == "model" || name == "report"
                }
                From::Train => name == "model" || name == "report",
                From::Report => name == "report",
            };
            let entries =
                std::fs::read_dir(&rdir).map_err(|e| Error::io(&rdir, "cannot list", e))?;
            for e in entries {
                let e = e.map_err(|e| Error::io(&rdir, "cannot list", e))?;
                let name = e.file_name().to_string_lossy().into_owned();
                if doomed(&name) {
                    let p = e.path();
                    say(format!("      --force: removing {}", p.display()));
                    std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, "cannot remove", e))?;
                }
            }
        }
        let budget = r.head.memory_budget;
        let threads = threads_or_all(None);
        let mut patch_dirs = Vec::new();
        for (di, dname) in r.head.datasets.iter().enumerate() {
            // Checked by `Config::check` already; an `auto` radius is measured from the
            // tiles below, once they exist.
            let patch = r.patch_params(di);
            let radius = patch.radius;
            let halo = r.halo_for(di)?;
            let Some(d) = config.datasets.iter().find(|x| &x.name == dname) else {
                return Err(Error::Usage(format!("no dataset named {dname:?}")));
            };
            let inputs = context(
                dataset_inputs(d, base, work, &mut stages, observer),
                name,
                "data",
            )?;
            let tag = if r.head.radii.is_some() {
                format!("{dname}-r{radius}")
            } else {
                dname.clone()
            };
            let tiles = rdir.join(format!("tiles-{tag}"));
            if from <= From::Tile {
                let t = Instant::now();
                say(format!("{} tile {dname} → {}", step(), tiles.display()));
                let params = TileParams {
                    halo,
                    memory_budget: budget.unwrap_or(TILE_BUDGET),
                    threads: Some(threads),
                    ..d.tile_params()
                };
                let s = context(
                    params.check().map_err(Error::from).and_then(|p| {
                        crate::tiles::tile_on(
                            &inputs,
                            &tiles,
                            &p,
                            false,
                            observer,
                            hooks.tile_units,
                        )
                    }),
                    name,
                    "tile",
                )?;
                stages.push(StageReport {
                    run: name.to_string(),
                    stage: "tile".into(),
                    dataset: Some(dname.clone()),
                    seconds: t.elapsed().as_secs_f64(),
                    detail: format!("{} points in {} tiles", s.points, s.tiles),
                });
            } else {
                let _ = step();
                require(&tiles.join("manifest.json"), "tile", false)?;
            }
            let pdir = rdir.join(format!("patches-{tag}"));
            if from <= From::Patches {
                let t = Instant::now();
                say(format!("{} patches {dname} → {}", step(), pdir.display()));
                let s = context(
                    crate::patches::resolve(&tiles, &patch, threads, observer).and_then(|p| {
                        crate::patches::run_on(
                            &tiles,
                            &pdir,
                            &p,
                            budget.unwrap_or(PATCH_BUDGET),
                            threads,
                            observer,
                            hooks.patch_groups,
                        )
                    }),
                    name,
                    "patches",
                )?;
                stages.push(StageReport {
                    run: name.to_string(),
                    stage: "patches".into(),
                    dataset: Some(dname.clone()),
                    seconds: t.elapsed().as_secs_f64(),
                    detail: format!("{} patches, {} rows", s.totals.patches, s.totals.rows),
                });
            } else {
                let _ = step();
                require(&pdir.join("_manifest.json"), "patch", true)?;
            }
            patch_dirs.push(pdir);
        }
        let model = rdir.join("model");
        if from <= From::Train {
            let started = Instant::now();
            say(format!("{} train → {}", step(), model.display()));
            // Checked by `Config::check` already; the model folder always resumes.
            let params = r.train_params()?;
            let s = context(
                train_with(
                    &patch_dirs,
                    &model,
                    &params,
                    true,
                    observer,
                    hooks.train_steps,
                ),
                name,
                "train",
            )?;
            stages.push(StageReport {
                run: name.to_string(),
                stage: "train".into(),
                dataset: None,
                seconds: started.elapsed().as_secs_f64(),
                detail: format!(
                    "{} × {} atoms, {} steps, RMSE {:.5}{}",
                    s.atoms,
                    s.dim,
                    s.steps,
                    s.rmse,
                    if s.already_complete {
                        " (already complete)"
                    } else {
                        ""
                    }
                ),
            });
            results.push(RunResult {
                run: name.to_string(),
                rows: s.train_rows + s.holdout_rows,
                rmse: s.rmse,
                heldout_rmse: s.heldout_rmse,
                heldout_surface_error: s.heldout_surface_error,
                pca_surface_error: s.pca_surface_error,
                report: rdir.join("report").join("report.md"),
            });
        } else {
            let _ = step();
        }
        let t = Instant::now();
        let rep = rdir.join("report");
        say(format!("{} report → {}", step(), rep.display()));
        let s = context(
            crate::report::report(&model, Some(&rep), &Default::default()),
            name,
            "report",
        )?;
        stages.push(StageReport {
            run: name.to_string(),
            stage: "report".into(),
            dataset: None,
            seconds: t.elapsed().as_secs_f64(),
            detail: format!("{} files", s.files.len()),
        });
    }
    Ok(RunSummary {
        work: work.to_path_buf(),
        stages,
        results,
    })
}
