//! Sealed JSON: every JSON file patchdict writes (manifests, journals, `train.json`) ends
//! with an `"xxh64"` member, the XXH64 of the rest of its text, checked on every read.

use crate::error::{Error, Location, Result};
use crate::io::AtomicFile;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use twox_hash::XxHash64;

/// The key of the checksum that [`seal`] appends to every JSON file patchdict writes.
pub const SEAL_KEY: &str = "xxh64";

/// Appends `"xxh64": "…"`, the XXH64 of the pretty JSON `text` (an object ending in `\n}`),
/// as the object's last member. A flipped byte anywhere in the file then fails [`unseal`]:
/// JSON itself has no redundancy, and a changed digit in a count or a box would otherwise
/// parse as a different, valid manifest. Readers that ignore the key (Python's `json`,
/// DuckDB) still read the file as before.
pub fn seal(text: &[u8]) -> Result<Vec<u8>> {
    let sum = XxHash64::oneshot(0, text);
    // Only a non-empty object can take another member this way (all patchdict writes).
    let body = text
        .strip_suffix(b"\n}")
        .filter(|b| b.len() > 1)
        .ok_or_else(|| Error::Internal("seal: not a non-empty pretty JSON object".into()))?;
    let mut out = Vec::with_capacity(text.len() + 40);
    out.extend_from_slice(body);
    out.extend_from_slice(format!(",\n  \"{SEAL_KEY}\": \"{sum:016x}\"\n}}\n").as_bytes());
    Ok(out)
}

/// Checks and strips the checksum that [`seal`] added, returning the JSON as written.
pub fn unseal(path: &Path, bytes: &[u8]) -> Result<Vec<u8>> {
    let marker = format!(",\n  \"{SEAL_KEY}\": \"");
    let bad = |what: String| Error::malformed(path, Location::File, what);
    let tail = 16 + "\"\n}\n".len();
    let at = bytes
        .len()
        .checked_sub(tail + marker.len())
        .filter(|&at| &bytes[at..at + marker.len()] == marker.as_bytes())
        .filter(|&at| bytes.ends_with(b"\"\n}\n") && at + marker.len() + tail == bytes.len())
        .ok_or_else(|| {
            bad(format!(
                "no patchdict checksum at the end (the file is truncated, edited, or written \
                 by another program or an older patchdict: redo that stage); expected a last \
                 member \"{SEAL_KEY}\""
            ))
        })?;
    let stored = &bytes[at + marker.len()..at + marker.len() + 16];
    let mut text = bytes[..at].to_vec();
    text.extend_from_slice(b"\n}");
    // Compared as the exact 16 lowercase digits written, so that a flipped bit in the seal
    // itself (an `a` turned `A`) is caught too.
    let computed = format!("{:016x}", XxHash64::oneshot(0, &text));
    if stored != computed.as_bytes() {
        return Err(bad(format!(
            "checksum mismatch: stored {}, computed {computed}; the file was changed or \
             corrupted after patchdict wrote it",
            String::from_utf8_lossy(stored)
        )));
    }
    Ok(text)
}

/// Writes `value` as pretty JSON to `path`, atomically, sealed with its checksum.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_vec_pretty(value)
        .map_err(|e| Error::Internal(format!("cannot encode {}: {e}", path.display())))?;
    let file = AtomicFile::create(path)?;
    let mut h = file.handle()?;
    h.write_all(&seal(&text)?)
        .map_err(|e| Error::io(file.temp_path(), "cannot write", e))?;
    drop(h);
    file.commit()
}

/// Parses JSON that [`unseal`] has checked.
pub fn parse_json<T: for<'de> Deserialize<'de>>(path: &Path, text: &[u8]) -> Result<T> {
    serde_json::from_slice(text).map_err(|e| {
        Error::malformed(
            path,
            Location::Line(e.line() as u64),
            format!("not the patchdict file expected here: {e}"),
        )
    })
}

/// Reads JSON that [`write_json`] wrote, checking its checksum first.
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, "cannot read", e))?;
    parse_json(path, &unseal(path, &bytes)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        serde_json::to_vec_pretty(&serde_json::json!({"points": 1234, "name": "a"})).unwrap()
    }

    #[test]
    fn unseal_returns_exactly_what_seal_was_given() {
        let text = sample();
        let sealed = seal(&text).unwrap();
        assert!(sealed.ends_with(b"\"\n}\n"));
        assert!(String::from_utf8_lossy(&sealed).contains(SEAL_KEY));
        assert_eq!(unseal(Path::new("x.json"), &sealed).unwrap(), text);
    }

    #[test]
    fn a_flipped_byte_anywhere_is_refused() {
        let sealed = seal(&sample()).unwrap();
        for i in 0..sealed.len() {
            let mut bad = sealed.clone();
            bad[i] ^= 0x01;
            assert!(
                unseal(Path::new("x.json"), &bad).is_err(),
                "byte {i} flipped"
            );
        }
    }

    #[test]
    fn truncated_or_unsealed_text_is_refused() {
        let text = sample();
        let sealed = seal(&text).unwrap();
        assert!(unseal(Path::new("x.json"), &text).is_err());
        assert!(unseal(Path::new("x.json"), &sealed[..sealed.len() - 1]).is_err());
        assert!(seal(b"{}").is_err());
        assert!(seal(b"[1]").is_err());
    }

    #[test]
    fn write_json_then_read_json_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.json");
        let value = serde_json::json!({"a": [1.5, 2.0], "b": null});
        write_json(&path, &value).unwrap();
        let back: serde_json::Value = read_json(&path).unwrap();
        assert_eq!(back, value);
    }
}
