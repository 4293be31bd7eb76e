//! The reservoir: the worst-represented recent signals, kept (in the state, so in every
//! checkpoint) as replacements for dead and duplicate atoms (see [`super::atoms`]).

use crate::dict::omp::Codes;

/// The worst-represented recent signals, from which dead and duplicate atoms are replaced.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct Reservoir {
    pub(super) cap: usize,
    /// (squared error, order, signal), largest error first after `offer`.
    pub(super) items: Vec<(f64, u64, Vec<f32>)>,
}

impl Reservoir {
    /// Keeps the worst-represented of `signals` (coded as `codes`, the first numbered
    /// `order0`) among the `cap` worst seen so far.
    pub(super) fn offer(&mut self, signals: &[f32], n: usize, codes: &Codes, order0: u64) {
        let mut cand: Vec<(f64, u64, usize)> = codes
            .residual2
            .iter()
            .enumerate()
            .map(|(i, &e)| (e, order0 + i as u64, i))
            .collect();
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        cand.truncate(self.cap);
        for (e, o, i) in cand {
            self.items
                .push((e, o, signals[i * n..(i + 1) * n].to_vec()));
        }
        self.items
            .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        self.items.truncate(self.cap);
    }

    /// The worst-represented non-zero signal, removed.
    pub(super) fn take(&mut self) -> Option<Vec<f32>> {
        while !self.items.is_empty() {
            let (_, _, x) = self.items.remove(0);
            if x.iter().any(|&v| v != 0.0) {
                return Some(x);
            }
        }
        None
    }
}
