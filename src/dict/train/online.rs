//! The online learner (the default): streaming mini-batch K-SVD. Each batch is coded with
//! the current dictionary and folded into the statistics A and B with the [`forgetting`]
//! factor; every atom then takes the rank-1 step of [`super::sweep`], and the convergence
//! rule ([`convergence_window`], [`converged`]) decides when to stop.

use super::atoms::replace_atoms;
use super::ctx::{heldout, rmse, Cadence, Ctx};
use super::source::Source;
use super::state::State;
use super::sweep::update_atoms;
use crate::dict::omp::{self, Codes};
use crate::dict::output;
use crate::dict::record::Metric;
use crate::dict::signals::Cursor;
use crate::dict::simd::{self, multiversion};
use crate::error::Result;
use crate::progress::Phase;
use rayon::prelude::*;
use std::time::Instant;

/// The forgetting factor applied to A and B before a batch of `m` signals is added when
/// `seen` have been added before: β = (seen / (seen + m))^ρ.
///
/// Why: the product of these factors gives a signal seen at count s the weight (s/t)^ρ at
/// count t, so the statistics remember about t/(ρ+1) signals: a fixed fraction of the
/// stream, growing without bound. Mairal et al.'s β (scikit-learn, SPAMS) saturates at a
/// memory of about batch² + steps signals, ~0.1–0.2M even after 10M, which throws away most
/// of a long stream. ρ > 0 still discounts the codes made early with a poor dictionary,
/// whose weight falls as (s/t)^ρ; ρ = 0 is a plain running sum.
pub fn forgetting(seen: u64, m: u64, rho: f64) -> f64 {
    if seen == 0 {
        return 0.0;
    }
    (seen as f64 / (seen + m) as f64).powf(rho)
}

/// Folds a coded batch into A and B after scaling them by β. Rows of B (atoms) are split
/// among threads; each row sums its signals in batch order, so any thread count gives the
/// same bits.
fn accumulate(
    a: &mut [f64],
    b: &mut [f64],
    beta: f64,
    codes: &Codes,
    signals: &[f32],
    k: usize,
    n: usize,
) {
    if beta != 1.0 {
        a.iter_mut().for_each(|v| *v *= beta);
        b.par_chunks_mut(n * 64)
            .for_each(|c| c.iter_mut().for_each(|v| *v *= beta));
    }
    for i in 0..codes.len() {
        let (at, va) = codes.get(i);
        for (p, &ap) in at.iter().enumerate() {
            let row = &mut a[ap as usize * k..(ap as usize + 1) * k];
            for (q, &aq) in at.iter().enumerate() {
                row[aq as usize] += va[p] as f64 * va[q] as f64;
            }
        }
    }
    const ROWS: usize = 16;
    b.par_chunks_mut(ROWS * n)
        .enumerate()
        .for_each(|(c, chunk)| accumulate_b(chunk, (c * ROWS) as u32, codes, signals, n));
}

multiversion! {
    /// B's rows `lo..` (the atoms in `chunk`) += Σ_i x_ij f_i, signals in batch order.
    fn accumulate_b(chunk: &mut [f64], lo: u32, codes: &Codes, signals: &[f32], n: usize)
        => accumulate_b_impl
}

#[inline(always)]
fn accumulate_b_impl(chunk: &mut [f64], lo: u32, codes: &Codes, signals: &[f32], n: usize) {
    let hi = lo + (chunk.len() / n) as u32;
    for i in 0..codes.len() {
        let (at, va) = codes.get(i);
        let x = &signals[i * n..(i + 1) * n];
        for (&j, &v) in at.iter().zip(va) {
            if j >= lo && j < hi {
                let dst = &mut chunk[(j - lo) as usize * n..(j - lo + 1) as usize * n];
                simd::axpy_f64_f32(dst, v as f64, x);
            }
        }
    }
}

