//! Atoms: the initial ones (seeded candidate rows), and the online learner's replacement
//! of duplicate and dead atoms by reservoir signals.

use super::source::{train_index, Source};
use super::state::State;
use crate::dict::omp::Dictionary;
use crate::dict::signals::{Cursor, SignalSet};
use crate::error::{Error, Result};

/// Two atoms more coherent than this are duplicates (KSVD-Box's threshold).
pub const MAX_COHERENCE: f64 = 0.99;

/// The initial atoms (K × n, f64): the candidate rows `cand` in order (from `data`, the
/// cached training rows, when `in_memory`, else already read into `cand_x`), skipping zero
/// signals; when too few are non-zero, the first non-zero training rows in order instead.
#[allow(clippy::too_many_arguments)]
pub(super) fn initial_atoms(
    set: &SignalSet,
    held: &[(u32, u64)],
    cand: &[(u32, u64)],
    data: &[f32],
    cand_x: Vec<f32>,
    in_memory: bool,
    k: usize,
    train_rows: u64,
) -> Result<Vec<f64>> {
    let n = set.dim;
    let cx = if in_memory {
        let mut v = Vec::with_capacity(cand.len() * n);
        for &c in cand {
            let i = train_index(set, held, c);
            v.extend_from_slice(&data[i * n..(i + 1) * n]);
        }
        v
    } else {
        cand_x
    };
    let mut d = vec![0f64; k * n];
    let mut j = 0;
    for x in cx.chunks_exact(n) {
        if j < k && set_atom(&mut d, j, n, x) {
            j += 1;
        }
    }
    if j < k {
        // Mostly zero signals (flat patches, duplicated points): take the first
        // non-zero training rows in order instead.
        j = 0;
        if in_memory {
            for x in data.chunks_exact(n) {
                if j < k && set_atom(&mut d, j, n, x) {
                    j += 1;
                }
            }
        } else {
            let mut src = Source::Stream {
                set,
                held,
                stream: None,
                pending: None,
            };
            let (mut c, mut o, mut buf) = (Cursor::default(), 0u64, Vec::new());
            while j < k && src.fill(n, &mut c, &mut o, 4096, &mut buf)? > 0 {
                for x in buf.chunks_exact(n) {
                    if j < k && set_atom(&mut d, j, n, x) {
                        j += 1;
                    }
                }
            }
        }
    }
    if j < k {
        return Err(Error::Param(crate::params::ParamError::new(
            "atoms",
            k,
            format!(
                "at most the {j} non-zero training signals (of {train_rows}), which initialise the atoms"
            ),
        )));
    }
    Ok(d)
}

/// Sets atom `j` to `x` normalised; false (atom unchanged) when `x` is zero or not finite.
pub(super) fn set_atom(d: &mut [f64], j: usize, n: usize, x: &[f32]) -> bool {
    let norm = x.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
    if norm <= 0.0 || !norm.is_finite() {
        return false;
    }
    for (dv, &xv) in d[j * n..(j + 1) * n].iter_mut().zip(x) {
        *dv = xv as f64 / norm;
    }
    true
}

/// Replaces duplicates (coherence above [`MAX_COHERENCE`]) and, when `dead` is set, atoms
/// unused over the window, from the reservoir; resets their rows and columns of A and B.
/// Returns how many were replaced.
pub(super) fn replace_atoms(
    st: &mut State,
    dict: &Dictionary,
    k: usize,
    n: usize,
    dead: bool,
) -> u64 {
    let mut doomed = vec![false; k];
    for i in 0..k {
        for j in i + 1..k {
            if (dict.gram[i * k + j] as f64).abs() > MAX_COHERENCE && !doomed[i] && !doomed[j] {
                // Keep the more used of the pair.
                let loser = if st.usage_window[j] <= st.usage_window[i] {
                    j
                } else {
                    i
                };
                doomed[loser] = true;
            }
        }
    }
    if dead {
        for (doom, &u) in doomed.iter_mut().zip(&st.usage_window) {
            *doom |= u == 0;
        }
    }
    let mut replaced = 0;
    for (j, _) in doomed.iter().enumerate().filter(|(_, &d)| d) {
        let Some(x) = st.reservoir.take() else { break };
        if set_atom(&mut st.d, j, n, &x) {
            for i in 0..k {
                st.a[j * k + i] = 0.0;
                st.a[i * k + j] = 0.0;
            }
            st.b[j * n..(j + 1) * n].iter_mut().for_each(|v| *v = 0.0);
            st.usage_window[j] = 0;
            replaced += 1;
        }
    }
    replaced
}
