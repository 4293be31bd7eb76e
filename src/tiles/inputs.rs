//! Input discovery: folders expanded into their LAS/LAZ/PLY files, every header read, each
//! file given its path relative to the output folder and its global point numbering, and
//! the inputs' common CRS.

use crate::error::{Error, Result};
use crate::points::{open_with, Bounds, Format, ReadOptions};
use crate::progress::Observer;
use std::collections::HashSet;
use std::path::{Component, Path, PathBuf};

/// One resolved input.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Input {
    pub(crate) path: PathBuf,
    pub(crate) rel: String,
    pub(crate) format: Format,
    pub(crate) bytes: u64,
    pub(crate) mtime_ns: i128,
    pub(crate) points: u64,
    pub(crate) first: u64,
    pub(crate) crs: Option<String>,
    pub(crate) normals: bool,
    pub(crate) bounds: Option<Bounds>,
}

/// Expands folders (recursively, sorted) into their LAS/LAZ/PLY files and reads every
/// header; paths are recorded relative to the output folder `out`.
pub(super) fn resolve_inputs(
    given: &[PathBuf],
    out: &Path,
    observer: &dyn Observer,
) -> Result<Vec<Input>> {
    let mut files = Vec::new();
    for p in given {
        let meta = std::fs::metadata(p).map_err(|e| Error::io(p, "cannot read input", e))?;
        if meta.is_dir() {
            let before = files.len();
            walk(p, &mut files)?;
            if files.len() == before {
                observer.warn(&format!(
                    "{}: folder holds no .las, .laz or .ply file",
                    p.display()
                ));
            }
        } else {
            files.push(p.clone());
        }
    }
    if files.is_empty() {
        return Err(Error::Usage(
            "no LAS, LAZ or PLY file among the inputs".into(),
        ));
    }
    let base = std::fs::canonicalize(out).ok();
    let mut seen = HashSet::new();
    let mut inputs = Vec::with_capacity(files.len());
    let mut first = 0u64;
    for path in files {
        let canon =
            std::fs::canonicalize(&path).map_err(|e| Error::io(&path, "cannot resolve", e))?;
        if !seen.insert(canon.clone()) {
            return Err(Error::Usage(format!(
                "{} is given twice among the inputs (its points would be tiled twice)",
                path.display()
            )));
        }
        let meta = std::fs::metadata(&path).map_err(|e| Error::io(&path, "cannot stat", e))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as i128);
        let reader = open_with(
            &path,
            &ReadOptions {
                skip_face_normals: true,
                ..Default::default()
            },
        )?;
        let info = reader.info();
        for w in &info.warnings {
            observer.warn(&format!("{}: {w}", path.display()));
        }
        let rel = match &base {
            Some(b) => relative(&canon, b),
            None => path.display().to_string(),
        };
        inputs.push(Input {
            rel,
            format: info.format,
            bytes: meta.len(),
            mtime_ns,
            points: info.points,
            first,
            crs: info.crs.clone(),
            normals: info.attributes.normals,
            bounds: info.bounds,
            path,
        });
        first = first.saturating_add(info.points);
    }
    Ok(inputs)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<(PathBuf, bool)> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, "cannot list", e))?
        .map(|e| e.and_then(|e| Ok((e.path(), e.file_type()?.is_dir()))))
        .collect::<std::io::Result<_>>()
        .map_err(|e| Error::io(dir, "cannot list", e))?;
    entries.sort();
    for (p, real_dir) in entries {
        // `file_type` does not follow symlinks: a link to a folder is not entered, so a
        // link cycle cannot recurse forever. Links to files are followed.
        if real_dir {
            walk(&p, out)?;
        } else if p.is_dir() {
            continue;
        } else if p
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "las" | "laz" | "ply"))
        {
            out.push(p);
        }
    }
    Ok(())
}

/// `path` relative to `base` (both canonical), e.g. `../data/scan.laz`.
fn relative(path: &Path, base: &Path) -> String {
    let p: Vec<Component> = path.components().collect();
    let b: Vec<Component> = base.components().collect();
    let common = p.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut r = PathBuf::new();
    for _ in common..b.len() {
        r.push("..");
    }
    for c in &p[common..] {
        r.push(c.as_os_str());
    }
    r.display().to_string()
}

/// The inputs' shared CRS. Two different non-null CRSs are an error naming both files; a
/// LAS/LAZ file without one (or any file without one when others have one) is a warning.
pub(super) fn common_crs(inputs: &[Input], observer: &dyn Observer) -> Result<Option<String>> {
    let mut crs: Option<(&Input, &String)> = None;
    for i in inputs {
        if let Some(c) = &i.crs {
            match crs {
                None => crs = Some((i, c)),
                Some((first, fc)) if fc != c => {
                    return Err(Error::Usage(format!(
                        "the inputs have different CRSs: {} has {:?}, {} has {:?}; reproject them to one CRS first",
                        first.path.display(),
                        short(fc),
                        i.path.display(),
                        short(c)
                    )))
                }
                Some(_) => {}
            }
        }
    }
    for i in inputs {
        if i.crs.is_none() && (crs.is_some() || i.format != Format::Ply) {
            observer.warn(&format!(
                "{}: no CRS; assuming it shares the others' coordinates",
                i.path.display()
            ));
        }
    }
    Ok(crs.map(|(_, c)| c.clone()))
}

fn short(s: &str) -> String {
    if s.chars().count() > 80 {
        format!("{}…", s.chars().take(80).collect::<String>())
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths_climb_to_the_common_ancestor() {
        let rel = |p: &str, b: &str| relative(Path::new(p), Path::new(b));
        assert_eq!(rel("/data/scan.laz", "/work/out"), "../../data/scan.laz");
        assert_eq!(rel("/work/out/in/a.las", "/work/out"), "in/a.las");
        assert_eq!(rel("/work/a.ply", "/work/out"), "../a.ply");
    }

    #[test]
    fn folders_are_walked_sorted_keeping_point_files_only() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("sub/deeper")).unwrap();
        for f in [
            "b.LAS",
            "a.ply",
            "notes.txt",
            "sub/c.laz",
            "sub/deeper/d.las",
            "e.las.bak",
        ] {
            std::fs::write(d.join(f), b"").unwrap();
        }
        let mut found = Vec::new();
        walk(d, &mut found).unwrap();
        let names: Vec<_> = found
            .iter()
            .map(|p| p.strip_prefix(d).unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["a.ply", "b.LAS", "sub/c.laz", "sub/deeper/d.las"]);
    }

    #[test]
    fn long_crs_strings_are_shortened_in_messages() {
        assert_eq!(short("EPSG:2056"), "EPSG:2056");
        let long = "x".repeat(100);
        assert_eq!(short(&long), format!("{}…", "x".repeat(80)));
    }
}
