//! A uniform grid of cubic cells over a tile's points, the neighbourhood structure of the
//! patch stage: the kNN behind the normals (`knn.rs`), the seed rule, the assignment and
//! the balls (`extract.rs`) all scan a cell's 3×3×3 block of it, read from copies of the
//! points in the grid's cell order.

use crate::hash::KeyHasher;
use rayon::prelude::*;
use std::collections::HashMap;
use std::hash::BuildHasherDefault;

/// Points bucketed into cubic cells of (at least) a given size, for neighbourhood scans:
/// every point within `cell` of a point lies in the 3×3×3 block of cells around the
/// point's cell. Cell keys are packed into a u64 (21 bits an axis, counted from the
/// points' minimum corner), so the sort and the map stay at 16 bytes a point.
pub struct CellGrid {
    pub(crate) cell: f64,
    origin: [f64; 3],
    /// (packed cell key, point index), sorted.
    order: Vec<(u64, u32)>,
    /// Cell → index of its run in `runs`.
    cells: Cells,
    runs: Vec<(u32, u32)>,
}

const AXIS_BITS: u32 = 21;

#[inline]
fn pack(c: [i64; 3]) -> u64 {
    ((c[0] as u64) << (2 * AXIS_BITS)) | ((c[1] as u64) << AXIS_BITS) | c[2] as u64
}

#[inline]
fn unpack(k: u64) -> [i64; 3] {
    let m = (1u64 << AXIS_BITS) - 1;
    [
        (k >> (2 * AXIS_BITS)) as i64,
        ((k >> AXIS_BITS) & m) as i64,
        (k & m) as i64,
    ]
}

/// Which run holds a cell. Keys sort by x, then y, then z, so the runs of one (x, y)
/// column are consecutive: where the columns of the grid's xy span are few enough (at most
/// about eight a run, as on a terrain or a facade's tile), a dense table of each column's
/// first run answers a lookup with one index and a search of the column's few z cells,
/// instead of a hash probe (the 27 probes of a block were a tenth of the kNN scan). A
/// sparse span keeps the hash map.
enum Cells {
    Columns(Columns),
    Map(HashMap<u64, u32, BuildHasherDefault<KeyHasher>>),
}

/// The dense table of [`Cells`]: the xy span's columns from `(x0, y0)`, `nx` by `ny`.
struct Columns {
    x0: i64,
    y0: i64,
    nx: i64,
    ny: i64,
    /// `nx·ny + 1` entries: column `(x − x0)·ny + (y − y0)` holds runs
    /// `start[col]..start[col + 1]`.
    start: Vec<u32>,
    /// The z cell of every run.
    z: Vec<u32>,
}

impl Columns {
    /// The run of cell `c`, if it holds points.
    #[inline]
    fn get(&self, c: [i64; 3]) -> Option<u32> {
        self.z_span(c, 0).map(|(run, _)| run)
    }

    /// The first and last runs of column `(c[0], c[1])` whose z cell is within `r` of
    /// `c[2]` (consecutive runs: a column's cells are sorted by z), if any.
    #[inline]
    fn z_span(&self, c: [i64; 3], r: i64) -> Option<(u32, u32)> {
        let (x, y) = (c[0] - self.x0, c[1] - self.y0);
        if x < 0 || y < 0 || x >= self.nx || y >= self.ny {
            return None;
        }
        let col = (x * self.ny + y) as usize;
        let (s, e) = (self.start[col] as usize, self.start[col + 1] as usize);
        let zs = &self.z[s..e];
        let lo = zs.partition_point(|&v| i64::from(v) < c[2] - r);
        let hi = zs.partition_point(|&v| i64::from(v) <= c[2] + r);
        (lo < hi).then(|| ((s + lo) as u32, (s + hi - 1) as u32))
    }
}

