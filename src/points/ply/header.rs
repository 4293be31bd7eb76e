//! The PLY header: scalar types, elements and properties, the header parser, and where the
//! values patchdict reads sit in a vertex record ([`VertexLayout`]).

use crate::error::{Error, Location, Result};
use std::io::{BufRead, Read};
use std::path::Path;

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
    pub(super) fn name(self) -> &'static str {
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
    pub(super) fn parse_text(self, s: &str) -> Option<f64> {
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
    pub(super) type_name: String,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) struct Element {
    pub(super) name: String,
    pub(super) count: u64,
    pub(super) props: Vec<Property>,
}

impl Element {
    /// Bytes per record when no property is a list.
    pub(super) fn fixed_stride(&self) -> Option<usize> {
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
    pub(super) version: String,
    pub(super) elements: Vec<Element>,
    /// Byte offset of the first body byte.
    pub(super) data_start: u64,
    /// Index of the `vertex` element.
    pub(super) vertex: usize,
    /// Header lines, so body errors give file line numbers.
    pub(super) lines: u64,
}

/// Parses the header up to and including `end_header`, checking it names a vertex element.
pub(super) fn parse_header(path: &Path, read: &mut impl BufRead) -> Result<Header> {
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
pub(super) struct Field {
    /// Property index.
    pub(super) index: usize,
    /// Byte offset in a fixed-stride binary record.
    pub(super) offset: usize,
    /// The value's type.
    pub(super) kind: Scalar,
}

/// The vertex properties patchdict reads.
#[derive(Debug, Clone)]
pub(super) struct VertexLayout {
    /// Bytes per vertex when the element has no list property.
    pub(super) stride: Option<usize>,
    /// Where x, y and z sit.
    pub(super) xyz: [Field; 3],
    /// Where nx, ny and nz sit, when the vertices have normals.
    pub(super) normals: Option<[Field; 3]>,
    /// Where red, green and blue sit, when the vertices have colour.
    pub(super) rgb: Option<[Field; 3]>,
}

impl VertexLayout {
    /// Finds the properties patchdict reads in the vertex element `el`; x, y and z must be there.
    pub(super) fn new(path: &Path, el: &Element) -> Result<Self> {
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
