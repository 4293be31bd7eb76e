//! The tiling's units of work, for a runner that hands them out ([`Units`], e.g. the Dask
//! runner of the Python package): binning one input into a part folder of its own
//! ([`bin_input`]), and assembling one tile from every input's fragments
//! ([`assemble_tile`]). Pass 1 and the manifest stay with [`super::tile_on`].
//!
//! The same bytes as one machine's [`super::tile`]: there, the inputs are binned in order
//! into one spill pair per tile, so a tile's core records are input 0's, then input 1's, …,
//! and its halo records likewise. A part holds one input's spills, binned by the same code
//! from the same global point numbering; assembling a tile copies the parts' cores, then
//! their halos, in input order: the same records in the same order, hence the same header,
//! checksum and file. The statistics are each input's own ([`super::manifest::InputDone`]),
//! added in input order on both paths ([`super::manifest::Stats::merge`]).
//!
//! ```text
//! DIR/.work/parts/NNNNN/journal.json  input NNNNN's own journal, its checkpoints
//! DIR/.work/parts/NNNNN/spill/        its spill files
//! ```
//!
//! A unit run twice, or after a kill, gives the same result: a part resumes from its own
//! journal (a finished one is returned as it is), and a tile goes through a temporary file
//! and a rename (a finished one is checked and kept). The parts are removed once the
//! manifest is written.

use super::assemble::{self, COPY_BYTES};
use super::bin::{self, spill_path, tile_name};
use super::format::{header_bytes, record_bytes, Checksum, TileHeader, CHECKSUM_AT};
use super::grid::{Grid, Key};
use super::inputs::Input;
use super::manifest::{InputDone, Journal, Params, Phase, SpillEntry, TileEntry, JOURNAL_VERSION};
use super::plan::plan_memory;
use super::resume::restore_spills;
use super::ValidTileParams;
use crate::error::{Error, Location, Result};
use crate::io::{AtomicFile, OutputFolder};
use crate::progress::{self, Observer};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Where the parts live, relative to the output folder.
pub(super) const PARTS: &str = ".work/parts";

/// What every unit of one tiling needs: the checked parameters, the grid pass 1 resolved
/// and the inputs. Made by [`super::tile_on`]; a runner ships it to the workers unchanged
/// (it is plain data: JSON is how the Python package sends it).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    /// The stage's parameters (each unit plans its memory within `memory_budget`).
    pub params: ValidTileParams,
    journal: Params,
    inputs: Vec<Input>,
}

impl Plan {
    /// The number of inputs, hence of binning units.
    pub fn inputs(&self) -> usize {
        self.inputs.len()
    }

    /// Input `i`'s path (for naming tasks).
    pub fn input_path(&self, i: usize) -> Option<&Path> {
        self.inputs.get(i).map(|x| x.path.as_path())
    }

    fn grid(&self) -> Grid {
        Grid {
            mode: self.journal.mode,
            origin: self.journal.origin,
            size: self.journal.tile_size,
            halo: self.journal.halo,
        }
    }

    /// Input `i`'s journal parameters: the tiling's, with only that input; `None` when
    /// the plan does not list it everywhere (not a plan the library wrote).
    fn part_params(&self, i: usize) -> Option<Params> {
        let p = &self.journal;
        Some(Params {
            inputs: p.inputs.get(i..=i)?.to_vec(),
            counts: p.counts.get(i..=i)?.to_vec(),
            formats: p.formats.get(i..=i)?.to_vec(),
            ..p.clone()
        })
    }
}

/// One input binned: what [`bin_input`] returns and [`super::tile_on`] adds up.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InputPart {
    /// The input's index.
    pub index: usize,
    done: InputDone,
    spills: Vec<SpillEntry>,
}

impl InputPart {
    /// Points of this input in the tiles.
    pub fn points(&self) -> u64 {
        self.done.stats.points
    }
}

/// One input's records of a tile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fragment {
    /// The input.
    pub input: usize,
    /// Its core records in the tile.
    pub core: u64,
    /// Its halo records in the tile.
    pub halo: u64,
}

