//! What every stage's parameters share: the typed [`ParamError`], byte sizes, and one
//! generic comparison of recorded against wanted parameters.
//!
//! Each stage declares its parameters once, as one type (`TileParams`, `PatchParams`,
//! `TrainParams`, `EncodeParams`, `ReportParams`): `Serialize + Deserialize + Default`, with
//! defaults from named constants and typed enums that implement `FromStr`. The command line
//! wraps that type (`#[command(flatten)]`), the TOML config of `patchdict run` deserialises
//! it, and `check()` validates it once into a checked type that the stage runs on and that
//! manifests and checkpoints record (STYLE.md: linfa's `Params → check() → ValidParams`).
//!
//! Resources (memory budgets, threads) are not parameters: they never change an output, so
//! they are passed beside the checked parameters and never recorded.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A parameter with a value it cannot take. `key` is the parameter's name as a config
/// writes it (`grid`); a front end renders it in its own words: the command line as
/// `--grid`, `patchdict run` as `grid` in `[[run]] name`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key} = {value}: expected {expected}")]
pub struct ParamError {
    /// The parameter, as named in a config file.
    pub key: &'static str,
    /// The value given, as written.
    pub value: String,
    /// What it must be.
    pub expected: String,
}

impl ParamError {
    /// `key = value` is not what it must be: `expected`.
    pub fn new(key: &'static str, value: impl fmt::Display, expected: impl Into<String>) -> Self {
        ParamError {
            key,
            value: value.to_string(),
            expected: expected.into(),
        }
    }

    /// The command-line flag for this parameter: `seed_spacing` → `--seed-spacing`.
    pub fn flag(&self) -> String {
        format!("--{}", self.key.replace('_', "-"))
    }

    /// The error in command-line words: `--grid 128: expected …`.
    pub fn for_cli(&self) -> String {
        format!("{} {}: expected {}", self.flag(), self.value, self.expected)
    }
}

/// A number as a message shows it: plainly in the usual range, in exponent form when very
/// large or very small (`1e300`, not three hundred digits).
pub fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e9).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// Checks that `value` is a finite number greater than zero.
pub fn positive(key: &'static str, value: f64) -> Result<f64, ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ParamError::new(key, num(value), "a finite number > 0"))
    }
}

/// Checks that `value` is a finite number at least zero.
pub fn non_negative(key: &'static str, value: f64) -> Result<f64, ParamError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(ParamError::new(key, num(value), "a finite number ≥ 0"))
    }
}

/// Checks that `value` lies in `lo..=hi`.
pub fn within<T: PartialOrd + fmt::Display + Copy>(
    key: &'static str,
    value: T,
    lo: T,
    hi: T,
) -> Result<T, ParamError> {
    if value >= lo && value <= hi {
        Ok(value)
    } else {
        Err(ParamError::new(
            key,
            value,
            format!("an integer from {lo} to {hi}"),
        ))
    }
}

/// Checks that `value` is at least `lo`.
pub fn at_least<T: PartialOrd + fmt::Display + Copy>(
    key: &'static str,
    value: T,
    lo: T,
) -> Result<T, ParamError> {
    if value >= lo {
        Ok(value)
    } else {
        Err(ParamError::new(key, value, format!("at least {lo}")))
    }
}

/// A number of bytes, written `512MiB`, `4GiB`, `2G`, `100M` or `4096`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ByteSize(pub u64);

impl ByteSize {
    /// `n` mebibytes.
    pub const fn mib(n: u64) -> Self {
        ByteSize(n << 20)
    }

    /// The number of bytes.
    pub const fn bytes(self) -> u64 {
        self.0
    }
}

impl FromStr for ByteSize {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim();
        let split = t
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(t.len());
        let (num, unit) = t.split_at(split);
        let v: f64 = num
            .parse()
            .map_err(|_| format!("{s:?} is not a size like 512MiB or 4GiB"))?;
        let mult: u64 = match unit.trim().to_ascii_lowercase().as_str() {
            "" | "b" => 1,
            "k" | "kb" | "kib" => 1 << 10,
            "m" | "mb" | "mib" => 1 << 20,
            "g" | "gb" | "gib" => 1 << 30,
            "t" | "tb" | "tib" => 1 << 40,
            other => {
                return Err(format!(
                    "unknown unit {other:?} in {s:?}; use KiB, MiB, GiB or TiB"
                ))
            }
        };
        let bytes = v * mult as f64;
        if !(bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64) {
            return Err(format!("{s:?} is not a usable size"));
        }
        Ok(ByteSize(bytes as u64))
    }
}

impl fmt::Display for ByteSize {
    /// The largest binary unit that divides the size exactly: `512MiB`, `1GiB`, `4097`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (shift, unit) in [(40, "TiB"), (30, "GiB"), (20, "MiB"), (10, "KiB")] {
            if self.0 >= 1 << shift && self.0.is_multiple_of(1 << shift) {
                return write!(f, "{}{unit}", self.0 >> shift);
            }
        }
        write!(f, "{}", self.0)
    }
}

impl Serialize for ByteSize {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ByteSize {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        /// A size as a string (`"512MiB"`) or a plain number of bytes.
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Text(String),
            Bytes(u64),
        }
        match Raw::deserialize(d)? {
            Raw::Text(t) => t.parse().map_err(serde::de::Error::custom),
            Raw::Bytes(0) => Err(serde::de::Error::custom("a size must be at least 1 byte")),
            Raw::Bytes(b) => Ok(ByteSize(b)),
        }
    }
}

