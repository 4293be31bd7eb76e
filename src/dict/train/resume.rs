//! Resume: which checkpoint a run continues from (the newest whose checksum holds, corrupt
//! newer ones set aside), and the refusal to continue one trained with other parameters.

use crate::dict::checkpoint;
use crate::dict::record::Params;
use crate::error::{Error, Result};
use crate::io::same_params;
use crate::progress::Observer;
use std::path::{Path, PathBuf};

/// A checkpoint to resume from: its parameters JSON, its whole payload, its step and path.
pub(super) type Restored = (Vec<u8>, Vec<u8>, u64, PathBuf);

/// The checkpoint in `out` to resume from, `None` for a fresh run. Refuses a folder that
/// already holds a run unless `resume`, and one whose checkpoints are all unreadable. A
/// finished model (`complete`) that falls back to an older checkpoint checks the shards of
/// `inputs` first.
pub(super) fn restore(
    inputs: &[PathBuf],
    out: &Path,
    resume: bool,
    complete: bool,
    observer: &dyn Observer,
) -> Result<Option<Restored>> {
    let existing = checkpoint::list(out)?;
    if !resume && (!existing.is_empty() || out.join("train.json").exists()) {
        return Err(Error::Usage(format!(
            "{} already holds a training run; pass --resume to continue it, or choose \
             another --out",
            out.display()
        )));
    }
    // The newest checkpoint whose checksum holds; its state is decoded only once its
    // parameters are known to match (a different K would not even fit).
    let mut restored: Option<Restored> = None;
    for (step, path) in &existing {
        match checkpoint::read(path).and_then(|p| {
            let pj = checkpoint::reader(path, &p).bytes()?.to_vec();
            Ok((pj, p))
        }) {
            Ok((pj, payload)) => {
                restored = Some((pj, payload, *step, path.clone()));
                break;
            }
            Err(e) => {
                // Set aside, so that pruning after the next checkpoint keeps the good one.
                let aside = path.with_extension("bin.corrupt");
                let _ = std::fs::rename(path, &aside);
                observer.warn(&format!(
                    "{e}; falling back to the previous checkpoint (moved to {})",
                    aside.display()
                ));
            }
        }
    }
    let fell_back = restored
        .as_ref()
        .is_some_and(|r| existing.first().is_some_and(|(newest, _)| *newest != r.2));
    if complete && fell_back {
        crate::dict::signals::verify_patch_folders(inputs)?;
    }
    if restored.is_none() && !existing.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no checkpoint is readable; remove the folder to start over",
            checkpoint::dir(out).display()
        )));
    }
    Ok(restored)
}

/// Refuses to resume the model in `out` from a checkpoint whose parameters (JSON `pj`)
/// differ from `params`: [`Error::Mismatch`], naming each difference.
pub(super) fn check_params(out: &Path, params: &Params, pj: &[u8]) -> Result<()> {
    let old: Params = serde_json::from_slice(pj).map_err(|e| {
        Error::Usage(format!(
            "{}: checkpoint parameters unreadable: {e}",
            out.display()
        ))
    })?;
    same_params(out, "a model", &compared(&old), &compared(params))
}

/// The parameters as they are compared: each input as one line that names its file, so
/// that a changed input is reported as `inputs.0: "/data/a.parquet (…)" recorded, …`
/// rather than by its index alone. The order of the inputs still matters (it decides the
/// held-out rows and the stream order).
fn compared(p: &Params) -> serde_json::Value {
    let mut v = serde_json::to_value(p).unwrap_or(serde_json::Value::Null);
    if let Some(inputs) = v.get_mut("inputs") {
        *inputs = p
            .inputs
            .iter()
            .map(|i| {
                format!(
                    "{} ({} rows, {} bytes, footer {})",
                    i.path, i.rows, i.bytes, i.footer_hash
                )
            })
            .collect();
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dict::record::InputId;

    fn params(atoms: usize, bytes: u64) -> Params {
        Params {
            algorithm: "online".into(),
            atoms,
            sparsity: 4,
            column: "coeffs".into(),
            dim: 24,
            grid: None,
            epochs: 50,
            iterations: None,
            batch_size: 100,
            seed: 0,
            holdout: 10,
            forgetting: 20.0,
            tolerance: 5e-3,
            reservoir: 32,
            window: 1600,
            inputs: vec![InputId {
                name: "a.parquet".into(),
                path: "/data/a.parquet".into(),
                rows: 1000,
                bytes,
                footer_hash: "00000000000000ff".into(),
            }],
        }
    }

    #[test]
    fn a_mismatch_names_each_parameter_and_the_changed_input() {
        let recorded = params(32, 100);
        let pj = serde_json::to_vec(&recorded).unwrap();
        check_params(Path::new("m"), &recorded, &pj).unwrap();
        let e = check_params(Path::new("m"), &params(33, 200), &pj).unwrap_err();
        let Error::Mismatch { differences, .. } = &e else {
            panic!("expected a mismatch, got {e:?}");
        };
        assert_eq!(differences.len(), 2, "{differences:?}");
        assert_eq!(differences[0].to_string(), "atoms: 32 recorded, 33 now");
        assert_eq!(differences[1].key, "inputs.0");
        assert!(differences[1]
            .now
            .contains("/data/a.parquet (1000 rows, 200 bytes"));
        assert!(matches!(
            check_params(Path::new("m"), &recorded, b"{"),
            Err(Error::Usage(_))
        ));
    }
}
