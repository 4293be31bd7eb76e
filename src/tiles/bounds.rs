//! Pass 1: the inputs' bounds (from headers where usable, else by reading the points), the
//! `--normalize unit` transform and the automatic tile size, then the checks that refuse a
//! grid that would explode.

use super::grid::{auto_tile_size, Mode};
use super::inputs::Input;
use super::manifest::{Fingerprint, Normalize, Params};
use super::{ValidTileParams, MAX_HALO_RATIO, MAX_TILES};
use crate::error::{Error, Result};
use crate::params::{num, ParamError};
use crate::points::window::Window;
use crate::points::{open_with, Bounds, PointChunk, ReadOptions};
use crate::progress::{Observer, Phase};
use std::path::Path;

/// Refuses grids that would explode: a halo many times the tile size (each point copied
/// into (2·ratio+1)^dims tiles), more than [`MAX_TILES`] tiles over the bounds, a tile
/// size below what f64 resolves at these coordinates, or edges that overflow.
pub(super) fn check_grid(p: &Params) -> Result<()> {
    let dims = p.mode.dims();
    if p.halo > MAX_HALO_RATIO * p.tile_size {
        return Err(Error::Param(ParamError::new(
            "halo",
            num(p.halo),
            format!(
                "at most {MAX_HALO_RATIO} times the tile size {} (else every point is copied into hundreds of tiles): use a larger tile size",
                p.tile_size
            ),
        )));
    }
    let magnitude = (0..dims)
        .map(|a| p.origin[a].abs().max(p.max[a].abs()))
        .fold(1e-300, f64::max);
    if p.tile_size < magnitude * 1e-9 {
        return Err(Error::Param(ParamError::new(
            "tile_size",
            num(p.tile_size),
            format!("at least 1e-9 times the coordinates' magnitude {magnitude:e} (f64's useful resolution there)"),
        )));
    }
    let mut tiles = 1f64;
    for a in 0..dims {
        let n = ((p.max[a] - p.origin[a]) / p.tile_size).floor() + 1.0;
        let far = p.origin[a] + (n + 2.0 + MAX_HALO_RATIO) * p.tile_size;
        if !far.is_finite() || !n.is_finite() {
            return Err(Error::Param(ParamError::new(
                "tile_size",
                num(p.tile_size),
                format!("a size whose tile edges do not overflow at coordinates of magnitude {magnitude:e}"),
            )));
        }
        tiles *= n;
    }
    if tiles > MAX_TILES {
        return Err(Error::Param(ParamError::new(
            "tile_size",
            num(p.tile_size),
            format!(
                "a size giving at most {MAX_TILES} tiles over the inputs' bounds, not {tiles:.0}"
            ),
        )));
    }
    Ok(())
}