/// Trains online from `st` until done: the epoch cap, the step cap or convergence.
pub(super) fn run_online(
    ctx: &Ctx,
    st: &mut State,
    src: &mut Source,
    held_x: &[f32],
    train_rows: u64,
    timings: &mut output::Timings,
) -> Result<()> {
    let (k, n, s) = (ctx.k, ctx.n, ctx.s);
    let batch = ctx.params.batch_size;
    let mut dict = st.dictionary(n, k);
    let mut codes = Codes::default();
    let mut held_codes = Codes::default();
    let mut buf: Vec<f32> = Vec::with_capacity(batch * n);
    let mut p_buf: Vec<f64> = Vec::new();
    let mut cadence = Cadence {
        last: Instant::now(),
    };
    let step_cap = ctx.params.iterations.unwrap_or(u64::MAX);
    let w = convergence_window(k, batch, train_rows);
    // Progress counts the signals of the current epoch.
    ctx.observer.begin(Phase::Train, train_rows);
    while !st.done {
        let t0 = Instant::now();
        let got = src.fill(n, &mut st.cursor, &mut st.ordinal, batch, &mut buf)?;
        if got == 0 {
            // End of an epoch: held-out error, rewind.
            let (e, se) = heldout(ctx, &dict, held_x, &mut held_codes);
            if let Some(m) = st.metrics.last_mut() {
                if !e.is_nan() {
                    m.heldout_rmse = e;
                    m.heldout_surface_error = se;
                }
            }
            st.usage_last = std::mem::replace(&mut st.usage_epoch, vec![0; k]);
            st.epoch += 1;
            st.cursor = Cursor::default();
            st.ordinal = 0;
            src.rewind();
            if st.epoch >= ctx.params.epochs {
                st.done = true;
            } else {
                ctx.observer.begin(Phase::Train, train_rows);
            }
            ctx.checkpoint(st, timings)?;
            continue;
        }
        let chunk = &buf[..got * n];
        ctx.pool
            .install(|| omp::encode(&dict, chunk, s, &mut codes));
        let batch_rmse = rmse(&codes, n);
        let beta = forgetting(st.seen, got as u64, ctx.params.forgetting);
        ctx.pool
            .install(|| accumulate(&mut st.a, &mut st.b, beta, &codes, chunk, k, n));
        for i in 0..got {
            for &j in codes.get(i).0 {
                st.usage_window[j as usize] += 1;
                st.usage_epoch[j as usize] += 1;
            }
        }
        st.reservoir.offer(chunk, n, &codes, st.seen);
        st.seen += got as u64;
        st.window_signals += got as u64;
        update_atoms(&mut st.d, &st.a, &st.b, k, n, &mut p_buf);
        dict = st.dictionary(n, k);
        let dead = st.window_signals >= ctx.window;
        let replaced = replace_atoms(st, &dict, k, n, dead);
        if dead {
            st.usage_window.iter_mut().for_each(|u| *u = 0);
            st.window_signals = 0;
            st.reservoir.items.clear();
        }
        if replaced > 0 {
            dict = st.dictionary(n, k);
        }
        st.step += 1;
        st.metrics.push(Metric {
            step: st.step,
            epoch: st.epoch,
            seen: st.seen,
            batch_rmse,
            heldout_rmse: f64::NAN,
            heldout_surface_error: f64::NAN,
            replaced,
            max_coherence: dict.max_coherence().0 as f64,
        });
        timings.insert(st.step, got as f64 / t0.elapsed().as_secs_f64().max(1e-9));
        ctx.progress(st.ordinal, train_rows, st.epoch, batch_rmse);
        let stop = st.step >= step_cap || converged(&st.metrics, w, ctx.params.tolerance);
        if stop || st.step.is_multiple_of(4 * w) {
            let (e, se) = heldout(ctx, &dict, held_x, &mut held_codes);
            if let Some(m) = st.metrics.last_mut() {
                m.heldout_rmse = e;
                m.heldout_surface_error = se;
            }
        }
        if stop {
            // Usage over the epoch in progress (the whole of it when training stopped at
            // its end).
            st.usage_last = st.usage_epoch.clone();
            st.done = true;
            ctx.checkpoint(st, timings)?;
        } else if cadence.due(ctx, st.step) {
            ctx.checkpoint(st, timings)?;
        }
    }
    Ok(())
}