/// One tile to assemble: its key and the fragments of the inputs that reached it, in input
/// order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TileUnit {
    /// The tile's key.
    pub key: Key,
    /// Fragments, in input order.
    pub fragments: Vec<Fragment>,
}

/// Where a tiling's units go ([`super::tile_on`]). Each method returns one result per unit,
/// in the order given; the units may run anywhere that sees the output folder at the same
/// path, in any order, any number of times.
pub trait Units: Sync {
    /// Bins `inputs` (indices), each with [`bin_input`].
    fn bin(&self, out: &Path, plan: &Plan, inputs: &[usize]) -> Result<Vec<InputPart>>;
    /// Assembles `tiles`, each with [`assemble_tile`].
    fn assemble(&self, out: &Path, plan: &Plan, tiles: &[TileUnit]) -> Result<Vec<TileEntry>>;
}

fn part_dir(out: &Path, index: usize) -> PathBuf {
    out.join(PARTS).join(format!("{index:05}"))
}

/// Bins input `index` of `plan` into its part folder under `out` with `threads` threads,
/// resuming the part's own checkpoint: pass 2 for one input, the binning unit of work.
pub fn bin_input(
    out: &Path,
    plan: &Plan,
    index: usize,
    threads: usize,
    observer: &dyn Observer,
) -> Result<InputPart> {
    let (input, params) = plan
        .inputs
        .get(index)
        .zip(plan.part_params(index))
        .ok_or_else(|| {
            Error::Usage(format!(
                "input {index}: not an input of this tiling's plan ({} inputs); pass the plan the runner was given",
                plan.inputs.len()
            ))
        })?;
    let dir = part_dir(out, index);
    // The part's lock: a second task binning the same input at once is refused.
    let folder = OutputFolder::open(&dir, &[])?;
    let spill = dir.join("spill");
    let journal_path = dir.join("journal.json");
    let mut journal = match folder.read::<Journal>("journal.json")? {
        Some(j) if j.version == JOURNAL_VERSION && j.params == params => j,
        // Another tiling's part (the folder was reused): start this input over.
        _ => {
            remove_dir(&spill)?;
            let j = Journal::start(params);
            folder.write("journal.json", &j)?;
            j
        }
    };
    if journal.phase == Phase::Binning {
        std::fs::create_dir_all(&spill).map_err(|e| Error::io(&spill, "cannot create", e))?;
        let grid = plan.grid();
        restore_spills(&journal, &spill, grid.mode.dims())?;
        let tp = ValidTileParams {
            threads,
            ..plan.params.clone()
        };
        let memory = plan_memory(&tp, &journal, &grid)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| Error::Internal(format!("cannot start {threads} threads: {e}")))?;
        bin::run(
            std::slice::from_ref(input),
            grid,
            &mut journal,
            &journal_path,
            &spill,
            &dir,
            memory,
            &pool,
            observer,
        )?;
    }
    let [done] = journal.done[..] else {
        return Err(Error::malformed(
            &journal_path,
            Location::File,
            format!(
                "{} finished inputs in one input's journal: the work folder was modified; rerun with --force",
                journal.done.len()
            ),
        ));
    };
    Ok(InputPart {
        index,
        done,
        spills: journal.spills,
    })
}

/// Assembles the tile `unit` into `out/tiles/` from the parts' spill files: the assembly
/// unit of work. A tile file already there is checked and kept.
pub fn assemble_tile(out: &Path, plan: &Plan, unit: &TileUnit) -> Result<TileEntry> {
    let grid = plan.grid();
    let normals = plan.journal.normals;
    let core = unit.fragments.iter().map(|f| f.core).sum();
    let halo = unit.fragments.iter().map(|f| f.halo).sum();
    let header = assemble::header(&grid, normals, unit.key, core, halo);
    let dest = out.join("tiles").join(assemble::file_name(&header));
    let mut buf = vec![0u8; COPY_BYTES];
    let checksum = match assemble::existing(&dest, &header, &mut buf)? {
        Some(sum) => sum,
        None => write_tile(out, &dest, &header, unit, &mut buf)?,
    };
    Ok(assemble::entry(&header, checksum))
}

