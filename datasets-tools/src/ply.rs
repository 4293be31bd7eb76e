//! A small streaming PLY writer (ascii, binary little endian, binary big endian).
//!
//! Hand-written so that the test data exercises exactly the layout we choose, byte for byte:
//! the header is declared up front, then values are pushed row by row without buffering the
//! element in memory.

use clap::ValueEnum;
use std::io::{self, Write};

/// The three PLY body encodings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Encoding {
    #[value(name = "ascii")]
    Ascii,
    #[value(name = "binary_little_endian")]
    BinaryLittleEndian,
    #[value(name = "binary_big_endian")]
    BinaryBigEndian,
}

impl Encoding {
    /// The word used on the header's `format` line.
    pub fn name(self) -> &'static str {
        match self {
            Encoding::Ascii => "ascii",
            Encoding::BinaryLittleEndian => "binary_little_endian",
            Encoding::BinaryBigEndian => "binary_big_endian",
        }
    }
}

/// The scalar types this tool writes, by their PLY names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScalarType {
    Uchar,
    Int,
    Float,
}

impl ScalarType {
    fn name(self) -> &'static str {
        match self {
            ScalarType::Uchar => "uchar",
            ScalarType::Int => "int",
            ScalarType::Float => "float",
        }
    }
}

/// One `property` line of an element.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Property {
    Scalar(ScalarType, &'static str),
    /// `property list <count> <item> <name>`.
    List(ScalarType, ScalarType, &'static str),
}

/// One `element` with its row count and properties.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Element {
    pub name: &'static str,
    pub count: u64,
    pub properties: Vec<Property>,
}

/// The `x y z` float properties every vertex element here starts with.
pub fn xyz_properties() -> Vec<Property> {
    ["x", "y", "z"]
        .into_iter()
        .map(|n| Property::Scalar(ScalarType::Float, n))
        .collect()
}

/// The `nx ny nz` float normal properties.
pub fn normal_properties() -> Vec<Property> {
    ["nx", "ny", "nz"]
        .into_iter()
        .map(|n| Property::Scalar(ScalarType::Float, n))
        .collect()
}

/// Writes the header, then the body one value at a time.
///
/// The caller pushes values in the declared order and ends each row with [`PlyWriter::end_row`];
/// in ascii that ends the line, in binary it does nothing.
pub struct PlyWriter<W: Write> {
    out: W,
    encoding: Encoding,
    /// In ascii, whether the next value needs a separating space.
    mid_row: bool,
}

impl<W: Write> PlyWriter<W> {
    /// Writes the header (`ply`, `format`, comments, elements, `end_header`).
    pub fn new(
        mut out: W,
        encoding: Encoding,
        comments: &[String],
        elements: &[Element],
    ) -> io::Result<Self> {
        writeln!(out, "ply")?;
        writeln!(out, "format {} 1.0", encoding.name())?;
        for c in comments {
            writeln!(out, "comment {c}")?;
        }
        for e in elements {
            writeln!(out, "element {} {}", e.name, e.count)?;
            for p in &e.properties {
                match p {
                    Property::Scalar(t, n) => writeln!(out, "property {} {n}", t.name())?,
                    Property::List(c, t, n) => {
                        writeln!(out, "property list {} {} {n}", c.name(), t.name())?
                    }
                }
            }
        }
        writeln!(out, "end_header")?;
        Ok(PlyWriter {
            out,
            encoding,
            mid_row: false,
        })
    }

    /// Writes one value: ascii as a token, binary as raw bytes in the file's byte order.
    fn put<const N: usize>(
        &mut self,
        text: impl std::fmt::Display,
        le: [u8; N],
        be: [u8; N],
    ) -> io::Result<()> {
        match self.encoding {
            Encoding::Ascii => {
                if self.mid_row {
                    self.out.write_all(b" ")?;
                }
                self.mid_row = true;
                write!(self.out, "{text}")
            }
            Encoding::BinaryLittleEndian => self.out.write_all(&le),
            Encoding::BinaryBigEndian => self.out.write_all(&be),
        }
    }

