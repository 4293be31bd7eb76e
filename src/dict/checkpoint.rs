//! Training checkpoints: `MODEL_DIR/checkpoints/ckpt-SSSSSSSSSS.bin`, the last two kept.
//!
//! Layout (little-endian): magic `PDCKPT\0\n`, version u32, reserved u32, payload length
//! u64, payload, XXH64 of everything before it. The payload is a sequence of fields written
//! by [`Writer`] and read back in the same order by [`Reader`]; its first field is the
//! training parameters as JSON, so a checkpoint names what it belongs to. Written as
//! temp + fsync + rename, so a kill leaves either the old set or the new one.

use crate::error::{Error, Location, Result};
use crate::io::AtomicFile;
use std::io::Write;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"PDCKPT\0\n";
/// Format version; bump on any payload change.
pub const VERSION: u32 = 3;
/// Checkpoints kept.
pub const KEEP: usize = 2;

/// Appends fields to a payload.
#[derive(Default)]
pub struct Writer(pub Vec<u8>);

impl Writer {
    /// A u64.
    pub fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// An f64, bit for bit.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    /// Bytes with their length.
    pub fn bytes(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.0.extend_from_slice(v);
    }
    /// f64s with their count.
    pub fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        for x in v {
            self.f64(*x);
        }
    }
    /// f32s with their count.
    pub fn f32s(&mut self, v: &[f32]) {
        self.u64(v.len() as u64);
        for x in v {
            self.0.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    }
    /// u64s with their count.
    pub fn u64s(&mut self, v: &[u64]) {
        self.u64(v.len() as u64);
        for x in v {
            self.u64(*x);
        }
    }
}

/// Reads fields back, failing (never panicking) on a short or inconsistent payload.
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn err(&self, what: &str) -> Error {
        Error::malformed(
            self.path,
            Location::Byte(self.pos as u64 + 24),
            format!("checkpoint payload: {what}"),
        )
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.buf.len() - self.pos < n {
            return Err(self.err("ends early"));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    /// A u64.
    pub fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    /// An f64.
    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn len(&mut self, elem: usize) -> Result<usize> {
        let n = self.u64()?;
        let left = (self.buf.len() - self.pos) as u64;
        if n.checked_mul(elem as u64).is_none_or(|b| b > left) {
            return Err(self.err(&format!("a length of {n} exceeds the file")));
        }
        Ok(n as usize)
    }
    /// Bytes.
    pub fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.len(1)?;
        self.take(n)
    }
    /// f64s, checking the count against `expect` when given.
    pub fn f64s(&mut self, expect: Option<usize>) -> Result<Vec<f64>> {
        let n = self.len(8)?;
        self.check(n, expect)?;
        (0..n).map(|_| self.f64()).collect()
    }
    /// f32s.
    pub fn f32s(&mut self, expect: Option<usize>) -> Result<Vec<f32>> {
        let n = self.len(4)?;
        self.check(n, expect)?;
        let b = self.take(n * 4)?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_bits(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect())
    }
    /// u64s.
    pub fn u64s(&mut self, expect: Option<usize>) -> Result<Vec<u64>> {
        let n = self.len(8)?;
        self.check(n, expect)?;
        (0..n).map(|_| self.u64()).collect()
    }
    fn check(&self, n: usize, expect: Option<usize>) -> Result<()> {
        match expect {
            Some(e) if e != n => Err(self.err(&format!("{n} values where {e} are expected"))),
            _ => Ok(()),
        }
    }
    /// Fails unless the whole payload was consumed.
    pub fn finish(&self) -> Result<()> {
        if self.pos != self.buf.len() {
            return Err(self.err("trailing bytes"));
        }
        Ok(())
    }
}

/// The checkpoint folder's name inside a model folder.
pub const SUBFOLDER: &str = "checkpoints";

/// The checkpoint folder of a model dir.
pub fn dir(model: &Path) -> PathBuf {
    model.join(SUBFOLDER)
}

fn name(step: u64) -> String {
    format!("ckpt-{step:010}.bin")
}

/// Checkpoints present, newest first, as (step, path).
pub fn list(model: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let d = dir(model);
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(&d) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(Error::io(&d, "cannot list", e)),
    };
    for e in entries {
        let e = e.map_err(|e| Error::io(&d, "cannot list", e))?;
        let n = e.file_name().to_string_lossy().into_owned();
        if let Some(step) = n
            .strip_prefix("ckpt-")
            .and_then(|s| s.strip_suffix(".bin"))
            .and_then(|s| s.parse::<u64>().ok())
        {
            out.push((step, e.path()));
        }
    }
    out.sort_by_key(|p| std::cmp::Reverse(p.0));
    Ok(out)
}

