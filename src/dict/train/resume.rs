//! Resume: which checkpoint a run continues from (the newest whose checksum holds, corrupt
//! newer ones set aside), and the refusal to continue one trained with other parameters.

use super::options::TrainOptions;
use crate::dict::checkpoint;
use crate::dict::record::Params;
use crate::error::{Error, Result};
use std::path::PathBuf;

/// A checkpoint to resume from: its parameters JSON, its whole payload, its step and path.
pub(super) type Restored = (Vec<u8>, Vec<u8>, u64, PathBuf);

/// The checkpoint to resume from, `None` for a fresh run. Refuses a folder that already
/// holds a run unless `--resume`, and one whose checkpoints are all unreadable. A finished
/// model (`complete`) that falls back to an older checkpoint checks its shards first.
pub(super) fn restore(
    opts: &TrainOptions,
    complete: bool,
    warn: &mut dyn FnMut(String),
) -> Result<Option<Restored>> {
    let existing = checkpoint::list(&opts.out)?;
    if !opts.resume && (!existing.is_empty() || opts.out.join("train.json").exists()) {
        return Err(Error::Usage(format!(
            "{} already holds a training run; pass --resume to continue it, or choose \
             another --out",
            opts.out.display()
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
                warn(format!(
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
        crate::dict::signals::verify_patch_folders(&opts.inputs)?;
    }
    if restored.is_none() && !existing.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no checkpoint is readable; remove the folder to start over",
            checkpoint::dir(&opts.out).display()
        )));
    }
    Ok(restored)
}

/// Refuses to resume from a checkpoint whose parameters (JSON `pj`) differ from `params`.
pub(super) fn check_params(opts: &TrainOptions, params: &Params, pj: &[u8]) -> Result<()> {
    let old: Params = serde_json::from_slice(pj).map_err(|e| {
        Error::Usage(format!(
            "{}: checkpoint parameters unreadable: {e}",
            opts.out.display()
        ))
    })?;
    let diff = params.differences(&old);
    if !diff.is_empty() {
        return Err(Error::Usage(format!(
            "{} was trained with other parameters or inputs, so it cannot be resumed: {}",
            opts.out.display(),
            diff.join("; ")
        )));
    }
    Ok(())
}
