//! The synthetic world an aerial scan sees: smooth ground, buildings with sharp roof edges,
//! a few trees.
//!
//! Nothing is stored per tile: hills, buildings and trees live on hashed grids (see
//! [`Rng::for_key`]), so any cell can be recomputed from the seed and its index, and memory
//! stays constant whatever the tile size. Scan lines visit cells in order, so each layer
//! keeps only the cell it used last ([`CellMemo`]).

use crate::rng::Rng;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Height of the ground's mean level above the vertical datum, in metres.
const BASE_HEIGHT: f64 = 100.0;

/// Hills: one candidate per cell of this size (m); radius at most one cell, so a point only
/// feels the hills of its own cell and the eight around it.
const HILL_CELL: f64 = 200.0;
const HILL_PROBABILITY: f64 = 0.7;
const HILL_RADIUS: (f64, f64) = (80.0, 200.0);
/// Negative heights make hollows.
const HILL_HEIGHT: (f64, f64) = (-4.0, 10.0);

/// Buildings: at most one per cell, fully inside it (footprint radius + margin ≤ half cell).
const BUILDING_CELL: f64 = 60.0;
const BUILDING_PROBABILITY: f64 = 0.6;
const BUILDING_MARGIN: f64 = 3.0;
const BUILDING_HALF_LENGTH: (f64, f64) = (8.0, 20.0);
const BUILDING_HALF_WIDTH: (f64, f64) = (5.0, 12.0);
const EAVE_HEIGHT: (f64, f64) = (3.0, 12.0);
const GABLE_PROBABILITY: f64 = 0.5;
const RIDGE_HEIGHT: (f64, f64) = (1.5, 4.0);

/// Trees: at most one per cell; a tree cell lies inside one building cell (60 = 3 × 20), so a
/// tree only has to avoid that one building.
const TREE_CELL: f64 = 20.0;
const TREE_PROBABILITY: f64 = 0.5;
const CROWN_RADIUS: (f64, f64) = (2.0, 5.0);
const TREE_HEIGHT: (f64, f64) = (6.0, 16.0);
/// Share of pulses inside a crown's outline that hit leaves; the rest reach the ground.
const CROWN_HIT_PROBABILITY: f64 = 0.75;

/// ASPRS classes written to the points.
pub const CLASS_GROUND: u8 = 2;
pub const CLASS_VEGETATION: u8 = 5;
pub const CLASS_BUILDING: u8 = 6;

/// Layer tags for [`Rng::for_key`], so grids of different layers never share a stream.
const LAYER_HILL: i64 = 1;
const LAYER_BUILDING: i64 = 2;
const LAYER_TREE: i64 = 3;

/// Memoises the value of the last grid cell asked for.
#[derive(Debug)]
struct CellMemo<V> {
    key: Option<(i64, i64)>,
    value: V,
}

impl<V: Default> CellMemo<V> {
    fn new() -> Self {
        CellMemo {
            key: None,
            value: V::default(),
        }
    }

    fn get(&mut self, key: (i64, i64), make: impl FnOnce() -> V) -> &V {
        if self.key != Some(key) {
            self.value = make();
            self.key = Some(key);
        }
        &self.value
    }
}

/// The cell index of coordinate `v` on a grid of `size`.
///
/// `floor` by hand: on the baseline x86-64 target `f64::floor` is a libm call, and this runs
/// several times per point.
fn cell(v: f64, size: f64) -> i64 {
    let t = v / size;
    let i = t as i64;
    if (i as f64) > t {
        i - 1
    } else {
        i
    }
}

/// sin(x), to about 1e-11, from a Taylor polynomial after reduction to [−π/2, π/2].
///
/// The relief needs six sines per point; libm's are the largest cost of the whole tile, and
/// a polynomial of + and × also gives the same bits on every platform.
fn sin(x: f64) -> f64 {
    let k = x * (1.0 / TAU) + 0.5;
    let k = (k as i64 - i64::from((k as i64 as f64) > k)) as f64;
    let mut r = x - k * TAU;
    if r > FRAC_PI_2 {
        r = PI - r;
    } else if r < -FRAC_PI_2 {
        r = -PI - r;
    }
    let r2 = r * r;
    // Horner form of r − r³/3! + r⁵/5! − … − r¹⁵/15!.
    let mut p = -1.0 / 1_307_674_368_000.0;
    for c in [
        1.0 / 6_227_020_800.0,
        -1.0 / 39_916_800.0,
        1.0 / 362_880.0,
        -1.0 / 5040.0,
        1.0 / 120.0,
        -1.0 / 6.0,
        1.0,
    ] {
        p = p * r2 + c;
    }
    p * r
}

