//! The patch stage's parameters (paper §II.A–B), declared once: the command line, the
//! `[[run]]` tables of `patchdict run` and the library all use [`PatchParams`], and
//! [`PatchParams::check`] turns it into the [`ValidPatchParams`] that the stage runs on and
//! that `_manifest.json` records.

use crate::params::{at_least, non_negative, positive, within, ByteSize, ParamError};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Rounds of the seed rule (see [`super::extract::seeds`]): its reach is
/// (2·rounds − 1)·S.
pub const SEED_ROUNDS: usize = 4;
/// The default RBF grid size G (the paper's 16×16).
pub const DEFAULT_GRID: usize = 16;
/// The largest grid size the fit supports.
pub const MAX_GRID: usize = 64;
/// The most rotated copies per patch (one a degree).
pub const MAX_ROTATIONS: usize = 360;
/// The default number of neighbours for PCA normals.
pub const DEFAULT_KNN: usize = 16;
/// The fewest neighbours a PCA normal can use.
pub const MIN_KNN: usize = 3;
/// The default ridge λ of the RBF fit.
pub const DEFAULT_LAMBDA: f64 = 1e-3;
/// The default thin-plate weight κ of the RBF fit (see [`super::fit::Fitter`]): μ = κ·N/π
/// in units of R. Measured with `benches/signals.py` (G = 16, W = Δ, the energy over the
/// square of centres, heights from the support's mean plane): the median sphere cap's
/// surface correlates with its paraboloid 0.987–0.991 over r = 0.3 / 0.5 / 0.7 at 4e-5,
/// 0.956–0.963 at 4e-4 and 0.940–0.949 at 1e-3 (the energy flattens bowls). Clean surfaces
/// want little smoothing; noisy aerial scans more (`configs/demo.toml` uses 1e-3 for its
/// 4 cm ranging noise). 4e-5 is the default because it keeps bowls.
pub const DEFAULT_SMOOTHNESS: f64 = 4e-5;
/// The default fewest support points a written patch has: a quadric (6 parameters) with
/// margin, and one point per grid row at G = 16.
pub const DEFAULT_MIN_POINTS: usize = 16;
/// The default rows per shard.
pub const DEFAULT_SHARD_ROWS: u64 = 1_000_000;
/// The default seed spacing as a fraction of R, calibrated on the paper's Experiment A
/// (§III.A, 5,500-point unit sphere): with our seed rule it gives the paper's 196/74/38
/// patches for R = 0.3/0.5/0.7 exactly (0.7 gave 175/69/34).
/// `datasets-tools/tests/paper_counts.rs` asserts the issue's ±12%.
pub const DEFAULT_SPACING: f64 = 0.66;
/// The default memory budget of the patch stage.
pub const DEFAULT_BUDGET: ByteSize = ByteSize::mib(1024);

/// Where normals come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum NormalSource {
    /// The input's where present (non-zero), PCA elsewhere.
    #[default]
    Auto,
    /// The input's only; a point without one is an error.
    Input,
    /// PCA always.
    Pca,
}

impl FromStr for NormalSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(NormalSource::Auto),
            "input" => Ok(NormalSource::Input),
            "pca" => Ok(NormalSource::Pca),
            _ => Err(format!("{s:?}: expected auto, input or pca")),
        }
    }
}

impl fmt::Display for NormalSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NormalSource::Auto => "auto",
            NormalSource::Input => "input",
            NormalSource::Pca => "pca",
        })
    }
}

/// Which points a patch's surface is fitted from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Support {
    /// Every point within R of the seed (the bounding sphere, paper §II.A): the surface is
    /// constrained across the whole disc.
    #[default]
    Ball,
    /// Only the patch's own points (those whose nearest seed it is): the disc is covered
    /// only near the seed (seed spacing 0.66 R).
    Cell,
}

impl FromStr for Support {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ball" => Ok(Support::Ball),
            "cell" => Ok(Support::Cell),
            _ => Err(format!("{s:?}: expected ball or cell")),
        }
    }
}

impl fmt::Display for Support {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Support::Ball => "ball",
            Support::Cell => "cell",
        })
    }
}

/// How estimated normals are oriented, as asked.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum OrientChoice {
    /// `up` for xy tilings, `outward` for xyz.
    #[default]
    Auto,
    /// +z.
    Up,
    /// Away from the input's centroid.
    Outward,
    /// Towards a point.
    Viewpoint([f64; 3]),
}

impl FromStr for OrientChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: expected auto, up, outward or viewpoint:X,Y,Z");
        Ok(match s {
            "auto" => OrientChoice::Auto,
            "up" => OrientChoice::Up,
            "outward" => OrientChoice::Outward,
            v => {
                let rest = v.strip_prefix("viewpoint:").ok_or_else(bad)?;
                let c: Vec<f64> = rest
                    .split(',')
                    .map(|x| x.trim().parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad())?;
                if c.len() != 3 || !c.iter().all(|x| x.is_finite()) {
                    return Err(bad());
                }
                OrientChoice::Viewpoint([c[0], c[1], c[2]])
            }
        })
    }
}

