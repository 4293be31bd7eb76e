//! The online learner (the default): streaming mini-batch K-SVD. Each batch is coded with
//! the current dictionary and folded into the statistics A and B with the [`forgetting`]
//! factor; every atom then takes the rank-1 step of [`super::sweep`], and the convergence
//! rule ([`convergence_window`], [`converged`]) decides when to stop.

use super::atoms::replace_atoms;
use super::ctx::{heldout, rmse, Cadence, Ctx};
use super::source::Source;
use super::state::State;
use super::sweep::update_atoms;
use crate::dict::omp::{self, Codes, Dictionary};
use crate::dict::output;
use crate::dict::record::Metric;
use crate::dict::signals::Cursor;
use crate::dict::simd::{self, multiversion};
use crate::error::{Error, Result};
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

/// Signals of one sub-batch: a mini-batch is cut into sub-batches of this many signals
/// (the last may be shorter), the coder's own blocks, and each sub-batch's statistics
/// ΔA = Σ ααᵀ and ΔB = Σ x αᵀ are summed from zero and then added to A and B in sub-batch
/// order. So the sums do not depend on who computed which sub-batch: workers that each
/// code some sub-batches and return their ΔA, ΔB give the same bits as one machine
/// (issue 17; ARCHITECTURE.md, "dict").
pub const SUB_BATCH: usize = omp::BLOCK;

/// One sub-batch's statistics, summed from zero in signal order: ΔA (K×K) and ΔB (K×n).
/// Rows of ΔB (atoms) are split among threads; each row sums its signals in order, so any
/// thread count gives the same bits.
pub(crate) fn sub_batch_statistics(
    da: &mut [f64],
    db: &mut [f64],
    codes: &Codes,
    range: std::ops::Range<usize>,
    signals: &[f32],
    k: usize,
    n: usize,
) {
    da.fill(0.0);
    db.par_chunks_mut(n * 64).for_each(|c| c.fill(0.0));
    for i in range.clone() {
        let (at, va) = codes.get(i);
        for (p, &ap) in at.iter().enumerate() {
            let row = &mut da[ap as usize * k..(ap as usize + 1) * k];
            for (q, &aq) in at.iter().enumerate() {
                row[aq as usize] += va[p] as f64 * va[q] as f64;
            }
        }
    }
    const ROWS: usize = 16;
    db.par_chunks_mut(ROWS * n)
        .enumerate()
        .for_each(|(c, chunk)| {
            accumulate_b(chunk, (c * ROWS) as u32, codes, range.clone(), signals, n)
        });
}

/// A coded part of a mini-batch (consecutive whole sub-batches, but for the batch's last
/// part): its signals' codes, and each of its sub-batches' ΔA (K×K) and ΔB (K×n), summed
/// from zero (`sub_batch_statistics`), one after the other in `da` and `db`.
#[derive(Debug, Clone, Default)]
pub struct CodedPart {
    /// The part's codes, signal by signal.
    pub codes: Codes,
    /// ΔA of each sub-batch, K×K each, in order.
    pub da: Vec<f64>,
    /// ΔB of each sub-batch, K×n each, in order.
    pub db: Vec<f64>,
}

/// Codes `signals` (m × n, the part of a mini-batch a worker was given, starting at a
/// sub-batch boundary) with `dict` at sparsity `s` and sums each sub-batch's statistics,
/// on the current rayon pool: the unit of work of a distributed training step. Its codes
/// and sums are the bits one machine computes for the same rows, since coding blocks and
/// sub-batches are both [`SUB_BATCH`] signals.
pub fn code_part(dict: &Dictionary, signals: &[f32], s: usize) -> CodedPart {
    let (k, n) = (dict.k, dict.n);
    let mut codes = Codes::default();
    omp::encode(dict, signals, s, &mut codes);
    let m = codes.len();
    let subs = m.div_ceil(SUB_BATCH);
    let mut da = vec![0.0; subs * k * k];
    let mut db = vec![0.0; subs * k * n];
    for (i, (a, b)) in da.chunks_mut(k * k).zip(db.chunks_mut(k * n)).enumerate() {
        let range = i * SUB_BATCH..((i + 1) * SUB_BATCH).min(m);
        sub_batch_statistics(a, b, &codes, range, signals, k, n);
    }
    CodedPart { codes, da, db }
}

