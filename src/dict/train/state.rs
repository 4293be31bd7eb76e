//! The training state ([`State`]): everything that decides the result, and its checkpoint
//! encoding, stored bit for bit so that a resumed run ends with the same bytes.

use super::reservoir::Reservoir;
use crate::dict::checkpoint::{self, Writer};
use crate::dict::omp::Dictionary;
use crate::dict::record::{Metric, Params};
use crate::dict::signals::Cursor;
use crate::error::{Error, Result};
use crate::hash::SplitMix;
use std::path::Path;

/// The whole training state.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct State {
    pub(super) step: u64,
    pub(super) epoch: u32,
    /// Next row of the current epoch, and its ordinal among training rows.
    pub(super) cursor: Cursor,
    pub(super) ordinal: u64,
    pub(super) seen: u64,
    pub(super) d: Vec<f64>,
    pub(super) a: Vec<f64>,
    pub(super) b: Vec<f64>,
    pub(super) usage_window: Vec<u64>,
    pub(super) window_signals: u64,
    pub(super) usage_epoch: Vec<u64>,
    pub(super) usage_last: Vec<u64>,
    pub(super) reservoir: Reservoir,
    pub(super) rng: SplitMix,
    pub(super) metrics: Vec<Metric>,
    pub(super) done: bool,
}

/// Reads a checkpoint file as `--resume` does: the frame and checksum, the parameters JSON,
/// then the state for a K × n dictionary. For the fuzz target (`fuzz/`); never panics.
#[doc(hidden)]
pub fn read_checkpoint_for_fuzzing(path: &Path, k: usize, n: usize) -> Result<()> {
    let payload = checkpoint::read(path)?;
    let (params, _state) = State::decode(path, &payload, k, n)?;
    let _ = serde_json::from_slice::<Params>(&params);
    Ok(())
}

impl State {
    /// The state of a fresh run from the initial atoms `d` (K × n).
    pub(super) fn fresh(d: Vec<f64>, k: usize, n: usize, reservoir: usize, seed: u64) -> State {
        State {
            step: 0,
            epoch: 0,
            cursor: Cursor::default(),
            ordinal: 0,
            seen: 0,
            d,
            a: vec![0.0; k * k],
            b: vec![0.0; k * n],
            usage_window: vec![0; k],
            window_signals: 0,
            usage_epoch: vec![0; k],
            usage_last: vec![0; k],
            reservoir: Reservoir {
                cap: reservoir,
                items: Vec::new(),
            },
            rng: SplitMix(seed),
            metrics: Vec::new(),
            done: false,
        }
    }

    /// The checkpoint payload: `params_json`, then every field in order.
    pub(super) fn encode(&self, params_json: &[u8]) -> Vec<u8> {
        let mut w = Writer::default();
        w.bytes(params_json);
        w.u64(self.step);
        w.u64(self.epoch as u64);
        w.u64(self.cursor.file as u64);
        w.u64(self.cursor.row);
        w.u64(self.ordinal);
        w.u64(self.seen);
        w.f64s(&self.d);
        w.f64s(&self.a);
        w.f64s(&self.b);
        w.u64s(&self.usage_window);
        w.u64(self.window_signals);
        w.u64s(&self.usage_epoch);
        w.u64s(&self.usage_last);
        w.u64(self.reservoir.cap as u64);
        w.u64(self.reservoir.items.len() as u64);
        for (e, o, x) in &self.reservoir.items {
            w.f64(*e);
            w.u64(*o);
            w.f32s(x);
        }
        w.u64(self.rng.0);
        w.u64(self.metrics.len() as u64);
        for m in &self.metrics {
            w.u64(m.step);
            w.u64(m.epoch as u64);
            w.u64(m.seen);
            w.f64(m.batch_rmse);
            w.f64(m.heldout_rmse);
            w.f64(m.heldout_surface_error);
            w.u64(m.replaced);
            w.f64(m.max_coherence);
        }
        w.u64(self.done as u64);
        w.0
    }

