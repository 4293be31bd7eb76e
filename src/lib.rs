//! # patchdict
//!
//! Turns huge LAS, LAZ and PLY scans into a learned dictionary of local surface shapes,
//! following Yoon et al., "Geometry Representations for Big Geometry Data with Unsupervised
//! Feature Learning" (`../shared/paper.txt`). Nothing is ever loaded whole: every stage
//! streams, with memory fixed by configuration.
//!
//! The modules follow the data flow (see `ARCHITECTURE.md`):
//!
//! - [`points`]: streaming readers for LAS 1.0–1.4 (point formats 0–10), LAZ and PLY, and
//!   `convert` to Parquet.
//! - [`tiles`]: out-of-core tiling with halos (`patchdict tile`), the tile file format and
//!   `manifest.json`.
//! - [`patches`]: patch extraction per tile (normals, seeds, frames, RBF signals) into
//!   Parquet shards (`patchdict patches`).
//! - [`dict`]: Batch-OMP sparse coding, exact and streaming mini-batch K-SVD with
//!   checkpoints (`patchdict train`), and `patchdict encode`.
//! - [`report`]: `patchdict report`, PNG charts of a trained dictionary and `report.md`.
//! - [`pipeline`]: `patchdict run`, the whole chain from one TOML config.
//! - [`params`]: what every stage's parameters share ([`params::ParamError`], sizes, the
//!   one parameter comparison); [`progress`]: the [`progress::Observer`] trait through which
//!   every stage reports.
//!
//! The `patchdict` command line lives in the binary (`src/main.rs`, `src/cli/`): it parses
//! arguments, calls this library and prints; the library itself never prints (it reports
//! through [`progress::Observer`]).
//!
//! [`crs`] turns the CRS string a file records into PROJJSON (for GeoParquet's `geo`
//! metadata and `info --json`).
//!
//! Shared by every stage: [`io`] (atomic files, the output-folder
//! lock and protocol, sealed JSON), [`hash`] (non-cryptographic hashing helpers) and [`error`].
//!
//! Reading a file in bounded chunks:
//!
//! ```no_run
//! use patchdict::points::{open_with, PointChunk, ReadOptions};
//! let options = ReadOptions { chunk_points: 100_000, ..Default::default() };
//! let mut reader = open_with("scan.las".as_ref(), &options)?;
//! println!("{} points claimed, CRS {:?}", reader.info().points, reader.info().crs);
//! let mut chunk = PointChunk::default();
//! while reader.read_chunk(&mut chunk)? > 0 {
//!     assert!(chunk.len() <= 100_000);
//! }
//! # Ok::<(), patchdict::Error>(())
//! ```

#![deny(missing_docs, unreachable_pub, unsafe_op_in_unsafe_fn)]

pub mod crs;
pub mod dict;
pub mod error;
#[doc(hidden)]
pub mod fuzz_api;
pub mod geoparquet;
pub mod hash;
pub mod io;
pub mod params;
pub mod patches;
pub mod pipeline;
pub mod points;
pub mod progress;
pub mod report;
pub mod tiles;

pub use error::{Error, Result};