/// cos(x) = sin(x + π/2).
fn cos(x: f64) -> f64 {
    sin(x + FRAC_PI_2)
}

/// A smooth bump with compact support: h·(1 − d²/R²)³ inside radius R (C² at the rim).
#[derive(Clone, Copy, Debug)]
struct Hill {
    cx: f64,
    cy: f64,
    radius: f64,
    height: f64,
}

impl Hill {
    fn at(seed: u64, i: i64, j: i64) -> Option<Hill> {
        let mut rng = Rng::for_key(seed, &[LAYER_HILL, i, j]);
        if !rng.chance(HILL_PROBABILITY) {
            return None;
        }
        Some(Hill {
            cx: (i as f64 + rng.next_f64()) * HILL_CELL,
            cy: (j as f64 + rng.next_f64()) * HILL_CELL,
            radius: rng.uniform(HILL_RADIUS.0, HILL_RADIUS.1),
            height: rng.uniform(HILL_HEIGHT.0, HILL_HEIGHT.1),
        })
    }

    fn height_at(&self, x: f64, y: f64) -> f64 {
        let q = ((x - self.cx).powi(2) + (y - self.cy).powi(2)) / (self.radius * self.radius);
        if q >= 1.0 {
            0.0
        } else {
            self.height * (1.0 - q).powi(3)
        }
    }
}

/// The hills that can reach into one hill cell: those of the 3 × 3 cells around it.
type HillNeighbourhood = Vec<Hill>;

fn hill_neighbourhood(seed: u64, i: i64, j: i64) -> HillNeighbourhood {
    (-1..=1)
        .flat_map(|dj| (-1..=1).map(move |di| (i + di, j + dj)))
        .filter_map(|(ci, cj)| Hill::at(seed, ci, cj))
        .collect()
}

/// The ground: base level, relief and the hills that reach (x, y).
fn ground_height(relief: &Relief, hills: &[Hill], x: f64, y: f64) -> f64 {
    BASE_HEIGHT + relief.height_at(x, y) + hills.iter().map(|h| h.height_at(x, y)).sum::<f64>()
}

/// One plane wave of the relief: a sine along `dir`, modulated by a slower cosine across it.
#[derive(Clone, Copy, Debug)]
struct Wave {
    amplitude: f64,
    /// Angular wavenumbers (2π / wavelength) along and across the wave's direction.
    k_along: f64,
    k_across: f64,
    /// cos and sin of the direction, precomputed: this runs once per point.
    cos: f64,
    sin: f64,
    phase: f64,
}

impl Wave {
    fn height_at(&self, x: f64, y: f64) -> f64 {
        let along = x * self.cos + y * self.sin;
        let across = -x * self.sin + y * self.cos;
        self.amplitude * sin(self.k_along * along + self.phase) * cos(self.k_across * across)
    }
}

/// Long-wavelength rolling relief: three waves with seeded directions and phases.
#[derive(Clone, Debug)]
struct Relief {
    waves: [Wave; 3],
}

impl Relief {
    fn new(seed: u64) -> Self {
        let mut rng = Rng::for_key(seed, &[0]);
        let mut wave = |amplitude, wavelength: f64| {
            let dir = rng.uniform(0.0, PI);
            Wave {
                amplitude,
                k_along: TAU / wavelength,
                k_across: TAU / (1.7 * wavelength),
                cos: dir.cos(),
                sin: dir.sin(),
                phase: rng.uniform(0.0, TAU),
            }
        };
        Relief {
            waves: [wave(6.0, 900.0), wave(2.5, 310.0), wave(0.6, 75.0)],
        }
    }

    fn height_at(&self, x: f64, y: f64) -> f64 {
        self.waves.iter().map(|w| w.height_at(x, y)).sum()
    }
}

/// A rectangular building seen from above: a flat roof or a gable along its long axis.
#[derive(Clone, Copy, Debug)]
struct Building {
    cx: f64,
    cy: f64,
    cos: f64,
    sin: f64,
    half_length: f64,
    half_width: f64,
    /// Roof height at the eaves, absolute.
    eave_z: f64,
    /// Extra height at the ridge; 0 for a flat roof.
    ridge: f64,
    /// Roof material, as a mean intensity.
    reflectance: f64,
}

