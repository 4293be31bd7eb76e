//! The patch stage's parameters (paper §II.A–B), declared once: the command line, the
//! `[[run]]` tables of `patchdict run` and the library all use [`PatchParams`], and
//! [`PatchParams::check`] turns it into the [`ValidPatchParams`] that the stage runs on and
//! that `_manifest.json` records.
//!
//! `--radius auto` is the one parameter that needs the data: R is measured from the tiles'
//! density ([`super::auto`]), so it is resolved in two steps: [`PatchParams::check_rest`]
//! validates everything else before any work, and [`PatchParams::check_auto`] takes the
//! measured R once the tiles are known ([`super::resolve`] does both).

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
/// The default ridge λ of the RBF fit (see [`super::fit::Fitter`]): the fit adds
/// (N/π)·λ‖c‖², so 1e-4 is the 1e-3 of an unscaled ridge at the median support of 31 points
/// (R = 1 m on a 10 pts/m² scan).
pub const DEFAULT_LAMBDA: f64 = 1e-4;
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
/// The default rows per shard (about: shards are fixed groups of tiles). A shard is also
/// the unit of work of a distributed patch stage, so this sets how many tasks a scan gives:
/// 100k rows (about 110 MB of Parquet, in the range the readers prefer) make a 10M-point
/// terrain at R = 2 four groups, one per tile, where 1M rows made one group for all.
pub const DEFAULT_SHARD_ROWS: u64 = 100_000;
/// The default seed spacing as a fraction of R, calibrated on the paper's Experiment A
/// (§III.A, 5,500-point unit sphere): with our seed rule it gives the paper's 196/74/38
/// patches for R = 0.3/0.5/0.7 exactly (0.7 gave 175/69/34).
/// `datasets-tools/tests/paper_counts.rs` asserts the issue's ±12%.
pub const DEFAULT_SPACING: f64 = 0.66;
/// The default memory budget of the patch stage.
pub const DEFAULT_BUDGET: ByteSize = ByteSize::mib(1024);

/// The support the median patch holds under `--radius auto`, as a multiple of
/// `--min-points`: the same multiple the sparse-support warning suggests a radius for
/// ([`super::SUGGESTED_SUPPORT`]), so that `auto` picks what the warning would suggest, and a
/// larger `--min-points` raises the target with it. 64 points at the default minimum of 16.
pub const AUTO_SUPPORT_PER_MIN: usize = 4;
/// Core points, then seeds, sampled to measure the density under `--radius auto`: the
/// median of this many k-th-neighbour distances has a relative standard error of about
/// 1/√4096 ≈ 1.6% (support, as R², about 3%).
pub const AUTO_SAMPLES: u64 = 4096;

/// Patch radius R: a number, or `auto` (chosen from the tiles' density, see
/// [`super::auto`]). Written `2.5` or `auto` on the command line; `radius = 2.5` or
/// `radius = "auto"` in a config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Radius {
    /// R such that the median patch's support holds about
    /// [`AUTO_SUPPORT_PER_MIN`] × `min_points` points.
    Auto,
    /// R in the tiles' units.
    Value(f64),
}

impl Default for Radius {
    /// No radius: [`PatchParams::check`] asks for one.
    fn default() -> Self {
        Radius::Value(0.0)
    }
}

impl From<f64> for Radius {
    fn from(r: f64) -> Self {
        Radius::Value(r)
    }
}

impl FromStr for Radius {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "auto" => Ok(Radius::Auto),
            v => v
                .parse::<f64>()
                .map(Radius::Value)
                .map_err(|_| format!("{s:?}: expected a number or auto")),
        }
    }
}

impl fmt::Display for Radius {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Radius::Auto => f.write_str("auto"),
            Radius::Value(r) => write!(f, "{r}"),
        }
    }
}