/// Threads for a stage: `None` means every core. The output never depends on it.
pub fn threads_or_all(threads: Option<usize>) -> usize {
    threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1)
}

/// One parameter that differs between what a folder records and what is asked now.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    /// The parameter (dotted for nested members: `inputs.0.rows`).
    pub key: String,
    /// Its recorded value, as JSON.
    pub recorded: String,
    /// Its value now, as JSON.
    pub now: String,
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} recorded, {} now",
            self.key, self.recorded, self.now
        )
    }
}

/// Every parameter that differs between `recorded` and `now`, by name, in key order: the
/// one comparison behind every "made with other parameters" error.
pub fn differences<T: Serialize>(recorded: &T, now: &T) -> Vec<Difference> {
    fn walk(key: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<Difference>) {
        use serde_json::Value;
        let join = |k: &str| {
            if key.is_empty() {
                k.to_string()
            } else {
                format!("{key}.{k}")
            }
        };
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                for (k, v) in x {
                    walk(&join(k), v, y.get(k).unwrap_or(&Value::Null), out);
                }
                for (k, v) in y.iter().filter(|(k, _)| !x.contains_key(*k)) {
                    walk(&join(k), &Value::Null, v, out);
                }
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
                for (i, (u, v)) in x.iter().zip(y).enumerate() {
                    walk(&join(&i.to_string()), u, v, out);
                }
            }
            _ if a != b => out.push(Difference {
                key: key.to_string(),
                recorded: a.to_string(),
                now: b.to_string(),
            }),
            _ => {}
        }
    }
    let (Ok(a), Ok(b)) = (serde_json::to_value(recorded), serde_json::to_value(now)) else {
        return vec![Difference {
            key: String::new(),
            recorded: "(not representable as JSON)".into(),
            now: "(not representable as JSON)".into(),
        }];
    };
    let mut out = Vec::new();
    walk("", &a, &b, &mut out);
    out
}

/// The names of a parameter type's members, as its `Serialize` writes them (`None`
/// members included, as `null`): the keys a config table may use for it.
pub fn keys_of<T: Serialize + Default>() -> Vec<String> {
    match serde_json::to_value(T::default()) {
        Ok(serde_json::Value::Object(m)) => m.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_print() {
        assert_eq!("1GiB".parse(), Ok(ByteSize(1 << 30)));
        assert_eq!("512MiB".parse(), Ok(ByteSize(512 << 20)));
        assert_eq!("2g".parse(), Ok(ByteSize(2 << 30)));
        assert_eq!("1.5 GiB".parse(), Ok(ByteSize(3 << 29)));
        assert_eq!("4096".parse(), Ok(ByteSize(4096)));
        assert!("lots".parse::<ByteSize>().is_err());
        assert!("5 parsecs".parse::<ByteSize>().is_err());
        assert!("0".parse::<ByteSize>().is_err());
        assert_eq!(ByteSize(512 << 20).to_string(), "512MiB");
        assert_eq!(ByteSize(3 << 29).to_string(), "1536MiB");
        assert_eq!(ByteSize(4097).to_string(), "4097");
        let json = serde_json::to_string(&ByteSize::mib(64)).unwrap();
        assert_eq!(json, "\"64MiB\"");
        assert_eq!(
            serde_json::from_str::<ByteSize>(&json).unwrap(),
            ByteSize::mib(64)
        );
        assert_eq!(
            serde_json::from_str::<ByteSize>("1024").unwrap(),
            ByteSize(1024)
        );
        assert!(serde_json::from_str::<ByteSize>("0").is_err());
    }

    #[test]
    fn checks_name_the_key_and_the_flag() {
        let e = within("grid", 128usize, 2, 64).unwrap_err();
        assert_eq!(
            e.to_string(),
            "grid = 128: expected an integer from 2 to 64"
        );
        assert_eq!(e.for_cli(), "--grid 128: expected an integer from 2 to 64");
        assert_eq!(
            ParamError::new("seed_spacing", -1, "> 0").flag(),
            "--seed-spacing"
        );
        assert!(positive("radius", f64::NAN).is_err());
        assert!(positive("radius", 0.0).is_err());
        assert_eq!(positive("radius", 0.5), Ok(0.5));
        assert_eq!(
            at_least("knn", 2usize, 3).unwrap_err().expected,
            "at least 3"
        );
    }

    #[test]
    fn differences_name_each_member() {
        #[derive(Serialize)]
        struct P {
            radius: f64,
            grid: usize,
            inputs: Vec<(String, u64)>,
        }
        let a = P {
            radius: 0.5,
            grid: 16,
            inputs: vec![("a".into(), 1), ("b".into(), 2)],
        };
        let b = P {
            radius: 0.7,
            grid: 16,
            inputs: vec![("a".into(), 1), ("b".into(), 3)],
        };
        let d = differences(&a, &b);
        assert_eq!(d.len(), 2, "{d:?}");
        assert_eq!(d[0].key, "inputs.1.1");
        assert_eq!(d[1].to_string(), "radius: 0.5 recorded, 0.7 now");
        assert!(differences(&a, &a).is_empty());
    }
}