impl Building {
    fn at(seed: u64, i: i64, j: i64, ground: impl Fn(f64, f64) -> f64) -> Option<Building> {
        let mut rng = Rng::for_key(seed, &[LAYER_BUILDING, i, j]);
        if !rng.chance(BUILDING_PROBABILITY) {
            return None;
        }
        let half_length = rng.uniform(BUILDING_HALF_LENGTH.0, BUILDING_HALF_LENGTH.1);
        let half_width = rng.uniform(
            BUILDING_HALF_WIDTH.0,
            BUILDING_HALF_WIDTH.1.min(half_length),
        );
        let slack = BUILDING_CELL / 2.0 - half_length.hypot(half_width) - BUILDING_MARGIN;
        let cx = (i as f64 + 0.5) * BUILDING_CELL + rng.uniform(-slack, slack);
        let cy = (j as f64 + 0.5) * BUILDING_CELL + rng.uniform(-slack, slack);
        let angle = rng.uniform(0.0, PI);
        let eave_z = ground(cx, cy) + rng.uniform(EAVE_HEIGHT.0, EAVE_HEIGHT.1);
        let ridge = if rng.chance(GABLE_PROBABILITY) {
            rng.uniform(RIDGE_HEIGHT.0, RIDGE_HEIGHT.1)
        } else {
            0.0
        };
        Some(Building {
            cx,
            cy,
            cos: angle.cos(),
            sin: angle.sin(),
            half_length,
            half_width,
            eave_z,
            ridge,
            reflectance: rng.uniform(700.0, 1500.0),
        })
    }

    /// The roof height over (x, y), or `None` outside the footprint.
    fn roof_at(&self, x: f64, y: f64) -> Option<f64> {
        let (dx, dy) = (x - self.cx, y - self.cy);
        let u = dx * self.cos + dy * self.sin;
        let v = -dx * self.sin + dy * self.cos;
        if u.abs() > self.half_length || v.abs() > self.half_width {
            return None;
        }
        Some(self.eave_z + self.ridge * (1.0 - v.abs() / self.half_width))
    }

    fn radius(&self) -> f64 {
        self.half_length.hypot(self.half_width)
    }
}

/// A tree crown: a half ellipsoid over a disc, on a trunk.
#[derive(Clone, Copy, Debug)]
struct Tree {
    cx: f64,
    cy: f64,
    radius: f64,
    height: f64,
}

impl Tree {
    fn at(seed: u64, i: i64, j: i64, building: Option<&Building>) -> Option<Tree> {
        let mut rng = Rng::for_key(seed, &[LAYER_TREE, i, j]);
        if !rng.chance(TREE_PROBABILITY) {
            return None;
        }
        let radius = rng.uniform(CROWN_RADIUS.0, CROWN_RADIUS.1);
        let slack = TREE_CELL / 2.0 - radius;
        let cx = (i as f64 + 0.5) * TREE_CELL + rng.uniform(-slack, slack);
        let cy = (j as f64 + 0.5) * TREE_CELL + rng.uniform(-slack, slack);
        let height = rng.uniform(TREE_HEIGHT.0, TREE_HEIGHT.1);
        let clear =
            building.is_none_or(|b| (cx - b.cx).hypot(cy - b.cy) > b.radius() + radius + 1.0);
        clear.then_some(Tree {
            cx,
            cy,
            radius,
            height,
        })
    }

    /// Height of the crown above the ground at (x, y), or `None` outside its outline.
    fn crown_at(&self, x: f64, y: f64) -> Option<f64> {
        let q = ((x - self.cx).powi(2) + (y - self.cy).powi(2)) / (self.radius * self.radius);
        if q >= 1.0 {
            return None;
        }
        let depth = (0.6 * self.height).min(2.0 * self.radius);
        Some(self.height - depth + depth * (1.0 - q).sqrt())
    }
}

/// What one laser pulse hits: its height (before noise), class and mean intensity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub z: f64,
    pub class: u8,
    pub intensity: f64,
}

/// The world of one seed, with per-layer memos for scan-line order.
#[derive(Debug)]
pub struct Scene {
    seed: u64,
    relief: Relief,
    hills: CellMemo<HillNeighbourhood>,
    buildings: CellMemo<Option<Building>>,
    trees: CellMemo<Option<Tree>>,
}

impl Scene {
    pub fn new(seed: u64) -> Self {
        Scene {
            seed,
            relief: Relief::new(seed),
            hills: CellMemo::new(),
            buildings: CellMemo::new(),
            trees: CellMemo::new(),
        }
    }

    /// Ground height anywhere, without the memo (used once per building).
    fn ground_uncached(seed: u64, relief: &Relief, x: f64, y: f64) -> f64 {
        let hills = hill_neighbourhood(seed, cell(x, HILL_CELL), cell(y, HILL_CELL));
        ground_height(relief, &hills, x, y)
    }

    /// Ground height at (x, y) in tile coordinates (metres from the tile's corner).
    pub fn ground(&mut self, x: f64, y: f64) -> f64 {
        let seed = self.seed;
        let key = (cell(x, HILL_CELL), cell(y, HILL_CELL));
        let hills = self
            .hills
            .get(key, || hill_neighbourhood(seed, key.0, key.1));
        ground_height(&self.relief, hills, x, y)
    }