/// Steps per convergence window: 64·K signals (each atom used ~64·s times in it), at most
/// an epoch, at least one step. Convergence is judged after 8 windows at the earliest.
pub fn convergence_window(k: usize, batch: usize, train_rows: u64) -> u64 {
    let per_epoch = train_rows.div_ceil(batch as u64).max(1);
    ((64 * k as u64).div_ceil(batch as u64)).clamp(1, per_epoch)
}

/// True when the mean batch RMSE of the last window of `w` steps improved on the window
/// before by less than `tol` (relative). Checked only at window ends, so the decision is
/// a function of the metrics alone and repeats exactly on resume.
fn converged(metrics: &[Metric], w: u64, tol: f64) -> bool {
    let (w, step) = (w as usize, metrics.len());
    // At least 8 windows (and so at least one epoch, a window being at most one): batch
    // errors of spatially ordered patches vary from batch to batch, and two windows can
    // look flat long before the dictionary is.
    if tol <= 0.0 || step < 8 * w || step % w != 0 {
        return false;
    }
    let mean = |r: &[Metric]| r.iter().map(|m| m.batch_rmse).sum::<f64>() / r.len() as f64;
    let cur = mean(&metrics[step - w..]);
    let prev = mean(&metrics[step - 2 * w..step - w]);
    prev - cur < tol * prev
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Metrics whose batch RMSE at step i (0-based) is `rmse(i)`.
    fn metrics(steps: usize, rmse: impl Fn(usize) -> f64) -> Vec<Metric> {
        (0..steps)
            .map(|i| Metric {
                step: i as u64 + 1,
                epoch: 0,
                seen: 0,
                batch_rmse: rmse(i),
                heldout_rmse: f64::NAN,
                heldout_surface_error: f64::NAN,
                replaced: 0,
                max_coherence: 0.0,
            })
            .collect()
    }

    #[test]
    fn the_window_is_64_k_signals_within_one_step_and_one_epoch() {
        // 64·50 = 3200 signals = 32 batches of 100; an epoch of 10,000 rows is 100 steps.
        assert_eq!(convergence_window(50, 100, 10_000), 32);
        // Rounded up: 3200 / 1024 → 4 steps.
        assert_eq!(convergence_window(50, 1024, 1_000_000), 4);
        // Never longer than an epoch (10 steps here), never shorter than one step.
        assert_eq!(convergence_window(1000, 100, 1_000), 10);
        assert_eq!(convergence_window(1, 1024, 1_000_000), 1);
        assert_eq!(convergence_window(8, 64, 0), 1);
    }

    #[test]
    fn convergence_is_judged_at_window_ends_after_eight_windows() {
        let w = 4u64;
        let flat = metrics(64, |_| 1.0);
        // Flat from the start, but not before 8 windows, and only at a window's end.
        assert!(!converged(&flat[..28], w, 0.01));
        assert!(converged(&flat[..32], w, 0.01));
        assert!(!converged(&flat[..33], w, 0.01));
        assert!(converged(&flat[..36], w, 0.01));
        // Tolerance 0: never.
        assert!(!converged(&flat, w, 0.0));
        // Improving by 2% a window: converged under a 5% tolerance, not under 1%.
        let falling = metrics(32, |i| 0.98f64.powi((i / 4) as i32));
        assert!(converged(&falling, w, 0.05));
        assert!(!converged(&falling, w, 0.01));
        // Getting worse always counts as converged.
        let rising = metrics(32, |i| 1.0 + i as f64);
        assert!(converged(&rising, w, 0.01));
    }

    #[test]
    fn forgetting_keeps_a_growing_memory() {
        // Weight of the first batch after t batches is (1/t)^ρ, and the effective memory
        // Σ weights grows like t/(ρ+1).
        let (m, rho) = (100u64, 4.0);
        let mut w = vec![];
        let mut seen = 0;
        for _ in 0..1000 {
            let beta = forgetting(seen, m, rho);
            w.iter_mut().for_each(|x: &mut f64| *x *= beta);
            w.push(1.0);
            seen += m;
        }
        let memory: f64 = w.iter().sum::<f64>() * m as f64;
        let expect = (seen as f64) / (rho + 1.0);
        assert!((memory / expect - 1.0).abs() < 0.01, "{memory} vs {expect}");
        assert!((w[0] - 1e-12).abs() < 1e-13, "{}", w[0]);
    }
}
