//! Generated datasets: `generate = {kind, points}` in a `[[dataset]]`, made once with
//! `datasets-tools`' own generators into `WORK/data/` and reused while its parameters hold.

use super::config::{resolve, Dataset};
use super::run::StageReport;
use crate::error::{Error, Result};
use crate::progress::Observer;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The dataset's input paths, generating them first when asked (once: a generated file
/// is renamed into place only when complete, with its parameters beside it).
pub(super) fn dataset_inputs(
    d: &Dataset,
    base: &Path,
    work: &Path,
    stages: &mut Vec<StageReport>,
    observer: &dyn Observer,
) -> Result<Vec<PathBuf>> {
    let Some(g) = &d.generate else {
        return Ok(d.inputs.iter().map(|p| resolve(base, p)).collect());
    };
    let data = work.join("data");
    std::fs::create_dir_all(&data).map_err(|e| Error::io(&data, "cannot create", e))?;
    let ext = if g.kind == "terrain" { "las" } else { "ply" };
    let path = data.join(format!("{}.{ext}", d.name));
    let stamp = data.join(format!("{}.json", d.name));
    let want = serde_json::to_string(g).map_err(|e| Error::Internal(e.to_string()))?;
    let tmp = data.join(format!(".{}.partial.{ext}", d.name));
    // `run` holds the work folder's lock, so any temporary here is a killed run's: the
    // stamp's `.NAME.json.partial-PID` and the generator's own file go before anything else.
    crate::io::remove_stale_temporaries(&[&data])?;
    crate::io::remove_file_if_present(&tmp)?;
    if path.exists() && std::fs::read_to_string(&stamp).ok().as_deref() == Some(want.as_str()) {
        return Ok(vec![path]);
    }
    let t = Instant::now();
    observer.info(&format!(
        "      generate {} ({} {} points)",
        path.display(),
        g.kind,
        g.points
    ));
    // The stamp goes first, so a kill between the rename and the new stamp never leaves new
    // data beside an old stamp.
    crate::io::remove_file_if_present(&stamp)?;
    // A write that fails is an I/O error (exit 1 for a full disk; a missing or forbidden
    // folder is the user's, exit 2); only bad parameters are the config's fault.
    let gen = |e: datasets_tools::error::Error| match e {
        datasets_tools::error::Error::Io { file, source } => {
            Error::io(&file, "cannot write generated data", source)
        }
        datasets_tools::error::Error::Usage { .. } => {
            Error::Usage(format!("generating {}: {e}", d.name))
        }
        other => Error::Internal(format!("generating {}: {other}", d.name)),
    };
    match g.kind.as_str() {
        "terrain" => {
            datasets_tools::write_terrain(&tmp, g.points, g.density, g.seed).map_err(gen)?
        }
        kind => {
            let cloud = if kind == "sphere" {
                datasets_tools::cloud::Cloud::sphere(g.points, g.seed)
            } else {
                datasets_tools::cloud::Cloud::bumpy(g.points, g.seed)
            };
            datasets_tools::write_cloud(
                &tmp,
                &cloud,
                g.points,
                datasets_tools::ply::Encoding::BinaryLittleEndian,
            )
            .map_err(gen)?
        }
    };
    std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, "cannot rename into", e))?;
    crate::dict::output::write_text(&stamp, &want)?;
    stages.push(StageReport {
        run: String::new(),
        stage: "data".into(),
        dataset: Some(d.name.clone()),
        seconds: t.elapsed().as_secs_f64(),
        detail: format!("{} {} points", g.kind, g.points),
    });
    Ok(vec![path])
}