/// A checkpoint file's bytes: magic, version, a reserved u32, the payload length, the
/// payload, and the XXH64 of everything before it.
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let mut buf = Vec::with_capacity(payload.len() + 32);
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&VERSION.to_le_bytes());
    buf.extend_from_slice(&0u32.to_le_bytes());
    buf.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    buf.extend_from_slice(payload);
    let sum = twox_hash::XxHash64::oneshot(0, &buf);
    buf.extend_from_slice(&sum.to_le_bytes());
    buf
}

/// Writes the checkpoint for `step` and prunes all but the newest [`KEEP`].
pub fn write(model: &Path, step: u64, payload: &[u8]) -> Result<()> {
    let d = dir(model);
    std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, "cannot create", e))?;
    let path = d.join(name(step));
    let buf = frame(payload);
    let file = AtomicFile::create(&path)?;
    let mut h = file.handle()?;
    h.write_all(&buf)
        .map_err(|e| Error::io(file.temp_path(), "cannot write", e))?;
    drop(h);
    file.commit()?;
    for (_, old) in list(model)?.into_iter().skip(KEEP) {
        std::fs::remove_file(&old).map_err(|e| Error::io(&old, "cannot remove", e))?;
    }
    Ok(())
}

/// Reads and verifies one checkpoint file, returning its payload.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    let buf = std::fs::read(path).map_err(|e| Error::io(path, "cannot read", e))?;
    let at = |b: u64, what: &str| Error::malformed(path, Location::Byte(b), what.to_string());
    if buf.len() < 32 || &buf[..8] != MAGIC {
        return Err(at(0, "not a patchdict checkpoint (bad magic or too short)"));
    }
    let version = u32::from_le_bytes([buf[8], buf[9], buf[10], buf[11]]);
    if version != VERSION {
        return Err(at(
            8,
            &format!("checkpoint version {version}; this build reads {VERSION}"),
        ));
    }
    let mut l = [0u8; 8];
    l.copy_from_slice(&buf[16..24]);
    let len = u64::from_le_bytes(l);
    if len != buf.len() as u64 - 32 {
        return Err(at(16, "payload length disagrees with the file size"));
    }
    let body = buf.len() - 8;
    let mut s = [0u8; 8];
    s.copy_from_slice(&buf[body..]);
    if twox_hash::XxHash64::oneshot(0, &buf[..body]) != u64::from_le_bytes(s) {
        return Err(at(
            body as u64,
            "checksum mismatch: the checkpoint is corrupt",
        ));
    }
    Ok(buf[24..body].to_vec())
}

/// A reader over a verified payload.
pub fn reader<'a>(path: &'a Path, payload: &'a [u8]) -> Reader<'a> {
    Reader {
        buf: payload,
        pos: 0,
        path,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_prune_and_detect_corruption() {
        let dir = tempfile::tempdir().expect("tempdir");
        for step in 1..=4u64 {
            let mut w = Writer::default();
            w.bytes(b"{\"k\":1}");
            w.u64(step);
            w.f64s(&[1.5, -0.0, f64::MIN_POSITIVE]);
            w.f32s(&[3.25]);
            write(dir.path(), step, &w.0).expect("write");
        }
        let l = list(dir.path()).expect("list");
        assert_eq!(l.iter().map(|p| p.0).collect::<Vec<_>>(), vec![4, 3]);
        let p = read(&l[0].1).expect("read");
        let mut r = reader(&l[0].1, &p);
        assert_eq!(r.bytes().expect("b"), b"{\"k\":1}");
        assert_eq!(r.u64().expect("u"), 4);
        let f = r.f64s(Some(3)).expect("f");
        assert_eq!(f[1].to_bits(), (-0.0f64).to_bits());
        assert_eq!(r.f32s(None).expect("f32"), vec![3.25]);
        r.finish().expect("all read");
        // A flipped bit anywhere is caught by the checksum.
        let mut bytes = std::fs::read(&l[0].1).expect("raw");
        bytes[30] ^= 4;
        std::fs::write(&l[0].1, &bytes).expect("corrupt");
        let e = read(&l[0].1).expect_err("corrupt").to_string();
        assert!(
            e.contains("checksum") && e.contains("ckpt-0000000004.bin"),
            "{e}"
        );
        // A lying length inside a valid checksum is an error, not an allocation.
        let mut w = Writer::default();
        w.u64(u64::MAX / 2);
        let mut r = reader(&l[0].1, &w.0);
        assert!(r.f64s(None).is_err());
    }
}