impl fmt::Display for OrientChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OrientChoice::Auto => f.write_str("auto"),
            OrientChoice::Up => f.write_str("up"),
            OrientChoice::Outward => f.write_str("outward"),
            OrientChoice::Viewpoint(v) => write!(f, "viewpoint:{},{},{}", v[0], v[1], v[2]),
        }
    }
}

macro_rules! string_conversions {
    ($($t:ty),*) => {$(
        impl From<$t> for String {
            fn from(v: $t) -> String {
                v.to_string()
            }
        }
        impl TryFrom<String> for $t {
            type Error = String;
            fn try_from(s: String) -> Result<Self, String> {
                s.parse()
            }
        }
    )*};
}
string_conversions!(NormalSource, OrientChoice, Support);

/// What `patchdict patches` is asked to do: every parameter that changes its output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default)]
pub struct PatchParams {
    /// Patch radius R, in the tiles' units (normalised ones after --normalize unit).
    #[arg(long)]
    pub radius: f64,
    /// RBF grid size G: each patch's signal has G×G coefficients.
    #[arg(long, default_value_t = DEFAULT_GRID)]
    pub grid: usize,
    /// Rotated copies per patch, 360°/N apart about the normal (the paper uses 36).
    #[arg(long, default_value_t = 1)]
    pub rotations: usize,
    /// Minimum distance between seeds. Default: 0.66 R (calibrated to the paper's counts).
    #[arg(long)]
    pub seed_spacing: Option<f64>,
    /// auto: the input's normals where present, PCA elsewhere. input: only the input's.
    /// pca: always estimate.
    #[arg(long, default_value_t = NormalSource::Auto)]
    pub normals: NormalSource,
    /// Neighbours for PCA normals.
    #[arg(long, default_value_t = DEFAULT_KNN)]
    pub knn: usize,
    /// Orientation of estimated normals: auto (up for xy tilings, outward for xyz), up,
    /// outward (away from the input's centroid), or viewpoint:X,Y,Z.
    #[arg(long, default_value_t = OrientChoice::Auto)]
    pub orient: OrientChoice,
    /// Gaussian RBF width W. Default: the grid spacing 2R/(G−1).
    #[arg(long)]
    pub rbf_width: Option<f64>,
    /// Which points the surface is fitted from. ball: every point within R of the seed
    /// (the whole disc). cell: only the patch's own points (nearest-seed membership, which
    /// always defines the patch and its point_count).
    #[arg(long, default_value_t = Support::Ball)]
    pub support: Support,
    /// Patches whose support has fewer points are not written (counted in the manifest).
    #[arg(long, default_value_t = DEFAULT_MIN_POINTS)]
    pub min_points: usize,
    /// Thin-plate smoothness κ: the fit adds κ·N/π times the surface's bending energy over
    /// the disc (u, v in units of R; N support points), a scale-free weight. 0: ridge only.
    #[arg(long, default_value_t = DEFAULT_SMOOTHNESS)]
    pub smoothness: f64,
    /// Ridge λ of the least-squares fit (ΦᵀΦ + μT + λI)c = Φᵀh.
    #[arg(long, default_value_t = DEFAULT_LAMBDA)]
    pub lambda: f64,
    /// Rows per shard; shards close at a tile boundary once they reach it.
    #[arg(long, default_value_t = DEFAULT_SHARD_ROWS)]
    pub shard_rows: u64,
}

impl Default for PatchParams {
    /// The defaults, with no radius (R has none: [`PatchParams::check`] asks for one).
    fn default() -> Self {
        PatchParams {
            radius: 0.0,
            grid: DEFAULT_GRID,
            rotations: 1,
            seed_spacing: None,
            normals: NormalSource::Auto,
            knn: DEFAULT_KNN,
            orient: OrientChoice::Auto,
            rbf_width: None,
            support: Support::Ball,
            min_points: DEFAULT_MIN_POINTS,
            smoothness: DEFAULT_SMOOTHNESS,
            lambda: DEFAULT_LAMBDA,
            shard_rows: DEFAULT_SHARD_ROWS,
        }
    }
}

/// Checked patch parameters, with the derived ones resolved: what `_manifest.json`
/// records (its member names and order are part of that file's format).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidPatchParams {
    /// R.
    pub radius: f64,
    /// G.
    pub grid: usize,
    /// Rotations.
    pub rotations: usize,
    /// S.
    pub seed_spacing: f64,
    /// The seed rule's reach D = (2·rounds − 1)·S.
    pub seed_reach: f64,
    /// Where normals come from.
    pub normals: NormalSource,
    /// k.
    pub knn: usize,
    /// The orientation asked for (`auto` is resolved per tiling when the stage runs).
    pub orient: OrientChoice,
    /// W.
    pub rbf_width: f64,
    /// The fit's support.
    pub support: Support,
    /// The fewest support points of a written patch.
    pub min_points: usize,
    /// κ: the thin-plate weight is μ = κ·N/π.
    pub smoothness: f64,
    /// λ.
    pub lambda: f64,
    /// Rows per shard.
    pub shard_rows: u64,
}

