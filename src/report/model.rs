//! Reading a model folder for the report: `dictionary.npy` (checked), the usage column and
//! `patchdict.grid` of `dictionary.parquet`, `train.json` and `metrics.csv`.

use crate::dict::output::{read_npy, read_train_json, TrainJson};
use crate::error::{Error, Location, Result};
use std::path::{Path, PathBuf};

/// The most atoms a report accepts (codes store atoms as u16).
const MAX_ATOMS: usize = 65536;

/// A dictionary as the report draws it.
pub(super) struct Model {
    /// `dictionary.npy`, named in errors about the dictionary.
    pub(super) npy: PathBuf,
    /// Number of atoms K.
    pub(super) k: usize,
    /// Signal dimension n.
    pub(super) n: usize,
    /// The atoms, row-major K × n, all finite.
    pub(super) d: Vec<f32>,
    /// Usage per atom (all 1 without `dictionary.parquet`).
    pub(super) usage: Vec<u64>,
    /// G when the atoms are drawn as G×G heat maps; None: as profiles.
    pub(super) grid: Option<usize>,
    /// The basis of the signals (`patchdict.rbf_width_r` with G), when the dictionary says
    /// it: atoms are then drawn as the surfaces they stand for, over the patch's disc.
    pub(super) basis: Option<crate::patches::basis::Basis>,
    /// `train.json`, when the folder has one.
    pub(super) train: Option<TrainJson>,
}

impl Model {
    /// Reads and checks the dictionary of the model folder `model`.
    pub(super) fn load(model: &Path) -> Result<Model> {
        let npy = model.join("dictionary.npy");
        let (k, n, d) = read_npy(&npy)?;
        if k == 0 || n == 0 {
            return Err(Error::malformed(
                &npy,
                Location::File,
                "the dictionary is empty",
            ));
        }
        if k > MAX_ATOMS {
            return Err(Error::malformed(
                &npy,
                Location::File,
                format!("{k} atoms: more than the {MAX_ATOMS} a patchdict model can have"),
            ));
        }
        if let Some(i) = d.iter().position(|v| !v.is_finite()) {
            return Err(Error::malformed(
                &npy,
                Location::Record {
                    what: "value",
                    index: i as u64,
                },
                "the dictionary holds NaN or infinite values",
            ));
        }
        let (usage, grid_meta, width) = read_parquet_side(model, k)?;
        // Optional, but a train.json that is there must be sound.
        let train = if model.join("train.json").exists() {
            Some(read_train_json(model)?)
        } else {
            None
        };
        let grid = heat_map_grid(grid_meta, train.as_ref().and_then(|t| t.params.grid), n);
        let basis = match (grid, width) {
            (Some(g), Some(w)) if (2..=crate::patches::params::MAX_GRID).contains(&g) => {
                Some(crate::patches::basis::Basis::new(g, w))
            }
            _ => None,
        };
        Ok(Model {
            npy,
            k,
            n,
            d,
            usage,
            grid,
            basis,
            train,
        })
    }

    /// Atom `j`.
    pub(super) fn atom(&self, j: usize) -> &[f32] {
        &self.d[j * self.n..(j + 1) * self.n]
    }

    /// A number from train.json's summary, when the folder has one that says it.
    pub(super) fn summary_f64(&self, key: &str) -> Option<f64> {
        self.train
            .as_ref()
            .and_then(|t| t.summary.as_ref())
            .and_then(|s| s.get(key))
            .and_then(serde_json::Value::as_f64)
    }

    /// Whether the model was trained by batch K-SVD (its convergence is per iteration).
    pub(super) fn is_batch(&self) -> bool {
        self.train
            .as_ref()
            .is_some_and(|t| t.params.algorithm == "batch")
    }
}

/// The heat-map grid G for atoms of length `n`: the Parquet metadata's, else train.json's,
/// each only where G² = n, else √n where n is a square; None: draw profiles.
fn heat_map_grid(meta: Option<usize>, train: Option<usize>, n: usize) -> Option<usize> {
    meta.or(train)
        .filter(|g| g.checked_mul(*g) == Some(n))
        .or_else(|| {
            let g = (n as f64).sqrt().round() as usize;
            (g * g == n).then_some(g)
        })
}

/// Usage per atom and `patchdict.grid` from `dictionary.parquet` (usage all 1 when the file
/// is absent, as for a dictionary written by other tools).
fn read_parquet_side(model: &Path, k: usize) -> Result<(Vec<u64>, Option<usize>, Option<f64>)> {
    let path = model.join("dictionary.parquet");
    if !path.exists() {
        return Ok((vec![1; k], None, None));
    }
    let f = std::fs::File::open(&path).map_err(|e| Error::io(&path, "cannot open", e))?;
    let bad = |what: String| Error::malformed(&path, Location::File, what);
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
        .map_err(|e| bad(format!("not a readable Parquet file: {e}")))?;
    let key = |name: &str| {
        builder
            .metadata()
            .file_metadata()
            .key_value_metadata()
            .and_then(|kv| kv.iter().find(|x| x.key == name))
            .and_then(|x| x.value.clone())
    };
    let grid = key("patchdict.grid").and_then(|v| v.parse::<usize>().ok());
    let width = key("patchdict.rbf_width_r")
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|w| w.is_finite() && *w > 0.0);
    let reader = builder
        .build()
        .map_err(|e| bad(format!("cannot read: {e}")))?;
    let mut usage = Vec::with_capacity(k);
    for b in reader {
        let b = b.map_err(|e| bad(format!("cannot decode: {e}")))?;
        let col = b
            .column_by_name("usage")
            .and_then(|c| c.as_any().downcast_ref::<arrow_array::UInt64Array>())
            .ok_or_else(|| bad("no u64 `usage` column".into()))?;
        usage.extend(col.values().iter().copied());
    }
    if usage.len() != k {
        return Err(bad(format!(
            "{} usage rows for the {k} atoms of dictionary.npy",
            usage.len()
        )));
    }
    Ok((usage, grid, width))
}