    /// A `float`. Rust's `Display` for f32 prints the shortest text that reads back to the
    /// same f32, so ascii files round-trip exactly.
    pub fn f32(&mut self, v: f32) -> io::Result<()> {
        self.put(v, v.to_le_bytes(), v.to_be_bytes())
    }

    /// An `int`.
    pub fn i32(&mut self, v: i32) -> io::Result<()> {
        self.put(v, v.to_le_bytes(), v.to_be_bytes())
    }

    /// A `uchar`.
    pub fn u8(&mut self, v: u8) -> io::Result<()> {
        self.put(v, [v], [v])
    }

    /// Three floats, e.g. a position or a normal.
    pub fn f32x3(&mut self, v: [f32; 3]) -> io::Result<()> {
        v.into_iter().try_for_each(|c| self.f32(c))
    }

    /// A `list uchar int` value: the count, then the indices.
    pub fn index_list(&mut self, indices: &[i32]) -> io::Result<()> {
        // Faces here have 3 or 4 corners, far below the uchar limit.
        self.u8(indices.len() as u8)?;
        indices.iter().try_for_each(|&i| self.i32(i))
    }

    /// Ends the current row.
    pub fn end_row(&mut self) -> io::Result<()> {
        if self.encoding == Encoding::Ascii {
            self.out.write_all(b"\n")?;
            self.mid_row = false;
        }
        Ok(())
    }

    /// Flushes and returns the output.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(encoding: Encoding) -> Vec<u8> {
        let elements = [
            Element {
                name: "vertex",
                count: 1,
                properties: xyz_properties(),
            },
            Element {
                name: "face",
                count: 1,
                properties: vec![Property::List(
                    ScalarType::Uchar,
                    ScalarType::Int,
                    "vertex_indices",
                )],
            },
        ];
        let mut w = PlyWriter::new(Vec::new(), encoding, &["test".into()], &elements).unwrap();
        w.f32x3([1.0, -0.5, 0.1]).unwrap();
        w.end_row().unwrap();
        w.index_list(&[0, 1, 256]).unwrap();
        w.end_row().unwrap();
        w.finish().unwrap()
    }

    const HEADER: &str = "element vertex 1\nproperty float x\nproperty float y\n\
        property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n";

    #[test]
    fn ascii_layout() {
        let text = String::from_utf8(tiny(Encoding::Ascii)).unwrap();
        let expected =
            format!("ply\nformat ascii 1.0\ncomment test\n{HEADER}1 -0.5 0.1\n3 0 1 256\n");
        assert_eq!(text, expected);
    }

    #[test]
    fn big_endian_really_swaps_bytes() {
        let bytes = tiny(Encoding::BinaryBigEndian);
        let head = format!("ply\nformat binary_big_endian 1.0\ncomment test\n{HEADER}");
        assert!(bytes.starts_with(head.as_bytes()));
        let body = &bytes[head.len()..];
        assert_eq!(&body[0..4], &[0x3F, 0x80, 0x00, 0x00]); // 1.0f32
        assert_eq!(&body[4..8], &[0xBF, 0x00, 0x00, 0x00]); // -0.5f32
        assert_eq!(body[12], 3);
        assert_eq!(&body[21..25], &[0x00, 0x00, 0x01, 0x00]); // 256i32
        assert_eq!(body.len(), 12 + 1 + 12);
    }

    #[test]
    fn little_endian_body() {
        let bytes = tiny(Encoding::BinaryLittleEndian);
        let head = format!("ply\nformat binary_little_endian 1.0\ncomment test\n{HEADER}");
        let body = &bytes[head.len()..];
        assert_eq!(&body[0..4], &[0x00, 0x00, 0x80, 0x3F]);
        assert_eq!(&body[21..25], &[0x00, 0x01, 0x00, 0x00]);
    }
}