fn write_tile(
    out: &Path,
    dest: &Path,
    header: &TileHeader,
    unit: &TileUnit,
    buf: &mut [u8],
) -> Result<u64> {
    let dims = header.dims as usize;
    let rb = record_bytes(header.normals) as u64;
    let hb = header_bytes(header.normals) as u64;
    let file = AtomicFile::create(dest)?;
    let tmp = file.temp_path().to_path_buf();
    let mut w = std::io::BufWriter::with_capacity(1 << 16, file.handle()?);
    let mut head = header.encode();
    let mut sum = Checksum::default();
    sum.update(&head);
    w.write_all(&head)
        .map_err(|e| Error::io(&tmp, "cannot write", e))?;
    // Every core fragment, then every halo fragment, in input order: one machine's order.
    for kind in [0usize, 1] {
        for f in &unit.fragments {
            let n = if kind == 0 { f.core } else { f.halo };
            if n == 0 {
                continue;
            }
            let dir = part_dir(out, f.input).join("spill");
            let path = spill_path(&dir, unit.key, dims, kind);
            let from = if kind == 0 { hb } else { 0 };
            let want = n
                .checked_mul(rb)
                .and_then(|b| b.checked_add(from))
                .ok_or_else(|| {
                    Error::Usage(format!(
                        "tile {}: {n} records do not fit a file: not a unit the library made",
                        tile_name(unit.key, dims)
                    ))
                })?;
            let src =
                File::open(&path).map_err(|e| Error::io(&path, "cannot open spill file", e))?;
            let len = src
                .metadata()
                .map_err(|e| Error::io(&path, "cannot stat", e))?
                .len();
            if len != want {
                return Err(Error::malformed(
                    &path,
                    Location::File,
                    format!("spill file has {len} bytes, input {}'s part expects {want}: the work folder was modified; rerun with --force", f.input),
                ));
            }
            sum.read_spill(&src, &path, from..want, buf, |piece| {
                w.write_all(piece)
                    .map_err(|e| Error::io(&tmp, "cannot write", e))
            })?;
        }
        if kind == 0 {
            // Fault tests: a worker killed with a tile half written.
            crate::io::kill_once("assemble");
        }
    }
    let f = w
        .into_inner()
        .map_err(|e| Error::io(&tmp, "cannot write", e.into_error()))?;
    let checksum = sum.finish();
    head[CHECKSUM_AT..CHECKSUM_AT + 8].copy_from_slice(&checksum.to_le_bytes());
    f.write_all_at(&head, 0)
        .map_err(|e| Error::io(&tmp, "cannot write", e))?;
    drop(f);
    // Tile files carry their own checksum (see `AtomicFile::commit_unsynced`).
    file.commit_unsynced()?;
    Ok(checksum)
}

fn remove_dir(p: &Path) -> Result<()> {
    match std::fs::remove_dir_all(p) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(p, "cannot remove", e)),
        _ => Ok(()),
    }
}

fn runner_error(what: String) -> Error {
    Error::Internal(format!(
        "the tiling's runner returned {what}; it must return each unit's result, in the order given"
    ))
}