impl ValidPatchParams {
    /// The halo a tiling needs for these patches: 2R (a point within R of a core seed needs
    /// every seed within R of itself) plus the seed rule's reach.
    pub fn required_halo(&self) -> f64 {
        2.0 * self.radius + self.seed_reach
    }
}

impl PatchParams {
    /// The seed spacing S these parameters give: `seed_spacing`, else 0.66 R.
    pub fn spacing(&self) -> f64 {
        self.seed_spacing.unwrap_or(DEFAULT_SPACING * self.radius)
    }

    /// Validates every parameter and resolves the derived ones (S, the seed reach, W).
    pub fn check(&self) -> Result<ValidPatchParams, ParamError> {
        let r = positive("radius", self.radius)?;
        let grid = within("grid", self.grid, 2, MAX_GRID)?;
        let rotations = within("rotations", self.rotations, 1, MAX_ROTATIONS)?;
        let knn = at_least("knn", self.knn, MIN_KNN)?;
        let lambda = positive("lambda", self.lambda)?;
        let min_points = at_least("min_points", self.min_points, 1)?;
        non_negative("smoothness", self.smoothness)?;
        at_least("shard_rows", self.shard_rows, 1)?;
        let s = positive("seed_spacing", self.spacing())?;
        let w = positive(
            "rbf_width",
            self.rbf_width.unwrap_or(2.0 * r / (grid - 1) as f64),
        )?;
        // The fit and the seed rule work with squared distances.
        for (key, v) in [("radius", r), ("seed_spacing", s), ("rbf_width", w)] {
            if !(v * v).is_normal() {
                return Err(ParamError::new(
                    key,
                    v,
                    "a number whose square is a normal f64 (between about 1e-154 and 1e154)",
                ));
            }
        }
        Ok(ValidPatchParams {
            radius: r,
            grid,
            rotations,
            seed_spacing: s,
            seed_reach: (2 * SEED_ROUNDS - 1) as f64 * s,
            normals: self.normals,
            knn,
            orient: self.orient,
            rbf_width: w,
            support: self.support,
            min_points,
            smoothness: self.smoothness,
            lambda,
            shard_rows: self.shard_rows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_radius(r: f64) -> PatchParams {
        PatchParams {
            radius: r,
            ..Default::default()
        }
    }

    #[test]
    fn defaults_check_and_resolve() {
        let v = with_radius(0.5).check().unwrap();
        assert_eq!(v.grid, DEFAULT_GRID);
        assert!((v.seed_spacing - 0.33).abs() < 1e-12);
        assert!((v.rbf_width - 1.0 / 15.0).abs() < 1e-12);
        assert!((v.required_halo() - (1.0 + 7.0 * 0.33)).abs() < 1e-12);
    }

    #[test]
    fn every_bound_is_checked_and_named() {
        let cases: [(PatchParams, &str); 7] = [
            (with_radius(0.0), "radius"),
            (
                PatchParams {
                    grid: 128,
                    ..with_radius(1.0)
                },
                "grid",
            ),
            (
                PatchParams {
                    rotations: 400,
                    ..with_radius(1.0)
                },
                "rotations",
            ),
            (
                PatchParams {
                    knn: 2,
                    ..with_radius(1.0)
                },
                "knn",
            ),
            (
                PatchParams {
                    lambda: 0.0,
                    ..with_radius(1.0)
                },
                "lambda",
            ),
            (
                PatchParams {
                    shard_rows: 0,
                    ..with_radius(1.0)
                },
                "shard_rows",
            ),
            (
                PatchParams {
                    seed_spacing: Some(-1.0),
                    ..with_radius(1.0)
                },
                "seed_spacing",
            ),
        ];
        for (p, key) in cases {
            assert_eq!(p.check().unwrap_err().key, key);
        }
        assert_eq!(with_radius(1e-200).check().unwrap_err().key, "radius");
    }

    #[test]
    fn enums_round_trip_through_text() {
        for s in ["auto", "up", "outward", "viewpoint:1,2.5,-3"] {
            assert_eq!(s.parse::<OrientChoice>().unwrap().to_string(), s);
        }
        for s in ["ball", "cell"] {
            assert_eq!(s.parse::<Support>().unwrap().to_string(), s);
        }
        for s in ["auto", "input", "pca"] {
            assert_eq!(s.parse::<NormalSource>().unwrap().to_string(), s);
        }
        assert!("viewpoint:1,2".parse::<OrientChoice>().is_err());
        assert!("sideways".parse::<OrientChoice>().is_err());
        assert!("guess".parse::<NormalSource>().is_err());
    }
}
