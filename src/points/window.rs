//! A box to read (`--bounds xmin,ymin,xmax,ymax[,zmin,zmax]`, issue 15): the readers keep
//! only the points inside it, so a task can read its own tile and halo out of a shared
//! input. On LAS, LAZ and PLY it filters while streaming; every point is still decoded.

use std::fmt;
use std::str::FromStr;

/// An axis-aligned box, bounds included (`min ≤ p ≤ max` on each axis); z unbounded when
/// only x and y are given.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