/// Where a training step's coding runs when not on this machine: a distributed front end
/// (the Python package's Dask runner) cuts the mini-batch into parts at sub-batch
/// boundaries, has each part coded by [`code_part`] wherever it likes and hands the parts
/// back in order. The client then adds the sub-batches' statistics in order and updates D
/// as it would have, so the model is the same bits.
pub trait StepCoder: Sync {
    /// Codes the mini-batch `signals` (m × `dict.n`) with `dict` at sparsity `s`; returns
    /// its parts in order, together covering the batch, each but the last a whole number
    /// of [`SUB_BATCH`] signals.
    fn code(&self, dict: &Dictionary, signals: &[f32], s: usize) -> Result<Vec<CodedPart>>;
}

/// The batch's codes and its sub-batches' statistics from `parts`, checked against the
/// batch: `m` signals of sparsity slots `s`, K atoms of dimension n.
fn join_parts(parts: Vec<CodedPart>, m: usize, s: usize, k: usize, n: usize) -> Result<CodedPart> {
    let bad = |why: String| Error::Internal(format!("a distributed training step returned {why}"));
    let mut all = CodedPart::default();
    all.codes.s = s;
    let last = parts.len().saturating_sub(1);
    for (i, p) in parts.into_iter().enumerate() {
        let rows = p.codes.len();
        let subs = rows.div_ceil(SUB_BATCH);
        if p.codes.s != s && rows > 0 {
            return Err(bad(format!(
                "codes of {} slots for sparsity {s}",
                p.codes.s
            )));
        }
        if (i < last && rows % SUB_BATCH != 0)
            || p.codes.atoms.len() != rows * s
            || p.codes.values.len() != rows * s
            || p.codes.residual2.len() != rows
            || p.da.len() != subs * k * k
            || p.db.len() != subs * k * n
        {
            return Err(bad(format!(
                "a part of {rows} signals whose arrays do not match (part {i})"
            )));
        }
        if p.codes.atoms.iter().any(|&a| a as usize >= k)
            || p.codes.nnz.iter().any(|&c| c as usize > s)
        {
            return Err(bad(format!(
                "an atom index or count out of range (part {i})"
            )));
        }
        all.codes.atoms.extend(p.codes.atoms);
        all.codes.values.extend(p.codes.values);
        all.codes.nnz.extend(p.codes.nnz);
        all.codes.residual2.extend(p.codes.residual2);
        all.da.extend(p.da);
        all.db.extend(p.db);
    }
    if all.codes.len() != m {
        return Err(bad(format!(
            "codes of {} signals for a batch of {m}",
            all.codes.len()
        )));
    }
    Ok(all)
}

/// Adds ΔA, ΔB (one sub-batch's) to A and B, element by element.
fn add_statistics(a: &mut [f64], b: &mut [f64], da: &[f64], db: &[f64], n: usize) {
    a.iter_mut().zip(da.iter()).for_each(|(v, d)| *v += d);
    b.par_chunks_mut(n * 64)
        .zip(db.par_chunks(n * 64))
        .for_each(|(c, d)| c.iter_mut().zip(d).for_each(|(v, d)| *v += d));
}

/// Scales A and B by β (the forgetting factor) before a batch is added.
fn forget(a: &mut [f64], b: &mut [f64], beta: f64, n: usize) {
    if beta != 1.0 {
        a.iter_mut().for_each(|v| *v *= beta);
        b.par_chunks_mut(n * 64)
            .for_each(|c| c.iter_mut().for_each(|v| *v *= beta));
    }
}

/// Folds a coded batch into A and B: scales them by β, then adds each sub-batch's ΔA,
/// ΔB (see [`SUB_BATCH`]) in order. `da`, `db` are scratch of K×K and K×n.
#[allow(clippy::too_many_arguments)]
fn accumulate(
    a: &mut [f64],
    b: &mut [f64],
    da: &mut [f64],
    db: &mut [f64],
    beta: f64,
    codes: &Codes,
    signals: &[f32],
    k: usize,
    n: usize,
) {
    forget(a, b, beta, n);
    let m = codes.len();
    for lo in (0..m).step_by(SUB_BATCH) {
        let range = lo..(lo + SUB_BATCH).min(m);
        sub_batch_statistics(da, db, codes, range, signals, k, n);
        add_statistics(a, b, da, db, n);
    }
}

multiversion! {
    /// B's rows `lo..` (the atoms in `chunk`) += Σ_i x_ij f_i over the signals `range`, in
    /// order.
    fn accumulate_b(
        chunk: &mut [f64],
        lo: u32,
        codes: &Codes,
        range: std::ops::Range<usize>,
        signals: &[f32],
        n: usize,
    ) => accumulate_b_impl
}