impl Cells {
    fn new(order: &[(u64, u32)], runs: &[(u32, u32)]) -> Cells {
        let key = |r: &(u32, u32)| unpack(order[r.0 as usize].0);
        let (Some(first), Some(last)) = (runs.first(), runs.last()) else {
            return Cells::Map(HashMap::default());
        };
        let (x0, x1) = (key(first)[0], key(last)[0]);
        let (mut y0, mut y1) = (i64::MAX, i64::MIN);
        for r in runs {
            let y = key(r)[1];
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        let (nx, ny) = (x1 - x0 + 1, y1 - y0 + 1);
        let columns = nx.saturating_mul(ny);
        if columns > 8 * runs.len() as i64 + 4096 {
            let mut m = HashMap::default();
            for (i, r) in runs.iter().enumerate() {
                m.insert(order[r.0 as usize].0, i as u32);
            }
            return Cells::Map(m);
        }
        let mut start = vec![0u32; columns as usize + 1];
        let mut z = Vec::with_capacity(runs.len());
        // start[col] = the first run whose column is ≥ col: runs ascend by column.
        let mut col = 0usize;
        for (i, r) in runs.iter().enumerate() {
            let k = key(r);
            let c = ((k[0] - x0) * ny + (k[1] - y0)) as usize;
            while col <= c {
                start[col] = i as u32;
                col += 1;
            }
            z.push(k[2] as u32);
        }
        for s in &mut start[col..] {
            *s = runs.len() as u32;
        }
        Cells::Columns(Columns {
            x0,
            y0,
            nx,
            ny,
            start,
            z,
        })
    }

    /// The run of cell `c`, if it holds points.
    #[inline]
    fn get(&self, c: [i64; 3]) -> Option<u32> {
        match self {
            Cells::Columns(t) => t.get(c),
            Cells::Map(m) => {
                if c.iter().any(|&v| !(0..1 << AXIS_BITS).contains(&v)) {
                    return None;
                }
                m.get(&pack(c)).copied()
            }
        }
    }
}

impl CellGrid {
    /// Buckets `points` into cells of edge `cell`, enlarged if the points span more than
    /// 2^21 − 3 cells on an axis.
    pub fn new(points: &[[f64; 3]], cell: f64) -> CellGrid {
        let (lo, hi) = bounds(points);
        let span = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
        let max_cells = ((1u64 << AXIS_BITS) - 3) as f64;
        let cell = if span / cell >= max_cells {
            span / (max_cells - 1.0)
        } else {
            cell
        };
        let origin = if points.is_empty() { [0.0; 3] } else { lo };
        CellGrid::with_origin(points, cell, origin)
    }

    /// The grid of `subset` (points inside this grid's span) on this grid's cells, so that
    /// a cell key of one is the same cell in the other.
    pub fn same_cells(&self, subset: &[[f64; 3]]) -> CellGrid {
        CellGrid::with_origin(subset, self.cell, self.origin)
    }

    /// The cell key of `p` (which must lie within the grid's span).
    #[inline]
    pub fn cell_of(&self, p: &[f64; 3]) -> [i64; 3] {
        [0, 1, 2].map(|a| ((p[a] - self.origin[a]) / self.cell).floor() as i64 + 1)
    }

    fn with_origin(points: &[[f64; 3]], cell: f64, origin: [f64; 3]) -> CellGrid {
        // Index + 1, so the block's neighbours at −1 stay non-negative.
        let key = |p: &[f64; 3]| -> u64 {
            pack([0, 1, 2].map(|a| ((p[a] - origin[a]) / cell).floor() as i64 + 1))
        };
        let mut order: Vec<(u64, u32)> = points
            .par_iter()
            .enumerate()
            .map(|(i, p)| (key(p), i as u32))
            .collect();
        order.par_sort_unstable();
        let mut runs = Vec::new();
        let mut i = 0;
        while i < order.len() {
            let c = order[i].0;
            let mut j = i;
            while j < order.len() && order[j].0 == c {
                j += 1;
            }
            runs.push((i as u32, j as u32));
            i = j;
        }
        let cells = Cells::new(&order, &runs);
        CellGrid {
            cell,
            origin,
            order,
            cells,
            runs,
        }
    }