/// One row of `metrics.csv` (an empty RMSE reads as NaN).
pub(super) struct MetricRow {
    /// The step (iteration or batch) number.
    pub(super) step: u64,
    /// Signals coded so far.
    pub(super) seen: u64,
    /// RMSE of the step's batch.
    pub(super) batch_rmse: f64,
    /// Held-out RMSE, NaN on steps without one.
    pub(super) heldout_rmse: f64,
    /// Held-out relative surface error, NaN on steps without one (and in metrics written
    /// before the column existed).
    pub(super) heldout_surface_error: f64,
}

/// Reads `metrics.csv` of the model folder `model`.
pub(super) fn read_metrics(model: &Path) -> Result<Vec<MetricRow>> {
    let path = model.join("metrics.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, "cannot read", e))?;
    let mut out = Vec::new();
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if !header.starts_with("step,epoch,signals_seen,batch_rmse,heldout_rmse") {
        return Err(Error::malformed(
            &path,
            Location::Line(1),
            "not a patchdict metrics.csv header",
        ));
    }
    let surface_col = header.split(',').position(|c| c == "heldout_surface_error");
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |j: usize| -> Option<f64> {
            f.get(j).and_then(|v| {
                if v.is_empty() {
                    Some(f64::NAN)
                } else {
                    v.parse().ok()
                }
            })
        };
        let (Some(step), Some(seen), Some(b), Some(h)) = (num(0), num(2), num(3), num(4)) else {
            return Err(Error::malformed(
                &path,
                Location::Line(i as u64 + 2),
                "expected numbers in step, signals_seen, batch_rmse, heldout_rmse",
            ));
        };
        out.push(MetricRow {
            step: step as u64,
            seen: seen as u64,
            batch_rmse: b,
            heldout_rmse: h,
            heldout_surface_error: surface_col.and_then(num).unwrap_or(f64::NAN),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dict::output::npy_bytes;

    #[test]
    fn grid_prefers_metadata_then_train_json_then_a_square() {
        assert_eq!(heat_map_grid(Some(4), Some(5), 16), Some(4));
        assert_eq!(heat_map_grid(None, Some(4), 16), Some(4));
        // A grid that does not fit n is ignored: √n where n is a square, else profiles.
        assert_eq!(heat_map_grid(Some(3), Some(4), 16), Some(4));
        assert_eq!(heat_map_grid(Some(3), None, 25), Some(5));
        assert_eq!(heat_map_grid(None, None, 12), None);
        assert_eq!(heat_map_grid(Some(usize::MAX), None, 12), None);
    }

    #[test]
    fn metrics_read_with_empty_fields_as_nan() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("metrics.csv"),
            "step,epoch,signals_seen,batch_rmse,heldout_rmse,extra\n1,0,100,0.5,\n2,0,200,0.25,0.3\n",
        )
        .unwrap();
        let m = read_metrics(dir.path()).unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!((m[0].step, m[0].seen, m[0].batch_rmse), (1, 100, 0.5));
        assert!(m[0].heldout_rmse.is_nan());
        assert_eq!((m[1].step, m[1].seen, m[1].heldout_rmse), (2, 200, 0.3));
    }

    #[test]
    fn metrics_with_a_bad_header_or_row_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.csv");
        std::fs::write(&p, "a,b,c\n").unwrap();
        let e = read_metrics(dir.path()).err().unwrap().to_string();
        assert!(e.contains("not a patchdict metrics.csv header"), "{e}");
        std::fs::write(
            &p,
            "step,epoch,signals_seen,batch_rmse,heldout_rmse\n1,0,x,1,1\n",
        )
        .unwrap();
        let e = read_metrics(dir.path()).err().unwrap().to_string();
        assert!(e.contains("expected numbers"), "{e}");
        assert!(read_metrics(&dir.path().join("absent")).is_err());
    }

    #[test]
    fn load_without_parquet_or_train_json() {
        let dir = tempfile::tempdir().unwrap();
        let d: Vec<f32> = (0..8).map(|i| i as f32).collect();
        std::fs::write(dir.path().join("dictionary.npy"), npy_bytes(2, 4, &d)).unwrap();
        let m = Model::load(dir.path()).unwrap();
        assert_eq!((m.k, m.n, m.grid), (2, 4, Some(2)));
        assert_eq!(m.usage, vec![1, 1]);
        assert_eq!(m.atom(1), &[4.0, 5.0, 6.0, 7.0]);
        assert!(m.train.is_none() && !m.is_batch());
    }

    #[test]
    fn load_refuses_non_finite_values() {
        let dir = tempfile::tempdir().unwrap();
        let d = [0.0, f32::NAN, 1.0];
        std::fs::write(dir.path().join("dictionary.npy"), npy_bytes(1, 3, &d)).unwrap();
        let e = Model::load(dir.path()).err().unwrap().to_string();
        assert!(e.contains("NaN or infinite"), "{e}");
    }
}
