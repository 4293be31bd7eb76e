//! The reader side of pass 2: per input, a thread decodes chunks on the tiling's rayon pool
//! and sends them, as [`Batch`]es through a bounded channel, to the binner on the calling
//! thread; checkpoints come every `checkpoint_points` points and at the end of each input.

use super::binner::{Batch, Binner};
use super::writer::writer_failed;
use crate::error::{Error, Result};
use crate::io::write_json;
use crate::points::{open_with, PointChunk, ReadOptions};
use crate::progress::Observer;
use crate::tiles::inputs::Input;
use crate::tiles::manifest::{InputDone, Journal, Phase};
use crossbeam::channel::bounded;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Bins every input from where `journal` says, one reader thread per input, checkpointing
/// into `journal_path`; each batch's new points are reported as [`crate::progress::Phase::TileRead`].
#[allow(clippy::too_many_arguments)]
pub(super) fn bin_inputs<'s, 'e>(
    binner: &mut Binner<'_>,
    inputs: &'e [Input],
    journal: &mut Journal,
    journal_path: &Path,
    scratch_dir: &'e Path,
    pool: &'e rayon::ThreadPool,
    observer: &dyn Observer,
    scope: &'s std::thread::Scope<'s, 'e>,
) -> Result<()> {
    let mut since_checkpoint = 0u64;
    while journal.next_input < inputs.len() {
        let index = journal.next_input;
        let input = &inputs[index];
        let skip = journal.next_record;
        let options = ReadOptions {
            chunk_points: binner.plan.chunk_points,
            scratch_dir: Some(scratch_dir.to_path_buf()),
            skip_face_normals: false,
            window: journal.params.bounds,
        };
        let (batch_tx, batch_rx) = bounded::<Batch>(1);
        let (back_tx, back_rx) = bounded::<PointChunk>(3);
        let stop = Arc::new(AtomicBool::new(false));
        let reader_stop = Arc::clone(&stop);
        let path = input.path.clone();
        let reader = scope.spawn(move || -> Result<Option<(u64, u64)>> {
            let mut reader = open_with(&path, &options)?;
            loop {
                if reader_stop.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                let mut chunk = back_rx.try_recv().unwrap_or_default();
                let begin = reader.points_read();
                let n = pool.install(|| reader.read_chunk(&mut chunk))?;
                if n == 0 {
                    // The end: the input's dropped and outside points. The reader reads
                    // from the start even on a resume, so these are the whole input's.
                    return Ok(Some((reader.dropped(), reader.outside())));
                }
                let (first, kept) = reader.last_chunk_positions();
                let batch = Batch {
                    chunk,
                    first,
                    begin,
                    end: reader.points_read(),
                    kept: kept.to_vec(),
                };
                // Skipping to a resume point still decodes, but sends nothing to bin.
                if batch.end <= skip {
                    continue;
                }
                if batch_tx.send(batch).is_err() {
                    return Ok(None);
                }
            }
        });
        let mut outcome: Result<()> = Ok(());
        for batch in batch_rx.iter() {
            if let Err(e) = binner.bin(input, &batch, journal.next_record, journal, pool) {
                outcome = Err(e);
                break;
            }
            let span = batch.end - batch.begin.max(journal.next_record).min(batch.end);
            observer.advance(crate::progress::Phase::TileRead, span);
            since_checkpoint += span;
            journal.next_record = batch.end;
            // Fault tests: a worker killed in the middle of an input.
            crate::io::kill_once("bin");
            let _ = back_tx.try_send(batch.chunk);
            if binner.failed.load(Ordering::Relaxed) {
                break;
            }
            if since_checkpoint >= binner.plan.checkpoint_points {
                since_checkpoint = 0;
                if let Err(e) = checkpoint(binner, journal, journal_path) {
                    outcome = Err(e);
                    break;
                }
            }
        }
        stop.store(true, Ordering::Relaxed);
        drop(batch_rx);
        let read = reader
            .join()
            .unwrap_or_else(|_| Err(Error::Internal("a reader thread panicked".into())));
        outcome?;
        let total = read?;
        if binner.failed.load(Ordering::Relaxed) {
            return Err(writer_failed());
        }
        let Some((dropped, outside)) = total else {
            return Err(Error::Internal(
                "a reader thread stopped before the end of its input".into(),
            ));
        };
        // The input is done: its dropped and outside points are the reader's counts (the
        // binner cannot tell the two apart, nor see the chunks the reader skipped).
        let mut stats = std::mem::take(&mut journal.stats);
        stats.dropped = dropped;
        journal.done.push(InputDone {
            dropped,
            outside,
            stats,
        });
        journal.next_input += 1;
        journal.next_record = 0;
        if journal.next_input == inputs.len() {
            journal.phase = Phase::Assembling;
        }
        checkpoint(binner, journal, journal_path)?;
        since_checkpoint = 0;
    }
    Ok(())
}

/// Flushes every buffer, waits for the writers, and records the spill lengths in the
/// journal.
fn checkpoint(binner: &mut Binner<'_>, journal: &mut Journal, path: &Path) -> Result<()> {
    binner.drain()?;
    journal.spills = binner.spills();
    write_json(path, journal)
}