/// Passes 2 and 3 through `units`: every input binned into its part, then every tile with
/// core points assembled from the parts. Fills in `journal`'s finished inputs (not written:
/// the caller writes it with the manifest) and returns the tiles in key order, with the two
/// passes' wall times.
pub(super) fn run(
    units: &dyn Units,
    out: &Path,
    params: &ValidTileParams,
    inputs: &[Input],
    journal: &mut Journal,
    observer: &dyn Observer,
) -> Result<(Vec<TileEntry>, f64, f64)> {
    let t = Instant::now();
    // Absolute paths: the workers may run in other folders.
    let mut inputs = inputs.to_vec();
    for i in &mut inputs {
        i.path =
            std::path::absolute(&i.path).map_err(|e| Error::io(&i.path, "cannot resolve", e))?;
    }
    let plan = Plan {
        params: params.clone(),
        journal: journal.params.clone(),
        inputs,
    };
    let dims = plan.grid().mode.dims();
    let all: Vec<usize> = (0..plan.inputs.len()).collect();
    let parts = units.bin(out, &plan, &all)?;
    if parts.len() != all.len() || parts.iter().zip(&all).any(|(p, &i)| p.index != i) {
        return Err(runner_error(format!(
            "{} binned inputs for {}",
            parts.len(),
            all.len()
        )));
    }
    let mut tiles: BTreeMap<Key, Vec<Fragment>> = BTreeMap::new();
    for p in &parts {
        let core: u64 = p.spills.iter().map(|s| s.core).sum();
        if core != p.done.stats.points {
            return Err(runner_error(format!(
                "input {} with {core} core records for {} points",
                p.index, p.done.stats.points
            )));
        }
        for s in &p.spills {
            tiles.entry(s.key).or_default().push(Fragment {
                input: p.index,
                core: s.core,
                halo: s.halo,
            });
        }
    }
    journal.done = parts.iter().map(|p| p.done).collect();
    journal.stats = Default::default();
    journal.next_input = plan.inputs.len();
    journal.next_record = 0;
    // The spill totals one machine's journal ends with, so the journals are equal too.
    journal.spills = tiles
        .iter()
        .map(|(&key, f)| SpillEntry {
            key,
            core: f.iter().map(|f| f.core).sum(),
            halo: f.iter().map(|f| f.halo).sum(),
        })
        .collect();
    let bin_seconds = t.elapsed().as_secs_f64();

    let t = Instant::now();
    // As on one machine: a tile with halo points but no core has nothing to do.
    let todo: Vec<TileUnit> = tiles
        .into_iter()
        .filter(|(_, f)| f.iter().any(|f| f.core > 0))
        .map(|(key, fragments)| TileUnit { key, fragments })
        .collect();
    let tiles_dir = out.join("tiles");
    std::fs::create_dir_all(&tiles_dir).map_err(|e| Error::io(&tiles_dir, "cannot create", e))?;
    let phase = progress::Phase::TileAssemble;
    observer.begin(phase, todo.len() as u64);
    let mut entries = units.assemble(out, &plan, &todo)?;
    if entries.len() != todo.len() {
        return Err(runner_error(format!(
            "{} tiles for {}",
            entries.len(),
            todo.len()
        )));
    }
    let grid = plan.grid();
    for (e, u) in entries.iter().zip(&todo) {
        let core: u64 = u.fragments.iter().map(|f| f.core).sum();
        let halo: u64 = u.fragments.iter().map(|f| f.halo).sum();
        // The whole entry as this tile's header gives it, but for the checksum.
        let want = u64::from_str_radix(&e.checksum, 16).ok().map(|sum| {
            assemble::entry(
                &assemble::header(&grid, plan.journal.normals, u.key, core, halo),
                sum,
            )
        });
        if want.as_ref() != Some(e) {
            return Err(runner_error(format!(
                "tile {} for tile {}",
                e.file,
                tile_name(u.key, dims)
            )));
        }
        // The file as this process sees it: a worker that wrote elsewhere is caught here.
        let path = out.join(&e.file);
        let len = std::fs::metadata(&path)
            .map_err(|err| Error::io(&path, "cannot stat the tile a worker wrote", err))?
            .len();
        if len != e.bytes {
            return Err(Error::malformed(
                &path,
                Location::File,
                format!("{len} bytes, the worker that wrote it reported {}: does every worker see this folder?", e.bytes),
            ));
        }
    }
    observer.position(phase, todo.len() as u64);
    observer.end(phase);
    entries.sort_by(|a, b| a.key.cmp(&b.key));
    Ok((entries, bin_seconds, t.elapsed().as_secs_f64()))
}
