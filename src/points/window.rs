//! A box to read (`--bounds xmin,ymin,xmax,ymax[,zmin,zmax]`, issue 15): the readers keep
//! only the points inside it, so a task can read its own tile and halo out of a shared
//! input. On LAS, LAZ and PLY it filters while streaming; every point is still decoded. On
//! COPC only the octree nodes meeting the box are decoded (`las/copc_stream.rs`).
//!
//! On LAS and LAZ the box is first put on the file's integer grid ([`Window::on_grid`]): a
//! point is kept when its stored integers lie between the box's bounds rounded to the grid
//! (half to even), which is laspy's rule for `CopcReader.query`, so both return the same
//! points even for a bound that falls between two grid steps.

use std::fmt;
use std::str::FromStr;

/// An axis-aligned box, bounds included (`min ≤ p ≤ max` on each axis); z unbounded when
/// only x and y are given. Serialised as its `--bounds` string (JSON has no infinity).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct Window {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

impl Window {
    /// Whether `(x, y, z)` is inside.
    #[inline]
    pub fn contains(&self, x: f64, y: f64, z: f64) -> bool {
        self.min[0] <= x
            && x <= self.max[0]
            && self.min[1] <= y
            && y <= self.max[1]
            && self.min[2] <= z
            && z <= self.max[2]
    }

    /// The box on a LAS grid (`coordinate = integer · scale + offset` per axis): each
    /// finite bound is rounded to the nearest grid integer (half to even, as numpy's
    /// `round`, which laspy uses) and mapped back with the decoder's own arithmetic. As
    /// that arithmetic is monotone, a decoded point is inside the result exactly when its
    /// integers lie between the rounded bounds. Infinite bounds (z of a 2D box) stay.
    pub fn on_grid(&self, scale: [f64; 3], offset: [f64; 3]) -> Window {
        let mut w = *self;
        for k in 0..3 {
            let (s, o) = (scale[k], offset[k]);
            let snap = |v: f64| {
                if !v.is_finite() {
                    return v;
                }
                // LAS coordinates are i32; a bound beyond their range keeps every point on
                // that side, as an unrounded one would.
                let i = ((v - o) / s)
                    .round_ties_even()
                    .clamp(f64::from(i32::MIN), f64::from(i32::MAX));
                i * s + o
            };
            let (a, b) = (snap(self.min[k]), snap(self.max[k]));
            // A negative scale reverses the order.
            w.min[k] = a.min(b);
            w.max[k] = a.max(b);
        }
        w
    }
}

impl FromStr for Window {
    type Err = String;

    /// `xmin,ymin,xmax,ymax` or `xmin,ymin,xmax,ymax,zmin,zmax`: finite numbers, each
    /// minimum at most its maximum.
    fn from_str(s: &str) -> Result<Window, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| {
                t.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("`{}` is not a number", t.trim()))
            })
            .collect::<Result<_, _>>()?;
        let (min, max) = match v.as_slice() {
            [x0, y0, x1, y1] => ([*x0, *y0, f64::NEG_INFINITY], [*x1, *y1, f64::INFINITY]),
            [x0, y0, x1, y1, z0, z1] => ([*x0, *y0, *z0], [*x1, *y1, *z1]),
            _ => {
                return Err(format!(
                    "expected 4 numbers (xmin,ymin,xmax,ymax) or 6 (…,zmin,zmax), got {}",
                    v.len()
                ))
            }
        };
        if v.iter().any(|x| !x.is_finite()) {
            return Err("expected finite numbers".into());
        }
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            if min[k] > max[k] {
                return Err(format!(
                    "{axis}min {} is greater than {axis}max {}",
                    min[k], max[k]
                ));
            }
        }
        Ok(Window { min, max })
    }
}

impl From<Window> for String {
    fn from(w: Window) -> String {
        w.to_string()
    }
}

impl TryFrom<String> for Window {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl fmt::Display for Window {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{}",
            self.min[0], self.min[1], self.max[0], self.max[1]
        )?;
        if self.min[2].is_finite() || self.max[2].is_finite() {
            write!(f, ",{},{}", self.min[2], self.max[2])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_the_grid_a_bound_rounds_half_to_even_like_laspy() {
        let w: Window = "0.0014,0.0015,0.0025,0.0026".parse().unwrap();
        let g = w.on_grid([0.001; 3], [0.0; 3]);
        // 1.4 → 1, 1.5 → 2 (even), 2.5 → 2 (even), 2.6 → 3; z stays unbounded.
        let decoded = |i: i32| f64::from(i) * 0.001 + 0.0;
        assert_eq!(g.min[0], decoded(1));
        assert_eq!(g.min[1], decoded(2));
        assert_eq!(g.max[0], decoded(2));
        assert_eq!(g.max[1], decoded(3));
        assert!(g.min[2] == f64::NEG_INFINITY && g.max[2] == f64::INFINITY);
        // Integers 1 and 2 are in x, 2 and 3 in y: exactly those decoded points.
        for i in -1..5 {
            let x = decoded(i);
            assert_eq!(g.contains(x, decoded(2), 0.0), (1..=2).contains(&i), "{i}");
            assert_eq!(g.contains(decoded(2), x, 0.0), (2..=3).contains(&i), "{i}");
        }
        // An offset grid, a negative scale and a bound beyond the i32 range.
        let w: Window = "-1e12,10,1e12,20".parse().unwrap();
        let g = w.on_grid([0.01, -0.5, 1.0], [5.0, 100.0, 0.0]);
        assert_eq!(g.min[0], f64::from(i32::MIN) * 0.01 + 5.0);
        assert_eq!((g.min[1], g.max[1]), (10.0, 20.0));
    }

    #[test]
    fn four_or_six_finite_ordered_numbers() {
        let w: Window = "0,1,2,3".parse().unwrap();
        assert!(w.contains(0.0, 3.0, -1e300) && !w.contains(2.1, 1.0, 0.0));
        assert_eq!(w.to_string(), "0,1,2,3");
        let w: Window = " 0, 1, 2, 3, -5, 5".parse().unwrap();
        assert!(w.contains(1.0, 2.0, 5.0) && !w.contains(1.0, 2.0, 5.5));
        assert_eq!(w.to_string(), "0,1,2,3,-5,5");
        for (bad, why) in [
            ("1,2,3", "got 3"),
            ("1,2,3,4,5", "got 5"),
            ("2,0,1,1", "xmin 2 is greater than xmax 1"),
            ("0,0,1,1,3,2", "zmin 3 is greater than zmax 2"),
            ("0,a,1,1", "`a` is not a number"),
            ("0,0,inf,1", "finite"),
            ("", "not a number"),
        ] {
            let e = bad.parse::<Window>().unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }
}
