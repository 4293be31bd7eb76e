//! The TOML config of `patchdict run`: `[[dataset]]` tables (inputs or generated data, and
//! their tiling) and `[[run]]` tables (datasets, and every patch and train parameter once).
//!
//! A `[[run]]` table is the stage parameter types themselves ([`PatchParams`],
//! [`TrainParams`]) plus the run's own keys ([`RunHead`]): each type takes the keys it
//! declares, and a key none declares is an error. [`Config::check`] validates every run
//! with the stages' own `check()` before any work, so a config and the command line refuse
//! the same values, each in its own words (`grid` in `[[run]] "a"` vs `--grid`).

use crate::dict::train::{TrainParams, ValidTrainParams};
use crate::error::{Error, Result};
use crate::params::{keys_of, non_negative, ByteSize, ParamError};
use crate::patches::{PatchParams, Radius};
use crate::tiles::grid::Mode;
use crate::tiles::{Normalization, TileParams};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A whole config file.
#[derive(Debug, Clone)]
pub struct Config {
    /// Default work folder (relative to the current directory); `--work` overrides.
    pub work: Option<PathBuf>,
    /// The datasets.
    pub datasets: Vec<Dataset>,
    /// The runs.
    pub runs: Vec<Run>,
}

/// The file as TOML gives it, before the `[[run]]` tables are split among the stages.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    work: Option<PathBuf>,
    #[serde(rename = "dataset", default)]
    datasets: Vec<toml::Table>,
    #[serde(rename = "run", default)]
    runs: Vec<toml::Table>,
}

/// Data to generate with `datasets-tools`' generators.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Generate {
    /// `terrain` (LAS aerial tile), `sphere` or `bumpy-sphere` (PLY with normals).
    pub kind: String,
    /// Points.
    pub points: u64,
    /// Terrain only: points per m².
    #[serde(default = "default_density")]
    pub density: f64,
    /// Seed.
    #[serde(default = "one")]
    pub seed: u64,
}

fn default_density() -> f64 {
    10.0
}
fn one() -> u64 {
    1
}

/// One dataset: its inputs and tiling (the tile stage's own types: a bad value is refused
/// as `patchdict tile` refuses it, in config words).
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Dataset {
    /// Name (a folder name under each run).
    pub name: String,
    /// LAS/LAZ/PLY files or folders (relative to the config file).
    #[serde(default)]
    pub inputs: Vec<PathBuf>,
    /// Or: data to generate.
    pub generate: Option<Generate>,
    /// `xy` (terrain) or `xyz` (objects); default from the inputs.
    pub mode: Option<Mode>,
    /// `none` or `unit` (scale into [−1, 1]).
    pub normalize: Normalization,
    /// Tile size; default from the density.
    pub tile_size: Option<f64>,
    /// Only the points in this box: `"xmin,ymin,xmax,ymax[,zmin,zmax]"` (`tile --bounds`).
    pub bounds: Option<crate::points::window::Window>,
}

impl Dataset {
    /// The tile stage's parameters for this dataset: its grid choices, the tile stage's
    /// defaults for the rest (the pipeline sets the halo and the budget per run).
    pub fn tile_params(&self) -> TileParams {
        TileParams {
            tile_size: self.tile_size,
            mode: self.mode,
            normalize: self.normalize,
            bounds: self.bounds,
            ..TileParams::default()
        }
    }
}

/// A run's own keys: its name, its datasets, and what is not a stage parameter.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(default)]
pub struct RunHead {
    /// Name (its folder under the work folder).
    pub name: String,
    /// Datasets whose patches are mixed into one training set.
    pub datasets: Vec<String>,
    /// Optional: one radius per dataset (in `datasets` order) instead of `radius`, for the
    /// paper's mixing experiment (§III.C: the 0.5 and 0.7 sets of one model in one run).
    pub radii: Option<Vec<f64>>,
    /// Optional: the tiles' halo. Default 2R + 7S, the least the patch stage accepts;
    /// required with `radius = "auto"`, since the tiles are cut before R is measured from
    /// them (the patch stage then refuses a halo too small for the R it measured, naming
    /// the halo to set).
    pub halo: Option<f64>,
    /// Memory budget of every stage, e.g. "512MiB" (default: each stage's own). Taken
    /// before the stages' keys, so it is also the training budget.
    pub memory_budget: Option<ByteSize>,
}

