//! The batch learner: exact K-SVD (Aharon, Elad & Bruckstein 2006) on signals held in
//! memory, each atom replaced by the leading singular pair of its restricted residual.

use super::atoms::{set_atom, MAX_COHERENCE};
use super::ctx::{heldout, rmse, Cadence, Ctx};
use super::params::DEFAULT_ITERATIONS;
use super::state::State;
use crate::dict::omp::{self, Codes};
use crate::dict::output;
use crate::dict::record::Metric;
use crate::error::Result;
use crate::progress::Phase;
use std::time::Instant;

/// Batch K-SVD replaces an atom used by fewer signals than this (KSVD-Box's threshold).
pub const MIN_USERS: usize = 4;

/// The leading left singular vector of E (n × m, column i at `e[i*n..]`), by power
/// iteration from `u` (the current atom), to a tolerance far below f32 resolution.
fn leading_singular(e: &[f64], n: usize, u: &mut [f64], v: &mut Vec<f64>) {
    let m = e.len() / n;
    v.resize(m, 0.0);
    let mut next = vec![0f64; n];
    for _ in 0..200 {
        for (i, vi) in v.iter_mut().enumerate() {
            *vi = e[i * n..(i + 1) * n]
                .iter()
                .zip(u.iter())
                .map(|(a, b)| a * b)
                .sum();
        }
        next.iter_mut().for_each(|x| *x = 0.0);
        for (i, &vi) in v.iter().enumerate() {
            for (x, &ev) in next.iter_mut().zip(&e[i * n..(i + 1) * n]) {
                *x += vi * ev;
            }
        }
        let norm = next.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm <= 1e-300 {
            return;
        }
        let mut change = 0.0;
        for (x, uv) in next.iter().zip(u.iter_mut()) {
            let nv = x / norm;
            change += (nv - *uv) * (nv - *uv);
            *uv = nv;
        }
        if change < 1e-24 {
            break;
        }
    }
}

/// Runs exact K-SVD iterations from `st` until the iteration cap.
pub(super) fn run_batch(
    ctx: &Ctx,
    st: &mut State,
    data: &[f32],
    held_x: &[f32],
    timings: &mut output::Timings,
) -> Result<()> {
    let (k, n, s) = (ctx.k, ctx.n, ctx.s);
    let rows = data.len() / n;
    let iters = ctx.params.iterations.unwrap_or(DEFAULT_ITERATIONS);
    let mut codes = Codes::default();
    let mut held_codes = Codes::default();
    let mut cadence = Cadence {
        last: Instant::now(),
    };
    let mut e: Vec<f64> = Vec::new();
    let mut v: Vec<f64> = Vec::new();
    let mut u = vec![0f64; n];
    // Progress counts the signals coded over all iterations.
    ctx.observer.begin(Phase::Train, rows as u64 * iters);
    while !st.done && st.step < iters {
        let t0 = Instant::now();
        let dict = st.dictionary(n, k);
        ctx.pool.install(|| omp::encode(&dict, data, s, &mut codes));
        let err = rmse(&codes, n);
        // Atom → (signal, slot) index.
        let mut index: Vec<Vec<(u32, u16)>> = vec![Vec::new(); k];
        let mut usage = vec![0u64; k];
        for i in 0..rows {
            for (t, &j) in codes.get(i).0.iter().enumerate() {
                index[j as usize].push((i as u32, t as u16));
                usage[j as usize] += 1;
            }
        }
        // Worst-represented signals first, for dead-atom replacement (KSVD-Box).
        let mut worst: Vec<usize> = (0..rows).collect();
        worst.sort_by(|&a, &b| {
            codes.residual2[b]
                .total_cmp(&codes.residual2[a])
                .then(a.cmp(&b))
        });
        let mut worst = worst.into_iter();
        let mut replaced = 0u64;
        for (j, users) in index.iter().enumerate() {
            // Used by fewer than KSVD-Box's 4 signals: replaced by the worst-represented
            // signal, as its `cleardict` does.
            if users.len() < MIN_USERS {
                for w in worst.by_ref() {
                    if set_atom(&mut st.d, j, n, &data[w * n..(w + 1) * n]) {
                        replaced += 1;
                        // Its few users no longer use it: later atoms' residuals must not
                        // subtract the old coefficient times the new atom.
                        for &(i, slot) in users {
                            codes.values[i as usize * codes.s + slot as usize] = 0.0;
                        }
                        break;
                    }
                }
                continue;
            }
            // E_j: each user's residual without atom j's contribution (current atoms).
            e.clear();
            e.resize(users.len() * n, 0.0);
            for (c, &(i, slot)) in users.iter().enumerate() {
                let col = &mut e[c * n..(c + 1) * n];
                for (x, &f) in col
                    .iter_mut()
                    .zip(&data[i as usize * n..(i as usize + 1) * n])
                {
                    *x = f as f64;
                }
                let base = i as usize * codes.s;
                for t in 0..codes.nnz[i as usize] as usize {
                    if t == slot as usize {
                        continue;
                    }
                    let a = codes.atoms[base + t] as usize;
                    let val = codes.values[base + t] as f64;
                    for (x, &dv) in col.iter_mut().zip(&st.d[a * n..(a + 1) * n]) {
                        *x -= val * dv;
                    }
                }
            }
            u.copy_from_slice(&st.d[j * n..(j + 1) * n]);
            leading_singular(&e, n, &mut u, &mut v);
            st.d[j * n..(j + 1) * n].copy_from_slice(&u);
            // The refreshed coefficients: x_j = E_jᵀ d_j (= σ v).
            for (c, &(i, slot)) in users.iter().enumerate() {
                let x: f64 = e[c * n..(c + 1) * n]
                    .iter()
                    .zip(&u)
                    .map(|(a, b)| a * b)
                    .sum();
                codes.values[i as usize * codes.s + slot as usize] = x as f32;
            }
        }
        // Duplicates: the less used of a pair above the coherence bound.
        let dict = st.dictionary(n, k);
        let mut doomed = vec![false; k];
        for i in 0..k {
            for j in i + 1..k {
                if (dict.gram[i * k + j] as f64).abs() > MAX_COHERENCE && !doomed[i] && !doomed[j] {
                    doomed[if usage[j] <= usage[i] { j } else { i }] = true;
                }
            }
        }
        for (j, _) in doomed.iter().enumerate().filter(|(_, &d)| d) {
            for w in worst.by_ref() {
                if set_atom(&mut st.d, j, n, &data[w * n..(w + 1) * n]) {
                    replaced += 1;
                    break;
                }
            }
        }
        let dict = st.dictionary(n, k);
        st.seen += rows as u64;
        st.step += 1;
        st.epoch = st.step as u32;
        st.usage_last = usage;
        let (held, held_surface) = heldout(ctx, &dict, held_x, &mut held_codes);
        st.metrics.push(Metric {
            step: st.step,
            epoch: st.epoch,
            seen: st.seen,
            batch_rmse: err,
            heldout_rmse: held,
            heldout_surface_error: held_surface,
            replaced,
            max_coherence: dict.max_coherence().0 as f64,
        });
        timings.insert(st.step, rows as f64 / t0.elapsed().as_secs_f64().max(1e-9));
        ctx.progress(st.seen, rows as u64 * iters, st.epoch, err);
        if st.step >= iters {
            st.done = true;
            ctx.checkpoint(st, timings)?;
        } else if cadence.due(ctx, st.step) {
            ctx.checkpoint(st, timings)?;
        }
    }
    if !st.done {
        st.done = true;
        ctx.checkpoint(st, timings)?;
    }
    Ok(())
}