/// Pass 1: the bounds, then the grid parameters. Points read for bounds are reported as
/// [`Phase::TileBounds`] (only when some input needs reading).
pub(super) fn plan_grid(
    params: &ValidTileParams,
    mode: Mode,
    crs: Option<String>,
    inputs: &[Input],
    observer: &dyn Observer,
) -> Result<Params> {
    // With a window, every input is read through it: the header's box and count describe
    // the whole file.
    let window = params.bounds.as_ref();
    let usable = |b: &Option<Bounds>| {
        window.is_none()
            && b.as_ref().is_some_and(|b| {
                (0..3).all(|a| b.min[a].is_finite() && b.max[a].is_finite() && b.min[a] <= b.max[a])
            })
    };
    let to_read = inputs
        .iter()
        .filter(|i| !usable(&i.bounds) && i.points > 0)
        .fold(0u64, |a, i| a.saturating_add(i.points));
    if to_read > 0 {
        observer.begin(Phase::TileBounds, to_read);
        observer.position(Phase::TileBounds, 0);
    }
    let mut all = Bounds::empty();
    let mut points = 0u64;
    for i in inputs {
        if i.points == 0 {
            continue;
        }
        let b = match (usable(&i.bounds), i.bounds) {
            (true, Some(b)) => {
                points = points.saturating_add(i.points);
                b
            }
            _ => {
                let (b, kept) = read_bounds(&i.path, window, observer)?;
                points = points.saturating_add(if window.is_some() { kept } else { i.points });
                b
            }
        };
        if !b.is_empty() {
            for a in 0..3 {
                all.min[a] = all.min[a].min(b.min[a]);
                all.max[a] = all.max[a].max(b.max[a]);
            }
        }
    }
    if to_read > 0 {
        observer.end(Phase::TileBounds);
    }
    if all.is_empty() {
        all = Bounds {
            min: [0.0; 3],
            max: [0.0; 3],
        };
    }
    let normalize = params.normalize.is_unit().then(|| {
        let longest = (0..3).map(|a| all.max[a] - all.min[a]).fold(0.0, f64::max);
        Normalize {
            scale: if longest > 0.0 { 2.0 / longest } else { 1.0 },
            offset: [0, 1, 2].map(|a| 0.5 * (all.min[a] + all.max[a])),
        }
    });
    let (min, max) = match &normalize {
        Some(n) => (n.apply(all.min), n.apply(all.max)),
        None => (all.min, all.max),
    };
    let tile_size = params
        .tile_size
        .unwrap_or_else(|| auto_tile_size(mode, points, min, max, params.halo));
    Ok(Params {
        mode,
        tile_size,
        tile_size_auto: params.tile_size.is_none(),
        halo: params.halo,
        origin: min,
        max,
        normalize,
        crs,
        normals: inputs.iter().any(|i| i.normals),
        inputs: inputs
            .iter()
            .map(|i| Fingerprint {
                path: i.rel.clone(),
                bytes: i.bytes,
                mtime_ns: i.mtime_ns,
            })
            .collect(),
        counts: inputs.iter().map(|i| i.points).collect(),
        formats: inputs.iter().map(|i| i.format.name().to_string()).collect(),
        bounds: params.bounds,
    })
}

/// The bounds of an input's points (those in `window`, if given) and how many there are.
fn read_bounds(
    path: &Path,
    window: Option<&Window>,
    observer: &dyn Observer,
) -> Result<(Bounds, u64)> {
    let mut reader = open_with(
        path,
        &ReadOptions {
            skip_face_normals: true,
            window: window.copied(),
            ..Default::default()
        },
    )?;
    let mut chunk = PointChunk::default();
    let mut b = Bounds::empty();
    let (mut last, mut kept) = (0, 0u64);
    while reader.read_chunk(&mut chunk)? > 0 {
        b.grow(&chunk);
        kept += chunk.len() as u64;
        observer.advance(Phase::TileBounds, reader.points_read() - last);
        last = reader.points_read();
    }
    observer.advance(Phase::TileBounds, reader.points_read() - last);
    Ok((b, kept))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tiles::manifest::test_journal;

    fn params(mode: Mode, tile_size: f64, halo: f64, max: [f64; 3]) -> Params {
        test_journal(mode, tile_size, halo, max, false).params
    }

    fn refused(p: &Params, what: &str) {
        match check_grid(p) {
            Err(Error::Param(e)) => assert!(e.to_string().contains(what), "{e}"),
            other => panic!("expected a parameter error about {what}, got {other:?}"),
        }
    }

    #[test]
    fn an_ordinary_grid_passes() {
        check_grid(&params(Mode::Xy, 10.0, 40.0, [1000.0, 1000.0, 5.0])).unwrap();
        check_grid(&params(Mode::Xyz, 0.1, 0.01, [1.0; 3])).unwrap();
    }

    #[test]
    fn a_halo_beyond_four_tiles_is_refused() {
        refused(
            &params(Mode::Xy, 10.0, 40.5, [100.0; 3]),
            "times the tile size",
        );
    }

    #[test]
    fn too_many_tiles_are_refused() {
        // 2049 × 2049 tiles > 2^22.
        refused(
            &params(Mode::Xy, 1.0, 0.0, [2048.0, 2048.0, 0.0]),
            "tiles over the inputs' bounds",
        );
        // The same span is fine in xy when only z is long.
        check_grid(&params(Mode::Xy, 1.0, 0.0, [10.0, 10.0, 1e6])).unwrap();
    }

    #[test]
    fn a_tile_size_below_f64_resolution_is_refused() {
        let mut p = params(Mode::Xy, 1e-5, 0.0, [1e6 + 1.0, 1e6 + 1.0, 0.0]);
        p.origin = [1e6, 1e6, 0.0];
        refused(&p, "useful resolution");
    }
}
