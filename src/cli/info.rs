//! `patchdict info`: what a file's header says, and with `--verify` what its points say.

use super::bars::Bars;
use super::warn_all;
use patchdict::error::Result;
use patchdict::points::{self, Bounds, FileInfo, PointChunk, ReadOptions};
use patchdict::progress::{Observer, Phase};
use serde::Serialize;
use std::path::Path;

/// The JSON shape of `info --json`: the header's facts plus, under `--verify`, what reading
/// every point found.
#[derive(Debug, Serialize)]
struct InfoJson<'a> {
    #[serde(flatten)]
    info: &'a FileInfo,
    has_normals: bool,
    /// `crs` as PROJJSON (what GeoParquet's `geo` metadata carries), so users and
    /// `tests/python/crs_check.py` see the same conversion; `null` when the file has no CRS
    /// or it cannot be converted (then `warnings` says why).
    crs_projjson: Option<serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    points_read: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    dropped: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    actual_bounds: Option<Bounds>,
}

pub(super) fn run(
    file: &Path,
    json: bool,
    verify: bool,
    options: ReadOptions,
    quiet: bool,
) -> Result<()> {
    let mut reader = points::open_with(file, &options)?;
    let mut verified = None;
    if verify {
        let bars = Bars::new(quiet);
        bars.begin(Phase::Read, reader.info().points);
        let mut chunk = PointChunk::default();
        let mut bounds = Bounds::empty();
        while reader.read_chunk(&mut chunk)? > 0 {
            bounds.grow(&chunk);
            bars.position(Phase::Read, reader.points_read());
        }
        bars.clear();
        verified = Some((reader.points_read(), reader.dropped(), bounds));
    }
    let info = reader.info();
    if json {
        let (crs_projjson, info) = with_projjson(info);
        let info = &info;
        let out = InfoJson {
            info,
            has_normals: info.attributes.normals,
            crs_projjson,
            points_read: verified.map(|v| v.0),
            dropped: verified.map(|v| v.1),
            actual_bounds: verified.and_then(|v| (!v.2.is_empty()).then_some(v.2)),
        };
        let text = serde_json::to_string_pretty(&out)
            .map_err(|e| patchdict::Error::Usage(format!("cannot print JSON: {e}")))?;
        println!("{text}");
        warn_all(&info.warnings);
    } else {
        print!("{}", text(info, verified));
        warn_all(&info.warnings);
    }
    if let Some((_, dropped, _)) = verified {
        if dropped > 0 {
            eprintln!(
                "warning: {}: {dropped} points have NaN or infinite coordinates and are dropped",
                file.display()
            );
        }
    }
    Ok(())
}

/// The PROJJSON of `info.crs`, and `info` with the conversion's failure or notes added to
/// its warnings (GeoParquet output writes `"crs": null` for the same failure).
fn with_projjson(info: &FileInfo) -> (Option<serde_json::Value>, FileInfo) {
    let mut info = info.clone();
    let Some(crs) = &info.crs else {
        return (None, info);
    };
    match patchdict::crs::convert(crs) {
        Ok(c) => {
            for n in c.notes {
                info.warnings.push(format!("CRS to PROJJSON: {n}"));
            }
            (Some(c.projjson), info)
        }
        Err(e) => {
            info.warnings
                .push(format!("the CRS cannot be converted to PROJJSON: {e}"));
            (None, info)
        }
    }
}

fn fmt3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

fn text(info: &FileInfo, verified: Option<(u64, u64, Bounds)>) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "file:        {}", info.path.display());
    let _ = writeln!(s, "format:      {} {}", info.format.name(), info.version);
    if let Some(pf) = info.point_format {
        let _ = writeln!(
            s,
            "point format {pf} ({} bytes a record)",
            info.record_length.unwrap_or(0)
        );
    }
    let _ = writeln!(s, "points:      {} (header)", info.points);
    if let Some(b) = info.bounds {
        let _ = writeln!(s, "bounds min:  {}", fmt3(b.min));
        let _ = writeln!(s, "bounds max:  {}", fmt3(b.max));
    }
    if let (Some(sc), Some(of)) = (info.scale, info.offset) {
        let _ = writeln!(s, "scale:       {}", fmt3(sc));
        let _ = writeln!(s, "offset:      {}", fmt3(of));
    }
    let crs = match &info.crs {
        Some(c) if c.len() > 100 => {
            format!("{}… ({} chars)", &c[..c.floor_char_boundary(100)], c.len())
        }
        Some(c) => c.clone(),
        None => "none".into(),
    };
    let _ = writeln!(s, "crs:         {crs}");
    let a = info.attributes;
    let mut attrs = vec![];
    for (on, name) in [
        (a.normals, "normals"),
        (a.intensity, "intensity"),
        (a.classification, "classification"),
        (a.color, "rgb"),
    ] {
        if on {
            attrs.push(name);
        }
    }
    let _ = writeln!(
        s,
        "attributes:  {}",
        if attrs.is_empty() {
            "none".into()
        } else {
            attrs.join(", ")
        }
    );
    if !info.extra_bytes.is_empty() {
        let _ = writeln!(s, "extra bytes: {}", info.extra_bytes.join(", "));
    }
    for v in &info.vlrs {
        let _ = writeln!(
            s,
            "{:<13}{} {} ({} bytes) {}",
            if v.extended { "evlr:" } else { "vlr:" },
            v.user_id,
            v.record_id,
            v.bytes,
            v.description
        );
    }
    if let Some(c) = &info.copc {
        let _ = writeln!(
            s,
            "copc:        COPC 1.0, {} nodes in {} hierarchy pages, levels {}; octree centre {:?}, half size {}, spacing {}",
            c.nodes,
            c.pages,
            c.levels
                .iter()
                .map(|l| format!("{}: {} pts in {} nodes", l.level, l.points, l.nodes))
                .collect::<Vec<_>>()
                .join(", "),
            c.center,
            c.halfsize,
            c.spacing
        );
    }
    if let Some(p) = &info.ply {
        let _ = writeln!(s, "encoding:    {}", p.encoding);
        for (name, count) in &p.elements {
            let _ = writeln!(s, "element:     {name} {count}");
        }
        let _ = writeln!(s, "vertex props {}", p.vertex_properties.join(", "));
        if p.normals_from_faces {
            let _ = writeln!(
                s,
                "normals:     computed from {} faces (area-weighted)",
                p.faces
            );
        }
    }
    if let Some((read, dropped, b)) = verified {
        let _ = writeln!(s, "points read: {read} ({dropped} dropped as non-finite)");
        if !b.is_empty() {
            let _ = writeln!(s, "actual min:  {}", fmt3(b.min));
            let _ = writeln!(s, "actual max:  {}", fmt3(b.max));
        }
    }
    s
}
