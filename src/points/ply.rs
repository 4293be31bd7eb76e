//! PLY: ascii, binary little endian and binary big endian.
//!
//! The header is parsed in full (every scalar type under both name families, list
//! properties, comments, `obj_info`, `\r\n` line ends, runs of spaces). The body is walked
//! element by element in file order: elements before the vertices are skipped, the vertex
//! element is streamed in chunks, and the elements after it are read through to the end so
//! that truncation and out-of-range face indices are found (`info --verify`).
//!
//! A mesh without normals gets area-weighted vertex normals from its faces, accumulated out
//! of core by [`super::ply_normals`].
//!
//! Decision on odd-but-valid files: `bool` is not a PLY type, but some writers (pyntcloud)
//! emit it as one byte. It is accepted as a 1-byte unsigned value; such a property is never
//! one patchdict uses, so it is read past. Colour values are kept as written (0–255 for
//! `uchar`) and widened to u16; PLY `intensity` is not mapped (its type varies by writer).

use super::ply_normals::FaceNormals;
use super::{Attributes, FileInfo, Format, PlyInfo, PointChunk, ReadOptions};
use crate::error::{Error, Location, Result};
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// The most bytes a header may take before `end_header`; real headers are a few hundred.
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            // `bool` is not in the PLY spec; see the module docs for why it is accepted.
            "uchar" | "uint8" | "bool" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    pub(super) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    /// The PLY 1.0 name of the type, for messages.
    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Decodes one value from `b` (exactly `size()` bytes).
    #[inline]
    pub(super) fn decode(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:literal) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big_endian {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }

    /// Parses one ASCII token as this type, so a `float` value rounds exactly as a binary
    /// file would store it, and an integer out of the type's range is an error.
    fn parse_text(self, s: &str) -> Option<f64> {
        match self {
            Scalar::I8 => s.parse::<i8>().ok().map(f64::from),
            Scalar::U8 => s.parse::<u8>().ok().map(f64::from),
            Scalar::I16 => s.parse::<i16>().ok().map(f64::from),
            Scalar::U16 => s.parse::<u16>().ok().map(f64::from),
            Scalar::I32 => s.parse::<i32>().ok().map(f64::from),
            Scalar::U32 => s.parse::<u32>().ok().map(f64::from),
            Scalar::F32 => s.parse::<f32>().ok().map(f64::from),
            Scalar::F64 => s.parse::<f64>().ok(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct Property {
    pub(super) name: String,
    pub(super) kind: PropKind,
    /// The declaration as written, e.g. `list uchar int`.
    type_name: String,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct Element {
    pub(super) name: String,
    pub(super) count: u64,
    pub(super) props: Vec<Property>,
}

impl Element {
    /// Bytes per record when no property is a list.
    fn fixed_stride(&self) -> Option<usize> {
        self.props
            .iter()
            .map(|p| match p.kind {
                PropKind::Scalar(s) => Some(s.size()),
                PropKind::List { .. } => None,
            })
            .sum()
    }

    /// The list property that holds a face's vertex indices.
    pub(super) fn index_list(&self) -> Option<usize> {
        let lists = || {
            self.props
                .iter()
                .enumerate()
                .filter(|(_, p)| matches!(p.kind, PropKind::List { .. }))
        };
        lists()
            .find(|(_, p)| p.name == "vertex_indices" || p.name == "vertex_index")
            .or_else(|| lists().next())
            .map(|(i, _)| i)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug, Clone)]
pub(super) struct Header {
    pub(super) encoding: Encoding,
    version: String,
    pub(super) elements: Vec<Element>,
    /// Byte offset of the first body byte.
    pub(super) data_start: u64,
    /// Index of the `vertex` element.
    pub(super) vertex: usize,
    /// Header lines, so body errors give file line numbers.
    lines: u64,
}

fn parse_header(path: &Path, read: &mut impl BufRead) -> Result<Header> {
    let mut consumed = 0u64;
    let mut line_no = 0u64;
    let mut buf = Vec::new();
    let mut next_line = |buf: &mut Vec<u8>| -> Result<Option<(u64, String)>> {
        buf.clear();
        let n = read
            .by_ref()
            .take(MAX_HEADER_BYTES.saturating_sub(consumed) + 1)
            .read_until(b'\n', buf)
            .map_err(|e| Error::io(path, "cannot read", e))?;
        if n == 0 {
            return Ok(None);
        }
        consumed += n as u64;
        line_no += 1;
        if consumed > MAX_HEADER_BYTES {
            return Err(Error::malformed(
                path,
                Location::Byte(MAX_HEADER_BYTES),
                format!("no `end_header` line in the first {MAX_HEADER_BYTES} bytes"),
            ));
        }
        if buf.last() != Some(&b'\n') {
            return Err(Error::malformed(
                path,
                Location::Line(line_no),
                "the header ends without an `end_header` line",
            ));
        }
        let text = std::str::from_utf8(buf).map_err(|_| {
            Error::malformed(path, Location::Line(line_no), "the header line is not text")
        })?;
        Ok(Some((
            line_no,
            text.trim_end_matches(['\n', '\r']).to_string(),
        )))
    };
    let bad = |line: u64, what: String| Error::malformed(path, Location::Line(line), what);

    match next_line(&mut buf)? {
        Some((_, l)) if l == "ply" => {}
        _ => return Err(bad(1, "expected the first line to be `ply`".into())),
    }
    let (encoding, version) = match next_line(&mut buf)? {
        Some((n, l)) => {
            let w: Vec<&str> = l.split_whitespace().collect();
            let enc = match w.as_slice() {
                ["format", "ascii", _] => Encoding::Ascii,
                ["format", "binary_little_endian", _] => Encoding::BinaryLe,
                ["format", "binary_big_endian", _] => Encoding::BinaryBe,
                _ => return Err(bad(n, format!(
                    "expected `format ascii|binary_little_endian|binary_big_endian 1.0`, found `{l}`"
                ))),
            };
            (enc, w[2].to_string())
        }
        None => return Err(bad(2, "the header ends before its `format` line".into())),
    };
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some((n, l)) = next_line(&mut buf)? else {
            return Err(bad(
                line_no,
                "the header ends without an `end_header` line".into(),
            ));
        };
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["end_header"] => break,
            ["element", name, count] => {
                let count = count.parse::<u64>().map_err(|_| {
                    bad(
                        n,
                        format!("element `{name}` count `{count}` is not a non-negative integer"),
                    )
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            ["property", "list", ct, it, name] => {
                let (Some(count), Some(item)) = (Scalar::from_name(ct), Scalar::from_name(it))
                else {
                    return Err(bad(n, format!("unknown type in `{l}`: expected char, uchar, short, ushort, int, uint, float, double or int8…float64")));
                };
                if !count.is_integer() {
                    return Err(bad(
                        n,
                        format!("list count type `{ct}` must be an integer type"),
                    ));
                }
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad(n, "`property` before any `element`".into()))?;
                el.props.push(Property {
                    name: name.to_string(),
                    kind: PropKind::List { count, item },
                    type_name: format!("list {ct} {it}"),
                });
            }
            ["property", ty, name] => {
                let s = Scalar::from_name(ty).ok_or_else(|| {
                    bad(n, format!("unknown property type `{ty}`: expected char, uchar, short, ushort, int, uint, float, double or int8…float64"))
                })?;
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad(n, "`property` before any `element`".into()))?;
                el.props.push(Property {
                    name: name.to_string(),
                    kind: PropKind::Scalar(s),
                    type_name: ty.to_string(),
                });
            }
            _ => return Err(bad(n, format!("unexpected header line `{l}`"))),
        }
    }
    let vertex = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| {
            Error::malformed(path, Location::File, "no `element vertex` in the header")
        })?;
    Ok(Header {
        encoding,
        version,
        elements,
        data_start: consumed,
        vertex,
        lines: line_no,
    })
}

/// Where one value patchdict uses sits in a vertex record.
#[derive(Debug, Clone, Copy)]
struct Field {
    /// Property index.
    index: usize,
    /// Byte offset in a fixed-stride binary record.
    offset: usize,
    kind: Scalar,
}

/// The vertex properties patchdict reads.
#[derive(Debug, Clone)]
pub(super) struct VertexLayout {
    /// Bytes per vertex when the element has no list property.
    stride: Option<usize>,
    xyz: [Field; 3],
    normals: Option<[Field; 3]>,
    rgb: Option<[Field; 3]>,
}

impl VertexLayout {
    fn new(path: &Path, el: &Element) -> Result<Self> {
        let mut offset = 0;
        let mut fields = std::collections::HashMap::new();
        for (index, p) in el.props.iter().enumerate() {
            if let PropKind::Scalar(kind) = p.kind {
                fields.entry(p.name.as_str()).or_insert(Field {
                    index,
                    offset,
                    kind,
                });
                offset += kind.size();
            }
        }
        let get3 = |names: [&str; 3]| -> Option<[Field; 3]> {
            Some([
                *fields.get(names[0])?,
                *fields.get(names[1])?,
                *fields.get(names[2])?,
            ])
        };
        let xyz = get3(["x", "y", "z"]).ok_or_else(|| {
            Error::malformed(
                path,
                Location::File,
                "the vertex element lacks scalar `x`, `y` and `z` properties",
            )
        })?;
        Ok(VertexLayout {
            stride: el.fixed_stride(),
            xyz,
            normals: get3(["nx", "ny", "nz"]),
            rgb: get3(["red", "green", "blue"])
                .or_else(|| get3(["diffuse_red", "diffuse_green", "diffuse_blue"])),
        })
    }
}

/// The body of a PLY file, read value by value or in bulk.
pub(super) struct Body {
    path: PathBuf,
    read: BufReader<File>,
    encoding: Encoding,
    /// Bytes consumed from the start of the file (binary error locations).
    pos: u64,
    /// Current line (ascii error locations).
    line: u64,
    /// The 1-based line of the token in `token`.
    token_line: u64,
    token: Vec<u8>,
}

/// The outcome of reading one value.
enum Value {
    Got(f64),
    Eof,
}

impl Body {
    pub(super) fn new(path: &Path, header: &Header) -> Result<Self> {
        let mut file = File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
        file.seek(SeekFrom::Start(header.data_start))
            .map_err(|e| Error::io(path, "cannot seek", e))?;
        Ok(Body {
            path: path.to_path_buf(),
            read: BufReader::with_capacity(1 << 20, file),
            encoding: header.encoding,
            pos: header.data_start,
            line: header.lines,
            token_line: header.lines,
            token: Vec::new(),
        })
    }

    fn location(&self) -> Location {
        match self.encoding {
            Encoding::Ascii => Location::Line(self.token_line),
            _ => Location::Byte(self.pos),
        }
    }

    fn big_endian(&self) -> bool {
        self.encoding == Encoding::BinaryBe
    }

    /// Reads bytes until `buf` is full or the file ends; returns how many it got.
    fn fill(&mut self, buf: &mut [u8]) -> Result<usize> {
        let mut got = 0;
        while got < buf.len() {
            match self.read.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(Error::io(&self.path, "cannot read", e)),
            }
        }
        self.pos += got as u64;
        Ok(got)
    }

    /// Reads the next whitespace-separated ASCII token into `self.token`; false at EOF.
    fn next_token(&mut self) -> Result<bool> {
        self.token.clear();
        loop {
            let buf = self
                .read
                .fill_buf()
                .map_err(|e| Error::io(&self.path, "cannot read", e))?;
            if buf.is_empty() {
                return Ok(!self.token.is_empty());
            }
            let mut used = 0;
            let mut done = false;
            for &b in buf {
                if b.is_ascii_whitespace() {
                    if b == b'\n' {
                        self.line += 1;
                    }
                    used += 1;
                    if !self.token.is_empty() {
                        done = true;
                        break;
                    }
                } else {
                    if self.token.len() >= 64 {
                        // No number is this long: stop before a binary blob fills memory.
                        done = true;
                        break;
                    }
                    if self.token.is_empty() {
                        self.token_line = self.line + 1;
                    }
                    self.token.push(b);
                    used += 1;
                }
            }
            self.read.consume(used);
            self.pos += used as u64;
            if done {
                return Ok(true);
            }
        }
    }

    fn value(&mut self, kind: Scalar) -> Result<Value> {
        if self.encoding == Encoding::Ascii {
            if !self.next_token()? {
                return Ok(Value::Eof);
            }
            let at = Location::Line(self.token_line);
            let text = std::str::from_utf8(&self.token).unwrap_or("");
            return kind.parse_text(text).map(Value::Got).ok_or_else(|| {
                Error::malformed(
                    &self.path,
                    at,
                    format!(
                        "`{}` is not a valid {} value",
                        String::from_utf8_lossy(&self.token),
                        kind.name()
                    ),
                )
            });
        }
        let mut b = [0u8; 8];
        let n = kind.size();
        if self.fill(&mut b[..n])? < n {
            return Ok(Value::Eof);
        }
        Ok(Value::Got(kind.decode(&b[..n], self.big_endian())))
    }

    /// Reads one whole record of `el` into `values` (list properties give NaN) and, when
    /// `list` names a list property, its items into `items`. False at a clean EOF before
    /// the record is complete (the caller reports the truncation).
    fn record(
        &mut self,
        el: &Element,
        values: &mut Vec<f64>,
        list: Option<usize>,
        items: &mut Vec<u64>,
    ) -> Result<bool> {
        values.clear();
        items.clear();
        for (pi, p) in el.props.iter().enumerate() {
            match p.kind {
                PropKind::Scalar(kind) => match self.value(kind)? {
                    Value::Got(v) => values.push(v),
                    Value::Eof => return Ok(false),
                },
                PropKind::List { count, item } => {
                    let n = match self.value(count)? {
                        Value::Got(v) => v,
                        Value::Eof => return Ok(false),
                    };
                    if n < 0.0 {
                        return Err(Error::malformed(
                            &self.path,
                            self.location(),
                            format!("negative list length {n} in `{}`", p.name),
                        ));
                    }
                    values.push(f64::NAN);
                    let keep = list == Some(pi);
                    for _ in 0..n as u64 {
                        match self.value(item)? {
                            Value::Got(v) if keep => {
                                if v < 0.0 || v.fract() != 0.0 {
                                    return Err(Error::malformed(
                                        &self.path,
                                        self.location(),
                                        format!("vertex index {v} in `{}` is not a non-negative integer", p.name),
                                    ));
                                }
                                items.push(v as u64);
                            }
                            Value::Got(_) => {}
                            Value::Eof => return Ok(false),
                        }
                    }
                }
            }
        }
        Ok(true)
    }

    /// Skips every record of `el`.
    pub(super) fn skip_element(&mut self, el: &Element) -> Result<()> {
        if self.encoding != Encoding::Ascii {
            if let Some(stride) = el.fixed_stride() {
                let bytes = (stride as u64).checked_mul(el.count);
                let mut sink = std::io::sink();
                let got = match bytes {
                    Some(b) => std::io::copy(&mut self.read.by_ref().take(b), &mut sink)
                        .map_err(|e| Error::io(&self.path, "cannot read", e))?,
                    None => 0,
                };
                self.pos += got;
                if Some(got) != bytes {
                    return Err(truncated(&self.path, el, got / stride.max(1) as u64));
                }
                return Ok(());
            }
        }
        self.walk_element(el, None, |_, _| Ok(()))
    }

    /// Reads every record of `el`, handing the items of its index list (when `list` names
    /// one) to `on_record` with the record number.
    pub(super) fn walk_element(
        &mut self,
        el: &Element,
        list: Option<usize>,
        mut on_record: impl FnMut(u64, &[u64]) -> Result<()>,
    ) -> Result<()> {
        let (mut values, mut items) = (Vec::new(), Vec::new());
        for i in 0..el.count {
            if !self.record(el, &mut values, list, &mut items)? {
                return Err(truncated(&self.path, el, i));
            }
            on_record(i, &items)?;
        }
        Ok(())
    }

    /// Reads up to `n` vertices into `out` (x, y, z, and normals/colour per `layout`).
    /// Returns how many it read; fewer than `n` means the data ended.
    pub(super) fn vertices(
        &mut self,
        el: &Element,
        layout: &VertexLayout,
        n: usize,
        scratch: &mut Vec<u8>,
        out: &mut PointChunk,
    ) -> Result<usize> {
        match (self.encoding, layout.stride) {
            (Encoding::Ascii, _) | (_, None) => self.vertices_by_record(el, layout, n, out),
            (_, Some(stride)) => {
                scratch.resize(n * stride, 0);
                let got = self.fill(scratch)? / stride;
                let be = self.big_endian();
                let recs = || scratch[..got * stride].chunks_exact(stride);
                let col = |f: Field| recs().map(move |r| f.kind.decode(&r[f.offset..], be));
                let [fx, fy, fz] = layout.xyz;
                out.x.extend(col(fx));
                out.y.extend(col(fy));
                out.z.extend(col(fz));
                if let Some([a, b, c]) = layout.normals {
                    out.nx.extend(col(a).map(|v| v as f32));
                    out.ny.extend(col(b).map(|v| v as f32));
                    out.nz.extend(col(c).map(|v| v as f32));
                }
                if let Some([r, g, b]) = layout.rgb {
                    out.red.extend(col(r).map(|v| v as u16));
                    out.green.extend(col(g).map(|v| v as u16));
                    out.blue.extend(col(b).map(|v| v as u16));
                }
                Ok(got)
            }
        }
    }

    fn vertices_by_record(
        &mut self,
        el: &Element,
        layout: &VertexLayout,
        n: usize,
        out: &mut PointChunk,
    ) -> Result<usize> {
        let (mut values, mut items) = (Vec::with_capacity(el.props.len()), Vec::new());
        for got in 0..n {
            if !self.record(el, &mut values, None, &mut items)? {
                return Ok(got);
            }
            let [fx, fy, fz] = layout.xyz;
            out.x.push(values[fx.index]);
            out.y.push(values[fy.index]);
            out.z.push(values[fz.index]);
            if let Some([a, b, c]) = layout.normals {
                out.nx.push(values[a.index] as f32);
                out.ny.push(values[b.index] as f32);
                out.nz.push(values[c.index] as f32);
            }
            if let Some([r, g, b]) = layout.rgb {
                out.red.push(values[r.index] as u16);
                out.green.push(values[g.index] as u16);
                out.blue.push(values[b.index] as u16);
            }
        }
        Ok(n)
    }
}

pub(super) fn truncated(path: &Path, el: &Element, read: u64) -> Error {
    Error::Truncated {
        path: path.to_path_buf(),
        what: match el.name.as_str() {
            "vertex" => "vertex",
            "face" => "face",
            _ => "record",
        },
        read,
        expected: el.count,
        detail: (el.name != "vertex" && el.name != "face")
            .then(|| format!("in element `{}`", el.name)),
    }
}

/// Checks a face's vertex indices against the vertex count.
pub(super) fn check_face(path: &Path, face: u64, items: &[u64], vertices: u64) -> Result<()> {
    match items.iter().find(|&&i| i >= vertices) {
        Some(bad) => Err(Error::malformed(
            path,
            Location::Record {
                what: "face",
                index: face,
            },
            format!("vertex index {bad} is out of range: the file has {vertices} vertices"),
        )),
        None => Ok(()),
    }
}

enum Normals {
    /// None, or stored in the vertex element.
    Stored,
    /// To be computed from the faces on the first read.
    Pending(Option<PathBuf>),
    Computed(FaceNormals),
}

/// The streaming PLY reader.
pub(super) struct PlyStream {
    path: PathBuf,
    header: Header,
    layout: VertexLayout,
    body: Option<Body>,
    normals: Normals,
    next: u64,
    scratch: Vec<u8>,
    finished: bool,
}

impl PlyStream {
    pub(super) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<usize> {
        if self.finished {
            return Ok(0);
        }
        if let Normals::Pending(dir) = &self.normals {
            let computed = FaceNormals::compute(&self.path, &self.header, &self.layout, dir)?;
            self.normals = Normals::Computed(computed);
        }
        let body = match &mut self.body {
            Some(b) => b,
            None => {
                let mut b = Body::new(&self.path, &self.header)?;
                for el in &self.header.elements[..self.header.vertex] {
                    b.skip_element(el)?;
                }
                self.body.insert(b)
            }
        };
        let el = &self.header.elements[self.header.vertex];
        if self.next >= el.count {
            self.finish()?;
            return Ok(0);
        }
        let n = (max as u64).min(el.count - self.next) as usize;
        let got = body.vertices(el, &self.layout, n, &mut self.scratch, out)?;
        if let Normals::Computed(normals) = &self.normals {
            normals.fill(self.next, got, out);
        }
        self.next += got as u64;
        if got < n {
            return Err(truncated(&self.path, el, self.next));
        }
        Ok(got)
    }

    /// Reads the elements after the vertices to the end, checking face indices, unless the
    /// face-normal pass already did.
    fn finish(&mut self) -> Result<()> {
        self.finished = true;
        if matches!(self.normals, Normals::Computed(_)) {
            return Ok(());
        }
        let Some(body) = self.body.as_mut() else {
            return Ok(());
        };
        let vertices = self.header.elements[self.header.vertex].count;
        for el in &self.header.elements[self.header.vertex + 1..] {
            if el.name == "face" {
                let path = &self.path;
                body.walk_element(el, el.index_list(), |i, items| {
                    check_face(path, i, items, vertices)
                })?;
            } else {
                body.skip_element(el)?;
            }
        }
        Ok(())
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn header(text: &str) -> Result<Header> {
        parse_header(
            Path::new("t.ply"),
            &mut Cursor::new(text.as_bytes().to_vec()),
        )
    }

    #[test]
    fn header_accepts_both_type_families_crlf_comments_and_spaces() {
        let h = header(
            "ply\r\nformat binary_big_endian 1.0\r\ncomment hi\r\nobj_info x\r\n\
             element vertex    3\r\nproperty float32 x\r\nproperty double y\r\nproperty int16 z\r\n\
             property uint8 red\r\nproperty uchar green\r\nproperty ushort blue\r\n\
             element face 1\r\nproperty list uint8 uint32 vertex_indices\r\nend_header\r\n",
        )
        .unwrap();
        assert_eq!(h.encoding, Encoding::BinaryBe);
        assert_eq!(h.elements[0].count, 3);
        assert_eq!(h.elements[0].fixed_stride(), Some(4 + 8 + 2 + 1 + 1 + 2));
        assert_eq!(h.elements[1].index_list(), Some(0));
        assert!(h.data_start > 100);
    }

    #[test]
    fn header_errors_name_the_line() {
        let e = header("ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n")
            .unwrap_err();
        assert!(
            e.to_string().contains("line 4") && e.to_string().contains("quad"),
            "{e}"
        );
        let e = header("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n").unwrap_err();
        assert!(e.to_string().contains("end_header"), "{e}");
        let e = header("ply\nformat xml 1.0\n").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        let e = header("ply\nformat ascii 1.0\nelement vertex -5\nend_header\n").unwrap_err();
        assert!(e.to_string().contains("-5"), "{e}");
        let e = header(
            "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int v\nend_header\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("no `element vertex`"), "{e}");
    }

    #[test]
    fn scalars_decode_in_both_endiannesses_and_parse_as_their_type() {
        assert_eq!(Scalar::I16.decode(&[0xFF, 0xFE], true), -2.0);
        assert_eq!(Scalar::I16.decode(&[0xFE, 0xFF], false), -2.0);
        assert_eq!(Scalar::F32.decode(&1.5f32.to_be_bytes(), true), 1.5);
        assert_eq!(Scalar::U32.decode(&7u32.to_le_bytes(), false), 7.0);
        assert_eq!(Scalar::I8.decode(&[0x80], false), -128.0);
        assert_eq!(Scalar::F32.parse_text("0.1"), Some(f64::from(0.1f32)));
        assert_eq!(Scalar::U8.parse_text("256"), None);
        assert_eq!(Scalar::I32.parse_text("1.5"), None);
    }
}