    /// The non-empty cells, as ranges of [`CellGrid::points_of`].
    pub fn runs(&self) -> &[(u32, u32)] {
        &self.runs
    }

    /// The point indices of a run.
    pub fn points_of(&self, run: (u32, u32)) -> impl Iterator<Item = u32> + '_ {
        self.order[run.0 as usize..run.1 as usize]
            .iter()
            .map(|o| o.1)
    }

    /// The cell of a run.
    pub fn key_of(&self, run: (u32, u32)) -> [i64; 3] {
        unpack(self.order[run.0 as usize].0)
    }

    /// Calls `f` with every point index in the 3×3×3 block around cell `c`.
    pub fn block(&self, c: [i64; 3], mut f: impl FnMut(u32)) {
        self.block_runs(c, |r| {
            let (s, e) = self.runs[r as usize];
            for o in &self.order[s as usize..e as usize] {
                f(o.1);
            }
        });
    }

    /// Calls `f(s, e)` with the positions (in cell order, see [`CellGrid::indices`]) of
    /// the points of the 3×3×3 block around cell `c`, column by column (x, then y; z
    /// within a column): for scans over a copy of the points in cell order, which reads
    /// each column's cells as one contiguous run instead of gathering their points from
    /// the input's order. The dense column table finds a column's three cells with one
    /// lookup, nine for the block instead of 27 (the lookups were a tenth of the kNN).
    pub fn block_ranges(&self, c: [i64; 3], f: impl FnMut(usize, usize)) {
        self.ranges_within(c, 1, f);
    }

    /// [`CellGrid::block_ranges`] for the (2r + 1)³ block around cell `c`.
    pub(super) fn ranges_within(&self, c: [i64; 3], r: i64, mut f: impl FnMut(usize, usize)) {
        for dx in -r..=r {
            for dy in -r..=r {
                let col = [c[0] + dx, c[1] + dy, c[2]];
                let mut emit = |first: u32, last: u32| {
                    let (s, e) = (self.runs[first as usize].0, self.runs[last as usize].1);
                    f(s as usize, e as usize);
                };
                match &self.cells {
                    Cells::Columns(t) => {
                        if let Some((first, last)) = t.z_span(col, r) {
                            emit(first, last);
                        }
                    }
                    Cells::Map(_) => {
                        for dz in -r..=r {
                            if let Some(run) = self.cells.get([col[0], col[1], c[2] + dz]) {
                                emit(run, run);
                            }
                        }
                    }
                }
            }
        }
    }

    /// The point indices in cell order: position `p` of a run `(s, e)` (s ≤ p < e) holds
    /// `indices()[p]`.
    pub fn indices(&self) -> Vec<u32> {
        self.order.par_iter().map(|o| o.1).collect()
    }

    /// `values` (one per point) in cell order, as [`CellGrid::indices`] orders the points:
    /// a copy whose cells are contiguous runs, for scans that would otherwise gather every
    /// point of a block from the input's order.
    pub fn in_cell_order<T: Copy + Send + Sync>(&self, values: &[T]) -> Vec<T> {
        self.order
            .par_iter()
            .map(|o| values[o.1 as usize])
            .collect()
    }

    /// For every run, the runs (indices into [`CellGrid::runs`]) of the 3×3×3 block
    /// around its cell, in [`CellGrid::block`]'s order: the block's lookups made once for
    /// passes that visit every cell many times.
    pub fn neighbour_runs(&self) -> NeighbourRuns {
        // Made in chunks of runs, each one flat list and its counts, then joined: a list
        // per run would hold a 27-entry allocation for each of them meanwhile.
        let chunks: Vec<(Vec<u32>, Vec<u32>)> = self
            .runs
            .par_chunks(4096)
            .map(|chunk| {
                let mut list = Vec::with_capacity(chunk.len() * 12);
                let mut counts = Vec::with_capacity(chunk.len());
                for &run in chunk {
                    let before = list.len();
                    self.block_runs(self.key_of(run), |r| list.push(r));
                    counts.push((list.len() - before) as u32);
                }
                (list, counts)
            })
            .collect();
        let mut start = Vec::with_capacity(self.runs.len() + 1);
        let mut runs = Vec::with_capacity(chunks.iter().map(|c| c.0.len()).sum());
        start.push(0);
        for (list, counts) in chunks {
            runs.extend_from_slice(&list);
            for c in counts {
                start.push(start[start.len() - 1] + c as usize);
            }
        }
        NeighbourRuns { start, runs }
    }