// A number stays a number in TOML and JSON (`radius = 2.5`, as before `auto` existed);
// only `auto` is a string.
impl Serialize for Radius {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Radius::Auto => s.serialize_str("auto"),
            Radius::Value(r) => s.serialize_f64(*r),
        }
    }
}

impl<'de> Deserialize<'de> for Radius {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Radius;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number or \"auto\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Radius, E> {
                Ok(Radius::Value(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Radius, E> {
                Ok(Radius::Value(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Radius, E> {
                Ok(Radius::Value(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Radius, E> {
                if v == "auto" {
                    Ok(Radius::Auto)
                } else {
                    Err(E::custom(format!("{v:?}: expected a number or \"auto\"")))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// How `--radius auto` chose R: recorded in [`ValidPatchParams::radius_auto`] (and so in
/// `_manifest.json`, where a resume with `auto` must find the same), and printed. See
/// [`super::auto::measure`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AutoRadius {
    /// The support the median patch aims at: R is the median distance from a sampled seed
    /// to its `target`-th nearest point (the seed itself the first).
    pub target: usize,
    /// Core points sampled for the first estimate.
    pub points: u64,
    /// The first estimate R₀ (3 significant digits), whose seed spacing picked the seeds.
    pub first: f64,
    /// Core seeds measured (0 when the halo was too small to pick them).
    pub seeds: u64,
}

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
    /// Patch radius R, in the tiles' units (normalised ones after --normalize unit), or
    /// auto: R is measured from the tiles so that the median patch's support holds about
    /// 4 × --min-points points (64 by default): the median distance from a seed to its
    /// 64th nearest point, over up to 4096 seeds, to 3 significant digits. The tiles' halo
    /// must then be at least 2R + 7S for that R.
    #[arg(long)]
    pub radius: Radius,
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
    /// the square of centres (u, v in units of R; N support points), a scale-free weight.
    /// 0: ridge only.
    #[arg(long, default_value_t = DEFAULT_SMOOTHNESS)]
    pub smoothness: f64,
    /// Ridge λ of the fit: it adds (N/π)·λ‖c‖², scale-free like the smoothness, and holds
    /// the affine surfaces where no point constrains them.
    #[arg(long, default_value_t = DEFAULT_LAMBDA)]
    pub lambda: f64,
    /// About this many rows a shard: a shard is a fixed group of consecutive tiles, closed
    /// at the tile where its core points reach the points that an estimate from the tiles
    /// manifest (area and seed spacing) says give this many rows.
    #[arg(long, default_value_t = DEFAULT_SHARD_ROWS)]
    pub shard_rows: u64,
}

impl Default for PatchParams {
    /// The defaults, with no radius (R has none: [`PatchParams::check`] asks for one).
    fn default() -> Self {
        PatchParams {
            radius: Radius::default(),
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
    /// How `--radius auto` chose R; absent for a radius given as a number (so the
    /// manifests of those runs are what they were before `auto`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_auto: Option<AutoRadius>,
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
    /// λ: the ridge's weight is λ·N/π.
    pub lambda: f64,
    /// About this many rows a shard (the shard plan's target: [`super::plan`](mod@super::plan)).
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
    /// The seed spacing S these parameters give at radius `r`: `seed_spacing`, else 0.66 R.
    pub fn spacing(&self, r: f64) -> f64 {
        self.seed_spacing.unwrap_or(DEFAULT_SPACING * r)
    }

    /// The support `--radius auto` aims the median patch at:
    /// [`AUTO_SUPPORT_PER_MIN`] × `min_points`.
    pub fn auto_target(&self) -> usize {
        AUTO_SUPPORT_PER_MIN.saturating_mul(self.min_points)
    }

    /// Validates every parameter and resolves the derived ones (S, the seed reach, W), for
    /// a radius given as a number. `auto` is refused here: it needs the tiles, see
    /// [`super::resolve`] (or [`PatchParams::check_rest`] and [`PatchParams::check_auto`]).
    pub fn check(&self) -> Result<ValidPatchParams, ParamError> {
        match self.radius {
            Radius::Value(r) => self.check_at(r, None),
            Radius::Auto => Err(ParamError::new(
                "radius",
                "auto",
                "a number here: auto is measured from the tiles (patches::resolve)",
            )),
        }
    }

    /// Validates every parameter but an `auto` radius's value, which only the tiles give:
    /// what can be refused before any work. For a number it is [`PatchParams::check`].
    pub fn check_rest(&self) -> Result<(), ParamError> {
        match self.radius {
            Radius::Value(r) => self.check_at(r, None).map(|_| ()),
            // Any positive R checks the rest; the measured one is checked again.
            Radius::Auto => self.check_at(1.0, None).map(|_| ()),
        }
    }

    /// [`PatchParams::check`] with R measured by `--radius auto`.
    pub fn check_auto(&self, r: f64, how: AutoRadius) -> Result<ValidPatchParams, ParamError> {
        self.check_at(r, Some(how))
    }

    fn check_at(
        &self,
        r: f64,
        radius_auto: Option<AutoRadius>,
    ) -> Result<ValidPatchParams, ParamError> {
        let r = positive("radius", r)?;
        let grid = within("grid", self.grid, 2, MAX_GRID)?;
        let rotations = within("rotations", self.rotations, 1, MAX_ROTATIONS)?;
        let knn = at_least("knn", self.knn, MIN_KNN)?;
        let lambda = positive("lambda", self.lambda)?;
        let min_points = at_least("min_points", self.min_points, 1)?;
        non_negative("smoothness", self.smoothness)?;
        at_least("shard_rows", self.shard_rows, 1)?;
        let s = positive("seed_spacing", self.spacing(r))?;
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
            radius_auto,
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
            radius: Radius::Value(r),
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
        for s in ["auto", "2.5", "10"] {
            assert_eq!(s.parse::<Radius>().unwrap().to_string(), s);
        }
        assert!("big".parse::<Radius>().is_err());
    }

    #[test]
    fn radius_is_a_number_or_auto_in_toml_and_json() {
        #[derive(Deserialize, Serialize)]
        struct T {
            radius: Radius,
        }
        let t = |text: &str| toml::from_str::<T>(text).map(|t| t.radius);
        assert_eq!(t("radius = 2.5").unwrap(), Radius::Value(2.5));
        assert_eq!(t("radius = 3").unwrap(), Radius::Value(3.0));
        assert_eq!(t("radius = \"auto\"").unwrap(), Radius::Auto);
        assert!(t("radius = \"big\"").is_err());
        let json = |r| serde_json::to_string(&T { radius: r }).unwrap();
        assert_eq!(json(Radius::Value(2.5)), r#"{"radius":2.5}"#);
        assert_eq!(json(Radius::Auto), r#"{"radius":"auto"}"#);
    }

    #[test]
    fn auto_checks_the_rest_first_and_records_how() {
        let auto = PatchParams {
            radius: Radius::Auto,
            ..Default::default()
        };
        assert_eq!(auto.check().unwrap_err().key, "radius");
        assert!(auto.check_rest().is_ok());
        let bad = PatchParams {
            grid: 1,
            ..auto.clone()
        };
        assert_eq!(bad.check_rest().unwrap_err().key, "grid");
        assert_eq!(auto.auto_target(), 64);
        let how = AutoRadius {
            target: 64,
            points: 10,
            first: 1.9,
            seeds: 5,
        };
        let v = auto.check_auto(2.0, how).unwrap();
        assert_eq!((v.radius, v.radius_auto), (2.0, Some(how)));
        assert!((v.seed_spacing - 1.32).abs() < 1e-12);
        // A number's manifest has no radius_auto member at all.
        let plain = serde_json::to_value(with_radius(2.0).check().unwrap()).unwrap();
        assert!(plain.get("radius_auto").is_none());
    }
}