/// One run: its datasets and every stage parameter.
#[derive(Debug, Clone)]
pub struct Run {
    /// The run's own keys.
    pub head: RunHead,
    /// The patch stage's parameters (with `radius`, or each of `radii`).
    pub patch: PatchParams,
    /// The training parameters (any key of `patchdict train`'s but `memory_budget`,
    /// which is the run's).
    pub train: TrainParams,
}

impl Run {
    /// The run's name.
    pub fn name(&self) -> &str {
        &self.head.name
    }

    /// The patch parameters for the `i`-th dataset of the run (its own radius under
    /// `radii`); an `auto` radius is resolved from its tiles by
    /// [`patches::resolve`](crate::patches::resolve).
    pub fn patch_params(&self, i: usize) -> PatchParams {
        let mut p = self.patch.clone();
        if let Some(r) = self.head.radii.as_ref().and_then(|v| v.get(i)) {
            p.radius = Radius::Value(*r);
        }
        p
    }

    /// The halo to tile the `i`-th dataset with: `halo` when given, else what its patch
    /// parameters need (2R + 7S, with a hair of slack for rounding). An error for an `auto`
    /// radius without `halo`, or a `halo` below what a radius given as a number needs.
    pub fn halo_for(&self, i: usize) -> std::result::Result<f64, ParamError> {
        let p = self.patch_params(i);
        let need = match p.radius {
            Radius::Auto => None,
            Radius::Value(_) => Some(p.check()?.required_halo()),
        };
        match (self.head.halo, need) {
            (Some(h), need) => {
                let h = non_negative("halo", h)?;
                match need {
                    Some(need) if h < need => Err(ParamError::new(
                        "halo",
                        h,
                        format!("at least 2R + 7S = {need} for radius {}", p.radius),
                    )),
                    _ => Ok(h),
                }
            }
            (None, Some(need)) => Ok(need * (1.0 + 1e-9)),
            (None, None) => Err(ParamError::new(
                "halo",
                "none",
                "a number with radius = \"auto\": the tiles are cut before R is measured \
                 from them, so give their halo (at least 2R + 7S ≈ 6.62 R for the R you \
                 expect; patches names the halo to set if it is too small)",
            )),
        }
    }

    /// The checked training parameters, with the run's memory budget when it has one.
    pub fn train_params(&self) -> std::result::Result<ValidTrainParams, ParamError> {
        let mut t = self.train.clone();
        if let Some(b) = self.head.memory_budget {
            t.memory_budget = b;
        }
        t.check()
    }
}

/// Deserialises the keys of `table` that `T` declares, naming the key at fault.
fn take<T: DeserializeOwned + Serialize + Default>(
    table: &mut toml::Table,
) -> std::result::Result<T, String> {
    let mut mine = toml::Table::new();
    for k in keys_of::<T>() {
        if let Some(v) = table.remove(&k) {
            mine.insert(k, v);
        }
    }
    T::deserialize(toml::Value::Table(mine.clone())).map_err(|e| {
        // serde does not say which member failed: find it by trying each alone.
        let at = mine.iter().find(|(k, v)| {
            let one: toml::Table = [((*k).clone(), (*v).clone())].into_iter().collect();
            T::deserialize(toml::Value::Table(one)).is_err()
        });
        let msg = e.to_string().trim_end().replace('\n', " ");
        match at {
            Some((k, v)) => format!("{k} = {v}: {msg}"),
            None => msg,
        }
    })
}

/// Parses and validates a config; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<Config> {
    let bad = |what: String| Error::Usage(format!("{origin}: {what}"));
    let raw: RawConfig =
        toml::from_str(text).map_err(|e| bad(e.to_string().trim_end().replace('\n', "\n  ")))?;
    let mut datasets = Vec::new();
    for (i, mut t) in raw.datasets.into_iter().enumerate() {
        let label = match t.get("name") {
            Some(toml::Value::String(n)) => format!("[[dataset]] \"{n}\""),
            _ => format!("[[dataset]] number {}", i + 1),
        };
        let mut one = || -> std::result::Result<Dataset, String> {
            let d: Dataset = take(&mut t)?;
            if let Some(k) = t.keys().next() {
                return Err(format!("unknown key {k:?}"));
            }
            Ok(d)
        };
        datasets.push(one().map_err(|e| bad(format!("{label}: {e}")))?);
    }
    let mut runs = Vec::new();
    for (i, mut t) in raw.runs.into_iter().enumerate() {
        let label = match t.get("name") {
            Some(toml::Value::String(n)) => format!("[[run]] \"{n}\""),
            _ => format!("[[run]] number {}", i + 1),
        };
        let mut one = || -> std::result::Result<Run, String> {
            let head: RunHead = take(&mut t)?;
            let patch: PatchParams = take(&mut t)?;
            let train: TrainParams = take(&mut t)?;
            if let Some(k) = t.keys().next() {
                return Err(format!("unknown key {k:?}"));
            }
            Ok(Run { head, patch, train })
        };
        runs.push(one().map_err(|e| bad(format!("{label}: {e}")))?);
    }
    let c = Config {
        work: raw.work,
        datasets,
        runs,
    };
    c.check(origin)?;
    Ok(c)
}