#[inline(always)]
fn accumulate_b_impl(
    chunk: &mut [f64],
    lo: u32,
    codes: &Codes,
    range: std::ops::Range<usize>,
    signals: &[f32],
    n: usize,
) {
    let hi = lo + (chunk.len() / n) as u32;
    for i in range {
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
    let (mut da, mut db) = (vec![0.0; k * k], vec![0.0; k * n]);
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
        let beta = forgetting(st.seen, got as u64, ctx.params.forgetting);
        if let Some(coder) = ctx.coder {
            // Coded elsewhere; the statistics are added here in sub-batch order, as below.
            let part = join_parts(coder.code(&dict, chunk, s)?, got, s, k, n)?;
            ctx.pool.install(|| {
                forget(&mut st.a, &mut st.b, beta, n);
                for (da, db) in part.da.chunks(k * k).zip(part.db.chunks(k * n)) {
                    add_statistics(&mut st.a, &mut st.b, da, db, n);
                }
            });
            codes = part.codes;
        } else {
            ctx.pool
                .install(|| omp::encode(&dict, chunk, s, &mut codes));
            ctx.pool.install(|| {
                accumulate(
                    &mut st.a, &mut st.b, &mut da, &mut db, beta, &codes, chunk, k, n,
                )
            });
        }
        let batch_rmse = rmse(&codes, n);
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

    /// The distribution invariant: sub-batch statistics computed separately (by "workers",
    /// in any order, one of them twice) and added to βA, βB in sub-batch order give
    /// `accumulate`'s bits, on 1 and 2 threads.
    #[test]
    fn sub_batches_summed_in_order_equal_the_batch_whoever_computes_them() {
        let (k, n, s, m) = (24, 16, 3, 2 * SUB_BATCH + 37);
        let mut seed = 3u64;
        let mut rnd = || {
            seed = crate::hash::lcg(seed);
            crate::hash::unit(seed) - 0.5
        };
        let atoms: Vec<f32> = (0..k * n).map(|_| rnd() as f32).collect();
        let dict = omp::Dictionary::new(n, k, atoms);
        let signals: Vec<f32> = (0..m * n).map(|_| rnd() as f32).collect();
        let mut codes = Codes::default();
        omp::encode(&dict, &signals, s, &mut codes);
        let a0: Vec<f64> = (0..k * k).map(|_| rnd()).collect();
        let b0: Vec<f64> = (0..k * n).map(|_| rnd()).collect();
        let beta = 0.75;
        let pool = |t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
        };
        let whole = |threads| {
            let (mut a, mut b) = (a0.clone(), b0.clone());
            let (mut da, mut db) = (vec![0.0; k * k], vec![0.0; k * n]);
            pool(threads).install(|| {
                accumulate(
                    &mut a, &mut b, &mut da, &mut db, beta, &codes, &signals, k, n,
                )
            });
            (a, b)
        };
        let (a1, b1) = whole(1);
        assert_eq!(whole(2), (a1.clone(), b1.clone()));
        // Workers: sub-batches 2, 0, 1, 0 (0 twice), each from zero on its own pool.
        let ranges: Vec<_> = (0..m)
            .step_by(SUB_BATCH)
            .map(|lo| lo..(lo + SUB_BATCH).min(m))
            .collect();
        assert_eq!(ranges.len(), 3);
        let mut parts: Vec<Option<(Vec<f64>, Vec<f64>)>> = vec![None; 3];
        for (w, &i) in [2usize, 0, 1, 0].iter().enumerate() {
            let (mut da, mut db) = (vec![f64::NAN; k * k], vec![f64::NAN; k * n]);
            pool(1 + w % 2).install(|| {
                sub_batch_statistics(&mut da, &mut db, &codes, ranges[i].clone(), &signals, k, n)
            });
            parts[i] = Some((da, db));
        }
        let mut a: Vec<f64> = a0.iter().map(|v| v * beta).collect();
        let mut b: Vec<f64> = b0.iter().map(|v| v * beta).collect();
        for (da, db) in parts.into_iter().flatten() {
            a.iter_mut().zip(&da).for_each(|(v, d)| *v += d);
            b.iter_mut().zip(&db).for_each(|(v, d)| *v += d);
        }
        assert!(a.iter().zip(&a1).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(b.iter().zip(&b1).all(|(x, y)| x.to_bits() == y.to_bits()));
        // And the statistics are not trivially zero.
        assert!(a.iter().zip(&a0).any(|(x, y)| (x - y * beta).abs() > 1e-6));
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