    /// Calls `f` with the run index of every non-empty cell of the 3×3×3 block around
    /// cell `c`, in [`CellGrid::block`]'s order.
    fn block_runs(&self, c: [i64; 3], mut f: impl FnMut(u32)) {
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(r) = self.cells.get([c[0] + dx, c[1] + dy, c[2] + dz]) {
                        f(r);
                    }
                }
            }
        }
    }

    /// The block's bounds around cell `c`: every point within `min(q − lo, hi − q)` of a
    /// point q of the cell lies in the block.
    pub fn block_bounds(&self, c: [i64; 3]) -> ([f64; 3], [f64; 3]) {
        self.bounds_within(c, 1)
    }

    /// Whether cells are found through the dense column table (not the hash map).
    #[cfg(test)]
    pub(super) fn uses_column_table(&self) -> bool {
        matches!(self.cells, Cells::Columns(_))
    }

    /// The bounds of the (2r + 1)³ block around cell `c`.
    pub(super) fn bounds_within(&self, c: [i64; 3], r: i64) -> ([f64; 3], [f64; 3]) {
        (
            [0, 1, 2].map(|a| self.origin[a] + (c[a] - 1 - r) as f64 * self.cell),
            [0, 1, 2].map(|a| self.origin[a] + (c[a] + r) as f64 * self.cell),
        )
    }
}

/// The runs of every run's 3×3×3 block ([`CellGrid::neighbour_runs`]), 4 bytes each.
pub struct NeighbourRuns {
    /// Where each run's list starts in `runs` (usize: up to 27 entries a run).
    start: Vec<usize>,
    runs: Vec<u32>,
}

impl NeighbourRuns {
    /// The block of run `r` (indices into [`CellGrid::runs`]).
    pub fn of(&self, r: usize) -> &[u32] {
        &self.runs[self.start[r]..self.start[r + 1]]
    }
}

/// The smallest and largest coordinates per axis (infinite when `points` is empty).
pub(super) fn bounds(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hash::unit_source;

    #[test]
    fn cell_lookups_agree_on_both_tables() {
        let mut rnd = unit_source(9);
        // A diagonal line on cells far smaller than its span: the columns would be
        // millions for a few hundred cells, so the hash map. A terrain-like sheet: the
        // column table.
        let line: Vec<[f64; 3]> = (0..400)
            .map(|_| {
                let t = rnd() * 100.0;
                [t, t, 0.5 * t]
            })
            .collect();
        let sheet: Vec<[f64; 3]> = (0..4000)
            .map(|_| [rnd() * 20.0, rnd() * 20.0, rnd() * 2.0])
            .collect();
        for (name, pts, cell, dense) in [("line", line, 0.05, false), ("sheet", sheet, 0.5, true)] {
            let grid = CellGrid::new(&pts, cell);
            assert_eq!(grid.uses_column_table(), dense, "{name}");
            let want: HashMap<[i64; 3], u32> = grid
                .runs()
                .iter()
                .enumerate()
                .map(|(i, &r)| (grid.key_of(r), i as u32))
                .collect();
            for &r in grid.runs() {
                let c = grid.key_of(r);
                for dz in -2..=2 {
                    for dy in -2..=2 {
                        for dx in -2..=2 {
                            let q = [c[0] + dx, c[1] + dy, c[2] + dz];
                            assert_eq!(grid.cells.get(q), want.get(&q).copied(), "{name} {q:?}");
                        }
                    }
                }
            }
        }
    }
}