/// A parameter error in a config's words: `origin: [[run]] "a": grid = 128: expected …`.
fn param(origin: &str, at: &str, e: ParamError) -> Error {
    Error::Usage(format!("{origin}: {at}: {e}"))
}

impl Config {
    /// Validates every dataset and run, with each stage's own `check()`, before any work.
    pub fn check(&self, origin: &str) -> Result<()> {
        let bad = |what: String| Err(Error::Usage(format!("{origin}: {what}")));
        if self.runs.is_empty() {
            return bad("no [[run]]: add at least one".into());
        }
        let mut names = std::collections::HashSet::new();
        for d in &self.datasets {
            let at = format!("[[dataset]] \"{}\"", d.name);
            if d.name.is_empty()
                || d.name.starts_with('.')
                || d.name.contains(['/', '\\'])
                || !names.insert(&d.name)
            {
                return bad(format!(
                    "{at}: name: must be non-empty, unique, not start with '.' and have no slashes"
                ));
            }
            match (&d.generate, d.inputs.is_empty()) {
                (Some(_), false) => return bad(format!("{at}: give inputs or generate, not both")),
                (None, true) => return bad(format!("{at}: inputs: none given (or use generate)")),
                _ => {}
            }
            if let Some(g) = &d.generate {
                if !["terrain", "sphere", "bumpy-sphere"].contains(&g.kind.as_str()) {
                    return bad(format!(
                        "{at}: generate.kind: {:?}; expected terrain, sphere or bumpy-sphere",
                        g.kind
                    ));
                }
                if g.points == 0 || !(g.density > 0.0 && g.density.is_finite()) {
                    return bad(format!("{at}: generate: points and density must be > 0"));
                }
            }
            d.tile_params().check().map_err(|e| param(origin, &at, e))?;
        }
        let mut runs = std::collections::HashSet::new();
        for r in &self.runs {
            let h = &r.head;
            let at = format!("[[run]] \"{}\"", h.name);
            if h.name.is_empty()
                || h.name.starts_with('.')
                || h.name.contains(['/', '\\'])
                || h.name == "data"
                || !runs.insert(&h.name)
            {
                return bad(format!(
                    "{at}: name: must be non-empty, unique, not \"data\", not start with '.' and \
                     have no slashes"
                ));
            }
            if h.datasets.is_empty() {
                return bad(format!("{at}: datasets: none named"));
            }
            for d in &h.datasets {
                if !self.datasets.iter().any(|x| &x.name == d) {
                    return bad(format!("{at}: datasets: no dataset named {d:?}"));
                }
            }
            if let Some(radii) = &h.radii {
                if radii.len() != h.datasets.len() {
                    return bad(format!(
                        "{at}: radii: need one radius per dataset ({} datasets)",
                        h.datasets.len()
                    ));
                }
                if r.patch.seed_spacing.is_some() {
                    return bad(format!(
                        "{at}: seed_spacing: not with radii (it scales with each)"
                    ));
                }
            }
            for i in 0..h.datasets.len() {
                r.patch_params(i)
                    .check_rest()
                    .map_err(|e| param(origin, &at, e))?;
                r.halo_for(i).map_err(|e| param(origin, &at, e))?;
            }
            r.train_params().map_err(|e| param(origin, &at, e))?;
        }
        Ok(())
    }

    /// Checks that every listed input exists (relative paths against `base`), before any
    /// work.
    pub fn check_inputs(&self, base: &Path, origin: &str) -> Result<()> {
        for d in &self.datasets {
            for p in &d.inputs {
                let q = resolve(base, p);
                if !q.exists() {
                    return Err(Error::Usage(format!(
                        "{origin}: [[dataset]] \"{}\": inputs: {} does not exist",
                        d.name,
                        q.display()
                    )));
                }
            }
        }
        Ok(())
    }
}

/// `p` against `base` unless it is absolute.
pub(crate) fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}