    /// The first surface a vertical pulse at (x, y) meets; `rng` decides gaps in crowns.
    pub fn hit(&mut self, x: f64, y: f64, rng: &mut Rng) -> Hit {
        let (seed, relief) = (self.seed, &self.relief);
        let bkey = (cell(x, BUILDING_CELL), cell(y, BUILDING_CELL));
        let building = *self.buildings.get(bkey, || {
            Building::at(seed, bkey.0, bkey.1, |x, y| {
                Scene::ground_uncached(seed, relief, x, y)
            })
        });
        if let Some(b) = building {
            if let Some(z) = b.roof_at(x, y) {
                return Hit {
                    z,
                    class: CLASS_BUILDING,
                    intensity: b.reflectance,
                };
            }
        }
        let tkey = (cell(x, TREE_CELL), cell(y, TREE_CELL));
        let tree = *self
            .trees
            .get(tkey, || Tree::at(seed, tkey.0, tkey.1, building.as_ref()));
        let ground = self.ground(x, y);
        match tree.and_then(|t| t.crown_at(x, y)) {
            Some(h) if rng.chance(CROWN_HIT_PROBABILITY) => Hit {
                z: ground + h,
                class: CLASS_VEGETATION,
                intensity: 180.0,
            },
            _ => Hit {
                z: ground,
                class: CLASS_GROUND,
                intensity: 450.0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_sine_matches_libm() {
        for k in -20_000..20_000 {
            let x = k as f64 * 0.0173;
            assert!((sin(x) - x.sin()).abs() < 1e-10, "sin {x}");
            assert!((cos(x) - x.cos()).abs() < 1e-10, "cos {x}");
        }
    }

    #[test]
    fn cell_is_floor() {
        for v in [-61.0, -60.0, -59.9, -0.1, 0.0, 0.1, 59.9, 60.0, 125.0] {
            assert_eq!(cell(v, 60.0), (v / 60.0_f64).floor() as i64, "{v}");
        }
    }

    #[test]
    fn scene_is_deterministic_and_has_all_classes() {
        let (mut a, mut b) = (Scene::new(1), Scene::new(1));
        let (mut ra, mut rb) = (Rng::new(1), Rng::new(1));
        let mut counts = [0usize; 3];
        for k in 0..40_000 {
            let (x, y) = ((k % 200) as f64 * 1.5, (k / 200) as f64 * 1.5);
            let (ha, hb) = (a.hit(x, y, &mut ra), b.hit(x, y, &mut rb));
            assert_eq!(ha, hb);
            assert!((50.0..150.0).contains(&ha.z), "z = {}", ha.z);
            let slot = match ha.class {
                CLASS_GROUND => 0,
                CLASS_VEGETATION => 1,
                CLASS_BUILDING => 2,
                c => panic!("class {c}"),
            };
            counts[slot] += 1;
        }
        assert!(counts.iter().all(|&c| c > 100), "{counts:?}");
    }

    #[test]
    fn memoised_ground_equals_direct_ground() {
        let mut scene = Scene::new(3);
        for k in 0..1000 {
            let (x, y) = (k as f64 * 3.7, (k % 37) as f64 * 11.0);
            let direct = Scene::ground_uncached(3, &scene.relief, x, y);
            assert_eq!(scene.ground(x, y), direct);
        }
    }

    #[test]
    fn largest_building_fits_its_cell() {
        let radius = BUILDING_HALF_LENGTH.1.hypot(BUILDING_HALF_WIDTH.1);
        assert!(BUILDING_CELL / 2.0 - radius - BUILDING_MARGIN >= 0.0);
        assert!(TREE_CELL / 2.0 - CROWN_RADIUS.1 >= 0.0);
    }

    #[test]
    fn roofs_have_sharp_edges() {
        // Find a building and check the step at its eaves.
        let relief = Relief::new(2);
        let ground = |x, y| Scene::ground_uncached(2, &relief, x, y);
        let b = (0..100)
            .find_map(|i| Building::at(2, i, 0, ground))
            .expect("some cell has a building");
        let inside = b.roof_at(b.cx, b.cy).unwrap();
        assert!(inside - ground(b.cx, b.cy) >= EAVE_HEIGHT.0);
        let edge = b.half_length - 1e-6;
        assert!(b
            .roof_at(b.cx + edge * b.cos, b.cy + edge * b.sin)
            .is_some());
        let out = b.half_length + 1e-6;
        assert!(b.roof_at(b.cx + out * b.cos, b.cy + out * b.sin).is_none());
    }
}
