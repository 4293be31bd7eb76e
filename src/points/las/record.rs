//! The raw-byte decoder of LAS point records, shared by the LAS and LAZ streams: where the
//! fields sit in a record ([`RecordLayout`]) and the parallel pass that fills the columns.

use crate::error::{Error, Location, Result};
use crate::points::PointChunk;
use std::path::Path;

/// Where the fields patchdict reads sit in one point record.
#[derive(Debug, Clone, Copy)]
pub(super) struct RecordLayout {
    /// Bytes per record, extra bytes included.
    pub(super) len: usize,
    /// Offset of the classification byte.
    class_offset: usize,
    /// Mask applied to the classification byte (formats 0–5 keep flags in the top 3 bits).
    class_mask: u8,
    /// Offset of red (green and blue follow), when the format has colour.
    rgb_offset: Option<usize>,
    /// Scale and offset per axis.
    transforms: [(f64, f64); 3],
}

impl RecordLayout {
    /// The layout of point data record format `format` in records of `record_len` bytes;
    /// fails for an undefined format or a record too short for it.
    pub(super) fn new(
        path: &Path,
        format: u8,
        record_len: u16,
        transforms: [(f64, f64); 3],
    ) -> Result<Self> {
        // ASPRS LAS 1.4 R15, tables 7–17: the fixed part of each point data record format.
        let (min_len, rgb_offset) = match format {
            0 => (20, None),
            1 => (28, None),
            2 => (26, Some(20)),
            3 => (34, Some(28)),
            4 => (57, None),
            5 => (63, Some(28)),
            6 => (30, None),
            7 => (36, Some(30)),
            8 => (38, Some(30)),
            9 => (59, None),
            10 => (67, Some(30)),
            n => {
                return Err(Error::malformed(
                    path,
                    Location::Byte(104),
                    format!("point data record format {n} is not defined, expected 0 to 10"),
                ))
            }
        };
        if usize::from(record_len) < min_len {
            return Err(Error::malformed(
                path,
                Location::Byte(105),
                format!(
                    "point record length {record_len} is shorter than the {min_len} bytes point format {format} needs"
                ),
            ));
        }
        let (class_offset, class_mask) = if format >= 6 { (16, 0xFF) } else { (15, 0x1F) };
        Ok(RecordLayout {
            len: usize::from(record_len),
            class_offset,
            class_mask,
            rgb_offset,
            transforms,
        })
    }

    /// Appends the records in `bytes` (a whole number of records) to `out`.
    ///
    /// This is the hot path of every LAS/LAZ read. The columns are sized once, then one
    /// pass over the records fills them all (each record is touched once, while in cache),
    /// split across the rayon pool in halves down to [`PAR_RECORDS`]: the work is pure
    /// arithmetic on bytes already in memory, so two cores decode twice as fast. Every
    /// point lands at its own index, so the result does not depend on the thread count.
    pub(super) fn decode(&self, bytes: &[u8], out: &mut PointChunk) {
        let n = bytes.len() / self.len;
        let base = out.x.len();
        let grow = |v: &mut Vec<u16>| v.resize(base + n, 0);
        out.x.resize(base + n, 0.0);
        out.y.resize(base + n, 0.0);
        out.z.resize(base + n, 0.0);
        grow(&mut out.intensity);
        out.classification.resize(base + n, 0);
        if self.rgb_offset.is_some() {
            grow(&mut out.red);
            grow(&mut out.green);
            grow(&mut out.blue);
        }
        let cols = Columns {
            x: &mut out.x[base..],
            y: &mut out.y[base..],
            z: &mut out.z[base..],
            intensity: &mut out.intensity[base..],
            classification: &mut out.classification[base..],
            rgb: self.rgb_offset.map(|_| {
                (
                    &mut out.red[base..],
                    &mut out.green[base..],
                    &mut out.blue[base..],
                )
            }),
        };
        self.decode_into(&bytes[..n * self.len], cols);
    }

    fn decode_into(&self, bytes: &[u8], cols: Columns<'_>) {
        let n = cols.x.len();
        if n > PAR_RECORDS {
            let (left, right) = cols.split_at(n / 2);
            let (lb, rb) = bytes.split_at(n / 2 * self.len);
            rayon::join(
                || self.decode_into(lb, left),
                || self.decode_into(rb, right),
            );
            return;
        }
        let [(sx, ox), (sy, oy), (sz, oz)] = self.transforms;
        let (co, cm) = (self.class_offset, self.class_mask);
        let i32_at = |r: &[u8; 20], at: usize| {
            f64::from(i32::from_le_bytes([r[at], r[at + 1], r[at + 2], r[at + 3]]))
        };
        let Columns {
            x,
            y,
            z,
            intensity,
            classification,
            mut rgb,
        } = cols;
        for (i, rec) in bytes.chunks_exact(self.len).enumerate() {
            // Every format's record is at least 20 bytes (checked in `new`), and the fields
            // read here all sit in those first 20 bytes.
            let Some(r) = rec.first_chunk::<20>() else {
                continue;
            };
            x[i] = i32_at(r, 0) * sx + ox;
            y[i] = i32_at(r, 4) * sy + oy;
            z[i] = i32_at(r, 8) * sz + oz;
            intensity[i] = u16::from_le_bytes([r[12], r[13]]);
            classification[i] = r[co] & cm;
            if let (Some((red, green, blue)), Some(o)) = (rgb.as_mut(), self.rgb_offset) {
                if let Some(c) = rec.get(o..o + 6) {
                    red[i] = u16::from_le_bytes([c[0], c[1]]);
                    green[i] = u16::from_le_bytes([c[2], c[3]]);
                    blue[i] = u16::from_le_bytes([c[4], c[5]]);
                }
            }
        }
    }
}

