//! PLY: ascii, binary little endian and binary big endian.
//!
//! The header is parsed in full (every scalar type under both name families, list
//! properties, comments, `obj_info`, `\r\n` line ends, runs of spaces). The body is walked
//! element by element in file order: elements before the vertices are skipped, the vertex
//! element is streamed in chunks, and the elements after it are read through to the end so
//! that truncation and out-of-range face indices are found (`info --verify`).
//!
//! A mesh without normals gets area-weighted vertex normals from its faces, accumulated out
//! of core by [`normals`].
//!
//! Decision on odd-but-valid files: `bool` is not a PLY type, but some writers (pyntcloud)
//! emit it as one byte. It is accepted as a 1-byte unsigned value; such a property is never
//! one patchdict uses, so it is read past. Colour values are kept as written (0–255 for
//! `uchar`) and widened to u16; PLY `intensity` is not mapped (its type varies by writer).
//!
//! The pieces, each using only those before it: [`header`] (the header, its types and the
//! vertex layout), [`body`] (reading values and records from the body), [`normals`] (the
//! out-of-core face normals) and [`stream`] (the chunked vertex reader). [`open`] ties them
//! together.

mod body;
mod header;
mod normals;
mod stream;

pub(super) use self::stream::PlyStream;

use self::header::{parse_header, Encoding, VertexLayout};
use self::stream::Normals;
use super::{Attributes, FileInfo, Format, PlyInfo, ReadOptions};
use crate::error::{Error, Location, Result};
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

pub(super) fn open(path: &Path, options: &ReadOptions) -> Result<(FileInfo, PlyStream)> {
    let file = File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let header = parse_header(path, &mut BufReader::new(file))?;
    let vertex_el = &header.elements[header.vertex];
    let layout = VertexLayout::new(path, vertex_el)?;
    let faces: u64 = header
        .elements
        .iter()
        .filter(|e| e.name == "face")
        .map(|e| e.count)
        .sum();
    let normals_from_faces = layout.normals.is_none() && faces > 0;
    if normals_from_faces {
        if let Some(face) = header.elements.iter().position(|e| e.name == "face") {
            if face < header.vertex {
                return Err(Error::malformed(
                    path,
                    Location::File,
                    "the face element comes before the vertex element: computing normals from faces needs the vertices first",
                ));
            }
            if header.elements[face].index_list().is_none() {
                return Err(Error::malformed(
                    path,
                    Location::File,
                    "the face element has no list property of vertex indices",
                ));
            }
        }
    }
    let mut warnings = Vec::new();
    if let Some(p) = vertex_el.props.iter().find(|p| p.type_name == "bool") {
        warnings.push(format!(
            "property `bool {}` is not a PLY type; read as a 1-byte value",
            p.name
        ));
    }
    let info = FileInfo {
        path: path.to_path_buf(),
        format: Format::Ply,
        version: header.version.clone(),
        point_format: None,
        record_length: layout.stride.and_then(|s| u16::try_from(s).ok()),
        points: vertex_el.count,
        bounds: None,
        scale: None,
        offset: None,
        crs: None,
        attributes: Attributes {
            normals: layout.normals.is_some() || normals_from_faces,
            intensity: false,
            classification: false,
            color: layout.rgb.is_some(),
        },
        vlrs: Vec::new(),
        extra_bytes: Vec::new(),
        copc: None,
        ply: Some(PlyInfo {
            encoding: match header.encoding {
                Encoding::Ascii => "ascii",
                Encoding::BinaryLe => "binary_little_endian",
                Encoding::BinaryBe => "binary_big_endian",
            }
            .to_string(),
            elements: header
                .elements
                .iter()
                .map(|e| (e.name.clone(), e.count))
                .collect(),
            faces,
            normals_from_faces,
            vertex_properties: vertex_el
                .props
                .iter()
                .map(|p| format!("{} {}", p.type_name, p.name))
                .collect(),
        }),
        warnings,
    };
    let stream = PlyStream {
        path: path.to_path_buf(),
        header,
        layout,
        body: None,
        normals: if normals_from_faces && !options.skip_face_normals {
            Normals::Pending(options.scratch_dir.clone())
        } else {
            Normals::Stored
        },
        next: 0,
        scratch: Vec::new(),
        finished: false,
    };
    Ok((info, stream))
}