    /// Reads a payload written by [`State::encode`] for a K × n dictionary: the parameters
    /// JSON and the state.
    pub(super) fn decode(
        path: &Path,
        payload: &[u8],
        k: usize,
        n: usize,
    ) -> Result<(Vec<u8>, State)> {
        let mut r = checkpoint::reader(path, payload);
        let params = r.bytes()?.to_vec();
        let step = r.u64()?;
        let epoch = r.u64()? as u32;
        let cursor = Cursor {
            file: r.u64()? as usize,
            row: r.u64()?,
        };
        let ordinal = r.u64()?;
        let seen = r.u64()?;
        let d = r.f64s(Some(k * n))?;
        let a = r.f64s(Some(k * k))?;
        let b = r.f64s(Some(k * n))?;
        let usage_window = r.u64s(Some(k))?;
        let window_signals = r.u64()?;
        let usage_epoch = r.u64s(Some(k))?;
        let usage_last = r.u64s(Some(k))?;
        let cap = r.u64()? as usize;
        let count = r.u64()?;
        if count > cap as u64 || cap > 1 << 20 {
            return Err(Error::malformed(
                path,
                crate::error::Location::File,
                "checkpoint reservoir holds more than its capacity",
            ));
        }
        let mut items = Vec::new();
        for _ in 0..count {
            let e = r.f64()?;
            let o = r.u64()?;
            items.push((e, o, r.f32s(Some(n))?));
        }
        let rng = SplitMix(r.u64()?);
        let count = r.u64()?;
        let mut metrics = Vec::new();
        for _ in 0..count {
            metrics.push(Metric {
                step: r.u64()?,
                epoch: r.u64()? as u32,
                seen: r.u64()?,
                batch_rmse: r.f64()?,
                heldout_rmse: r.f64()?,
                heldout_surface_error: r.f64()?,
                replaced: r.u64()?,
                max_coherence: r.f64()?,
            });
        }
        let done = r.u64()? != 0;
        r.finish()?;
        Ok((
            params,
            State {
                step,
                epoch,
                cursor,
                ordinal,
                seen,
                d,
                a,
                b,
                usage_window,
                window_signals,
                usage_epoch,
                usage_last,
                reservoir: Reservoir { cap, items },
                rng,
                metrics,
                done,
            },
        ))
    }

    /// The f32 dictionary (with its Gram matrix) of the current atoms.
    pub(super) fn dictionary(&self, n: usize, k: usize) -> Dictionary {
        Dictionary::new(n, k, self.d.iter().map(|&v| v as f32).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trips_bit_exactly() {
        let st = State {
            step: 7,
            epoch: 1,
            cursor: Cursor { file: 2, row: 99 },
            ordinal: 55,
            seen: 1234,
            d: vec![0.5, -0.25, 1e-300, 3.0],
            a: vec![1.0; 4],
            b: vec![2.0; 4],
            usage_window: vec![1, 2],
            window_signals: 3,
            usage_epoch: vec![4, 5],
            usage_last: vec![6, 7],
            reservoir: Reservoir {
                cap: 2,
                items: vec![(0.5, 3, vec![1.0, 2.0])],
            },
            rng: SplitMix(77),
            metrics: vec![Metric {
                step: 1,
                epoch: 0,
                seen: 10,
                batch_rmse: 0.1,
                heldout_rmse: f64::NAN,
                heldout_surface_error: f64::NAN,
                replaced: 0,
                max_coherence: 0.3,
            }],
            done: false,
        };
        let bytes = st.encode(b"{}");
        let (p, back) = State::decode(Path::new("x"), &bytes, 2, 2).expect("decode");
        assert_eq!(p, b"{}");
        assert_eq!(back.encode(b"{}"), bytes);
        assert!(back.metrics[0].heldout_rmse.is_nan());
        assert!(State::decode(Path::new("x"), &bytes[..bytes.len() - 3], 2, 2).is_err());
    }
}
