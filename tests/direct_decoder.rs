//! The direct signal decoder (`dict::pages`) against the Arrow path: on Parquet files of
//! every kind the parquet crate can write (page v1 and v2, PLAIN and dictionary values,
//! uncompressed and zstd, fixed-size and plain lists, f32 and f64, rows split over small
//! pages), the rows must be bit-identical, and the direct decoder must be the one reading
//! them; where it cannot (BYTE_STREAM_SPLIT, nulls, ragged rows, NaN), it must hand over to
//! the Arrow path at the right row, so that the result, or the error, is the Arrow path's.

use arrow_array::builder::{FixedSizeListBuilder, Float32Builder, Float64Builder, ListBuilder};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::{WriterProperties, WriterVersion};
use parquet::schema::types::ColumnPath;
use patchdict::dict::pages::{arrow_rows, direct_rows};
use patchdict::dict::signals::SignalSet;
use std::path::Path;
use std::sync::Arc;

const N: usize = 16;

/// Row `r`'s values: a few distinct values repeat (so dictionaries are used), the rest
/// vary.
fn value(r: usize, j: usize, distinct: usize) -> f64 {
    if distinct > 0 {
        ((r * 7 + j * 3) % distinct) as f64 * 0.25 - 1.0
    } else {
        (r as f64 * 0.37 + j as f64).sin() * 1e3
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Fixed,
    List,
}

struct Case {
    name: &'static str,
    kind: Kind,
    f64: bool,
    nullable: bool,
    rows: usize,
    distinct: usize,
    props: WriterProperties,
    /// Which row, if any, to spoil, and how.
    spoil: Option<(usize, Spoil)>,
}

#[derive(Clone, Copy, PartialEq)]
enum Spoil {
    Null,
    Short,
    NaN,
}

fn write(path: &Path, c: &Case) {
    let item_ty = if c.f64 {
        DataType::Float64
    } else {
        DataType::Float32
    };
    let item = Arc::new(Field::new("item", item_ty.clone(), c.nullable));
    let col: ArrayRef = match (c.kind, c.f64) {
        (Kind::Fixed, false) => {
            let mut b =
                FixedSizeListBuilder::new(Float32Builder::new(), N as i32).with_field(item.clone());
            for r in 0..c.rows {
                let spoil = c.spoil.filter(|s| s.0 == r).map(|s| s.1);
                for j in 0..N {
                    let v = if spoil == Some(Spoil::NaN) && j == 3 {
                        f32::NAN
                    } else {
                        value(r, j, c.distinct) as f32
                    };
                    b.values().append_value(v);
                }
                b.append(spoil != Some(Spoil::Null));
            }
            Arc::new(b.finish())
        }
        (Kind::Fixed, true) => {
            let mut b =
                FixedSizeListBuilder::new(Float64Builder::new(), N as i32).with_field(item.clone());
            for r in 0..c.rows {
                for j in 0..N {
                    b.values().append_value(value(r, j, c.distinct));
                }
                b.append(true);
            }
            Arc::new(b.finish())
        }
        (Kind::List, _) => {
            let mut b = ListBuilder::new(Float32Builder::new()).with_field(item.clone());
            for r in 0..c.rows {
                let spoil = c.spoil.filter(|s| s.0 == r).map(|s| s.1);
                let len = if spoil == Some(Spoil::Short) {
                    N - 1
                } else {
                    N
                };
                for j in 0..len {
                    b.values().append_value(value(r, j, c.distinct) as f32);
                }
                b.append(spoil != Some(Spoil::Null));
            }
            Arc::new(b.finish())
        }
    };
    let schema = Arc::new(Schema::new(vec![Field::new(
        "coeffs",
        col.data_type().clone(),
        c.nullable || c.spoil.is_some_and(|s| s.1 == Spoil::Null),
    )]));
    let batch = RecordBatch::try_new(schema.clone(), vec![col]).expect("batch");
    let f = std::fs::File::create(path).expect("create");
    let mut w = ArrowWriter::try_new(f, schema, Some(c.props.clone())).expect("writer");
    // Several writes: several pages and row groups.
    let step = 300.min(c.rows.max(1));
    let mut at = 0;
    while at < c.rows {
        let len = step.min(c.rows - at);
        w.write(&batch.slice(at, len)).expect("write");
        at += len;
    }
    w.close().expect("close");
}

fn props() -> parquet::file::properties::WriterPropertiesBuilder {
    WriterProperties::builder().set_max_row_group_row_count(Some(1000))
}

fn cases() -> Vec<Case> {
    let base = |name, props: WriterProperties| Case {
        name,
        kind: Kind::Fixed,
        f64: false,
        nullable: false,
        rows: 2500,
        distinct: 0,
        props,
        spoil: None,
    };
    let zstd = Compression::ZSTD(ZstdLevel::default());
    let v2 = WriterVersion::PARQUET_2_0;
    vec![
        base("v1-plain", props().set_dictionary_enabled(false).build()),
        base(
            "v1-plain-zstd",
            props()
                .set_dictionary_enabled(false)
                .set_compression(zstd)
                .build(),
        ),
        base(
            "v2-plain-zstd",
            props()
                .set_dictionary_enabled(false)
                .set_writer_version(v2)
                .set_compression(zstd)
                .build(),
        ),
        // Snappy: pyarrow's and DuckDB's default codec.
        base(
            "v1-dict-snappy",
            props().set_compression(Compression::SNAPPY).build(),
        ),
        base(
            "v2-plain-uncompressed",
            props()
                .set_dictionary_enabled(false)
                .set_writer_version(v2)
                .build(),
        ),
        // Varied values: the dictionary overflows and the writer falls back to PLAIN
        // within the chunk (as pyarrow's default does on real signals).
        base(
            "v1-dict-overflow",
            props().set_dictionary_page_size_limit(4096).build(),
        ),
        Case {
            distinct: 11,
            ..base("v1-dict", props().set_compression(zstd).build())
        },
        Case {
            distinct: 300,
            ..base("v2-dict", props().set_writer_version(v2).build())
        },
        // Pages of a few rows: many page boundaries (and rows across them where a writer
        // splits them).
        base(
            "v1-small-pages",
            props()
                .set_dictionary_enabled(false)
                .set_data_page_row_count_limit(7)
                .set_write_batch_size(5)
                .build(),
        ),
        base(
            "v2-small-pages",
            props()
                .set_dictionary_enabled(false)
                .set_writer_version(v2)
                .set_data_page_row_count_limit(7)
                .set_write_batch_size(5)
                .build(),
        ),
        Case {
            nullable: true,
            ..base("v1-nullable-no-nulls", props().build())
        },
        Case {
            kind: Kind::List,
            ..base("list-v1", props().set_dictionary_enabled(false).build())
        },
        Case {
            kind: Kind::List,
            nullable: true,
            ..base("list-v2-nullable", props().set_writer_version(v2).build())
        },
        Case {
            f64: true,
            ..base("f64-v1", props().set_dictionary_enabled(false).build())
        },
        Case {
            f64: true,
            distinct: 5,
            ..base("f64-dict", props().build())
        },
        Case {
            rows: 0,
            ..base("empty", props().build())
        },
    ]
}

fn open(path: &Path) -> SignalSet {
    SignalSet::open(&[path.to_path_buf()], "coeffs").expect("open")
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

#[test]
fn direct_decoder_reads_every_kind_of_file_like_arrow() {
    let dir = tempfile::tempdir().expect("tmp");
    for c in cases() {
        let path = dir.path().join(format!("{}.parquet", c.name));
        write(&path, &c);
        if c.rows == 0 {
            let set = open(&path);
            assert_eq!(arrow_rows(&set, 0).expect("arrow"), Vec::<f32>::new());
            assert_eq!(direct_rows(&set, 0).expect("direct"), (Vec::new(), None));
            continue;
        }
        let set = open(&path);
        let arrow = arrow_rows(&set, 0).expect("arrow");
        assert_eq!(arrow.len(), c.rows * N, "{}", c.name);
        let (direct, fallback) = direct_rows(&set, 0).expect("direct");
        assert_eq!(fallback, None, "{}: the direct decoder gave up", c.name);
        assert!(same_bits(&arrow, &direct), "{}: rows differ", c.name);
    }
}

#[test]
fn direct_decoder_hands_over_to_arrow_where_it_should() {
    let dir = tempfile::tempdir().expect("tmp");
    let nodict = || props().set_dictionary_enabled(false);
    let base = |name, props: WriterProperties, spoil| Case {
        name,
        kind: Kind::Fixed,
        f64: false,
        nullable: false,
        rows: 2500,
        distinct: 0,
        props,
        spoil,
    };
    // (case, the row the direct decoder must stop at or before, whether the Arrow path
    // then errors)
    let spoiled = vec![
        (
            base(
                "byte-stream-split",
                nodict()
                    .set_column_encoding(
                        ColumnPath::new(vec!["coeffs".into(), "list".into(), "item".into()]),
                        Encoding::BYTE_STREAM_SPLIT,
                    )
                    .build(),
                None,
            ),
            Some(0),
            false,
        ),
        (
            base("null-row", nodict().build(), Some((1500, Spoil::Null))),
            Some(1500),
            true,
        ),
        (
            Case {
                kind: Kind::List,
                ..base("short-row", nodict().build(), Some((1700, Spoil::Short)))
            },
            Some(1700),
            true,
        ),
        (
            base("nan", nodict().build(), Some((1200, Spoil::NaN))),
            Some(1200),
            true,
        ),
        (
            Case {
                kind: Kind::List,
                ..base(
                    "short-row-v2",
                    nodict()
                        .set_writer_version(WriterVersion::PARQUET_2_0)
                        .build(),
                    Some((10, Spoil::Short)),
                )
            },
            Some(10),
            true,
        ),
    ];
    for (c, stop_by, arrow_errs) in spoiled {
        let path = dir.path().join(format!("{}.parquet", c.name));
        write(&path, &c);
        let set = open(&path);
        let arrow = arrow_rows(&set, 0);
        let direct = direct_rows(&set, 0);
        match (arrow, direct) {
            (Ok(a), Ok((d, fallback))) => {
                assert!(!arrow_errs, "{}: the Arrow path read it", c.name);
                assert!(same_bits(&a, &d), "{}: rows differ", c.name);
                let (row, why) = fallback.expect("a fallback");
                assert!(
                    stop_by.is_some_and(|s| row <= s),
                    "{}: stopped at {row} ({why})",
                    c.name
                );
            }
            (Err(a), Err(d)) => {
                assert!(arrow_errs, "{}: {a}", c.name);
                // The same error: the Arrow path reports it in both cases.
                assert_eq!(a.to_string(), d.to_string(), "{}", c.name);
                assert!(a.to_string().contains(&format!("{}.parquet", c.name)));
            }
            (a, d) => panic!("{}: arrow {:?} but direct {:?}", c.name, a.err(), d.err()),
        }
        // The direct decoder stopped at a row boundary at or before the bad row.
        let mut dd = patchdict::dict::pages::Direct::open(&set, 0).expect("open");
        let mut out = Vec::new();
        loop {
            match dd.next(&mut out) {
                patchdict::dict::pages::Step::Rows(_) => {}
                patchdict::dict::pages::Step::End => panic!("{}: no fallback", c.name),
                patchdict::dict::pages::Step::Fallback { row, .. } => {
                    assert_eq!(out.len() as u64, row * N as u64);
                    assert!(stop_by.is_some_and(|s| row <= s), "{}: {row}", c.name);
                    break;
                }
            }
        }
    }
}

/// Files from other writers: `PATCHDICT_FOREIGN_PARQUET=DIR` names a folder of Parquet
/// files with a `coeffs` column (`tests/python/foreign_signals.py` writes pyarrow, Polars
/// and DuckDB ones; `.ci/run` does so in its Python phase and runs this). Skipped when
/// unset.
#[test]
fn files_from_other_writers_read_like_arrow() {
    let Ok(dir) = std::env::var("PATCHDICT_FOREIGN_PARQUET") else {
        return;
    };
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .expect("list")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    paths.sort();
    assert!(!paths.is_empty());
    for p in paths {
        let set = match SignalSet::open(std::slice::from_ref(&p), "coeffs") {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{}: cannot open: {e}", p.display());
                continue;
            }
        };
        let arrow = arrow_rows(&set, 0);
        let direct = direct_rows(&set, 0);
        match (arrow, direct) {
            (Ok(a), Ok((d, fallback))) => {
                assert!(same_bits(&a, &d), "{}: rows differ", p.display());
                eprintln!(
                    "{}: {} rows identical; {}",
                    p.display(),
                    a.len() / set.dim,
                    match fallback {
                        None => "direct decoder throughout".to_string(),
                        Some((row, why)) => format!("Arrow path from row {row}: {why}"),
                    }
                );
            }
            (Err(a), Err(d)) => {
                assert_eq!(a.to_string(), d.to_string());
                eprintln!("{}: both refuse: {a}", p.display());
            }
            (a, d) => panic!("{}: arrow {:?}, direct {:?}", p.display(), a.err(), d.err()),
        }
    }
}
