//! How the library reports progress and warnings: one small trait, [`Observer`], that the
//! caller implements (as ripgrep's searcher reports to a `Sink`). The `patchdict` binary
//! draws terminal progress bars with it; a Python caller or a cluster task can log, count
//! or ignore. The library itself never prints.

/// A unit of work whose progress is reported. Each counts its own unit
/// ([`Phase::unit`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Phase {
    /// Reading every point of one file (`convert`, `info --verify`): points.
    Read,
    /// Tiling pass 1, bounds and counts from files without header bounds: points.
    TileBounds,
    /// Tiling pass 2, points decoded and binned: points.
    TileRead,
    /// Tiling pass 2, point records written to spill files: points.
    TileWritten,
    /// Tiling pass 3, tiles assembled: tiles.
    TileAssemble,
    /// The patch stage: tile points processed.
    Patches,
    /// Training: signals coded (the total is the run's planned signals).
    Train,
    /// Encoding: rows coded.
    Encode,
}

impl Phase {
    /// A short label for the phase, as a progress bar shows it.
    pub fn label(self) -> &'static str {
        match self {
            Phase::Read => "reading",
            Phase::TileBounds => "pass 1 bounds ",
            Phase::TileRead => "pass 2 read   ",
            Phase::TileWritten => "pass 2 written",
            Phase::TileAssemble => "pass 3 tiles  ",
            Phase::Patches => "patches",
            Phase::Train => "train",
            Phase::Encode => "encoding",
        }
    }

    /// What the phase counts.
    pub fn unit(self) -> &'static str {
        match self {
            Phase::TileAssemble => "tiles",
            Phase::Train => "signals",
            Phase::Encode => "rows",
            _ => "points",
        }
    }
}

/// Receives a stage's progress and warnings. Every method but [`Observer::warn`] has a
/// no-op default. Calls may come from several threads at once.
pub trait Observer: Sync {
    /// `phase` starts (or starts over) with `total` units to do; 0 when unknown.
    fn begin(&self, phase: Phase, total: u64) {
        let _ = (phase, total);
    }
    /// `n` more units of `phase` are done.
    fn advance(&self, phase: Phase, n: u64) {
        let _ = (phase, n);
    }
    /// `done` units of `phase` are done in all (for work that resumes part-way).
    fn position(&self, phase: Phase, done: u64) {
        let _ = (phase, done);
    }
    /// A one-line status for `phase`, such as the current epoch and RMSE.
    fn status(&self, phase: Phase, text: &str) {
        let _ = (phase, text);
    }
    /// `phase` is over.
    fn end(&self, phase: Phase) {
        let _ = phase;
    }
    /// A line about what is happening, such as the stage `patchdict run` starts.
    fn info(&self, message: &str) {
        let _ = message;
    }
    /// Something the user should know that does not stop the work: a file without a CRS,
    /// a resumed run, a corrupt checkpoint that was skipped.
    fn warn(&self, message: &str);
}

/// An observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {
    fn warn(&self, _: &str) {}
}

/// An observer that keeps the warnings and ignores progress: for tests and for callers
/// that report warnings at the end.
#[derive(Debug, Default)]
pub struct Warnings(std::sync::Mutex<Vec<String>>);

impl Warnings {
    /// The warnings received so far, in order.
    pub fn take(&self) -> Vec<String> {
        std::mem::take(&mut *self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

impl Observer for Warnings {
    fn warn(&self, message: &str) {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(message.to_string());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warnings_are_kept_in_order() {
        let w = Warnings::default();
        w.begin(Phase::Patches, 10);
        w.warn("a");
        w.warn("b");
        assert_eq!(w.take(), ["a", "b"]);
        assert!(w.take().is_empty());
        Silent.warn("ignored");
    }
}