/// Below this many records a chunk is decoded on one thread: splitting further costs more
/// than it saves.
const PAR_RECORDS: usize = 1 << 16;

/// Mutable views of the output columns for one run of records.
struct Columns<'a> {
    x: &'a mut [f64],
    y: &'a mut [f64],
    z: &'a mut [f64],
    intensity: &'a mut [u16],
    classification: &'a mut [u8],
    rgb: Option<(&'a mut [u16], &'a mut [u16], &'a mut [u16])>,
}

impl<'a> Columns<'a> {
    fn split_at(self, at: usize) -> (Columns<'a>, Columns<'a>) {
        let (x0, x1) = self.x.split_at_mut(at);
        let (y0, y1) = self.y.split_at_mut(at);
        let (z0, z1) = self.z.split_at_mut(at);
        let (i0, i1) = self.intensity.split_at_mut(at);
        let (c0, c1) = self.classification.split_at_mut(at);
        let (rgb0, rgb1) = match self.rgb {
            Some((r, g, b)) => {
                let (r0, r1) = r.split_at_mut(at);
                let (g0, g1) = g.split_at_mut(at);
                let (b0, b1) = b.split_at_mut(at);
                (Some((r0, g0, b0)), Some((r1, g1, b1)))
            }
            None => (None, None),
        };
        (
            Columns {
                x: x0,
                y: y0,
                z: z0,
                intensity: i0,
                classification: c0,
                rgb: rgb0,
            },
            Columns {
                x: x1,
                y: y1,
                z: z1,
                intensity: i1,
                classification: c1,
                rgb: rgb1,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(format: u8, len: usize, xyz: [i32; 3], intensity: u16, class: u8) -> Vec<u8> {
        let mut r = vec![0u8; len];
        for (k, v) in xyz.iter().enumerate() {
            r[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        r[12..14].copy_from_slice(&intensity.to_le_bytes());
        if format >= 6 {
            r[16] = class;
        } else {
            r[15] = class;
        }
        r
    }

    #[test]
    fn decode_applies_scale_offset_and_masks_legacy_classification() {
        let t = [(0.01, 100.0), (0.5, 0.0), (1.0, -3.0)];
        let layout = RecordLayout::new(Path::new("t.las"), 1, 30, t).unwrap();
        let mut bytes = record(1, 30, [150, -2, 7], 900, 0b1110_0010);
        bytes.extend(record(1, 30, [0, 4, 0], 1, 5));
        let mut out = PointChunk::default();
        layout.decode(&bytes, &mut out);
        assert_eq!(out.x, vec![101.5, 100.0]);
        assert_eq!(out.y, vec![-1.0, 2.0]);
        assert_eq!(out.z, vec![4.0, -3.0]);
        assert_eq!(out.intensity, vec![900, 1]);
        assert_eq!(
            out.classification,
            vec![2, 5],
            "flags in the top bits are masked"
        );
        assert!(out.red.is_empty());
    }

    #[test]
    fn decode_reads_full_classification_byte_and_rgb_for_format_7() {
        let t = [(1.0, 0.0); 3];
        let layout = RecordLayout::new(Path::new("t.las"), 7, 36, t).unwrap();
        let mut r = record(7, 36, [1, 2, 3], 0, 200);
        r[30..32].copy_from_slice(&65535u16.to_le_bytes());
        r[32..34].copy_from_slice(&2u16.to_le_bytes());
        r[34..36].copy_from_slice(&3u16.to_le_bytes());
        let mut out = PointChunk::default();
        layout.decode(&r, &mut out);
        assert_eq!(out.classification, vec![200]);
        assert_eq!((out.red[0], out.green[0], out.blue[0]), (65535, 2, 3));
    }

    #[test]
    fn short_record_length_and_unknown_format_are_rejected() {
        let t = [(1.0, 0.0); 3];
        let e = RecordLayout::new(Path::new("a.las"), 3, 20, t).unwrap_err();
        assert!(e.to_string().contains("shorter than the 34 bytes"), "{e}");
        let e = RecordLayout::new(Path::new("a.las"), 11, 80, t).unwrap_err();
        assert!(e.to_string().contains("format 11"), "{e}");
    }
}
