//! The PLY body, read value by value (ascii) or in bulk (binary): records, whole elements,
//! vertices into a [`PointChunk`], and the truncation and face-index errors.

use super::header::{Element, Encoding, Field, Header, PropKind, Scalar, VertexLayout};
use crate::error::{Error, Location, Result};
use crate::points::PointChunk;
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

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
