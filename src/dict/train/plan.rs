//! The memory plan ([`MemoryPlan`]): what the trainer holds against `--memory-budget`, the
//! mini-batch size that fits it, and whether the training rows are cached.

use super::params::{Algorithm, DEFAULT_BATCH};
use crate::dict::omp::{self, Codes};
use crate::dict::signals;
use crate::error::{Error, Result};
use crate::params::ParamError;

/// The memory plan: what the trainer holds, in bytes.
#[derive(Debug, Clone)]
pub struct MemoryPlan {
    /// (what, bytes), summed against the budget.
    pub items: Vec<(String, u64)>,
    /// True when the training rows are held in memory (no re-reading per epoch).
    pub in_memory: bool,
    /// Mini-batch size.
    pub batch: usize,
}

impl MemoryPlan {
    /// Bytes in total.
    pub fn total(&self) -> u64 {
        self.items.iter().map(|i| i.1).sum()
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn plan_memory(
    k: usize,
    n: usize,
    s: usize,
    threads: usize,
    holdout: u64,
    train_rows: u64,
    reservoir: usize,
    algorithm: Algorithm,
    batch: Option<usize>,
    budget: u64,
    cache: bool,
) -> Result<MemoryPlan> {
    let (k64, n64) = (k as u64, n as u64);
    let code = Codes::bytes_per_signal(s);
    let mut fixed = vec![
        (
            "dictionary (f64 master, f32 copy and its packed transpose)".to_string(),
            k64 * n64 * 12 + super::super::gemm::Packed::bytes(n, k),
        ),
        (
            "Gram matrix G and its diagonal".to_string(),
            k64 * k64 * 4 + k64 * 8,
        ),
        ("statistics A (f64)".to_string(), k64 * k64 * 8),
        ("statistics B (f64)".to_string(), k64 * n64 * 8),
        (
            "one sub-batch's ΔA, ΔB (f64)".to_string(),
            k64 * k64 * 8 + k64 * n64 * 8,
        ),
        (
            "coding scratch".to_string(),
            threads as u64 * omp::scratch_bytes(k, s),
        ),
        (
            "decode buffers".to_string(),
            signals::decode_bytes(n) + n64 * 4 * signals::DECODE_ROWS as u64,
        ),
        (
            "reservoir".to_string(),
            reservoir as u64 * (n64 * 4 + 64) * 2,
        ),
        (
            "held-out rows and codes".to_string(),
            holdout * (n64 * 4 + code + 16),
        ),
        (
            "initial-atom candidates".to_string(),
            2 * k64 * (n64 * 4 + 16),
        ),
        ("atom sweep P = A·D (f64)".to_string(), k64 * n64 * 8),
        (
            "dictionary being rebuilt".to_string(),
            k64 * n64 * 4 + k64 * k64 * 4,
        ),
        (
            // The encoded state and its framed copy; the metrics it also holds grow by
            // 56 bytes a step and are not counted.
            "checkpoint being written (×2)".to_string(),
            2 * ((2 * k64 * n64 + k64 * k64 + 3 * k64) * 8 + reservoir as u64 * (n64 * 4 + 32)),
        ),
    ];
    let fixed_sum: u64 = fixed.iter().map(|i| i.1).sum();
    let per_batch_row = n64 * 4 + code;
    let data = train_rows * (n64 * 4 + 12);
    if algorithm == Algorithm::Batch {
        // All signals, their codes, the per-atom index, and the worst-case restricted
        // residual (an atom used by every signal).
        fixed.push(("training signals".into(), data));
        fixed.push(("codes of all signals".into(), train_rows * code));
        // The per-atom lists may hold up to twice their length while they grow.
        fixed.push(("atom → signal index".into(), 2 * train_rows * s as u64 * 8));
        fixed.push(("worst-signal order".into(), train_rows * 8));
        fixed.push((
            "restricted residual (worst case)".into(),
            train_rows * n64 * 8,
        ));
        let plan = MemoryPlan {
            items: fixed,
            in_memory: true,
            batch: train_rows as usize,
        };
        if plan.total() > budget {
            return Err(refusal(
                &plan,
                budget,
                "batch K-SVD holds every signal: use the online algorithm or a larger budget",
            ));
        }
        return Ok(plan);
    }
    // The default batch is chosen without the per-thread scratch, so that it (and with it
    // the result) does not depend on the thread count; the full plan is checked below.
    let scratch = threads as u64 * omp::scratch_bytes(k, s);
    let fit = |b: usize| {
        (b as u64)
            .checked_mul(per_batch_row)
            .is_some_and(|v| fixed_sum - scratch + v <= budget)
    };
    let b = match batch {
        Some(b) => b.min(train_rows.max(1) as usize),
        None => {
            // At most 1/8 of the data, so that even a small set gets several updates an
            // epoch.
            let mut b = DEFAULT_BATCH.min((train_rows / 8).max(64) as usize);
            while b > 64 && !fit(b) {
                b /= 2;
            }
            b
        }
    };
    fixed.push((
        format!("mini-batch ({b} signals and codes)"),
        (b as u64).saturating_mul(per_batch_row),
    ));
    let mut plan = MemoryPlan {
        items: fixed,
        in_memory: false,
        batch: b,
    };
    if plan.total() > budget {
        return Err(refusal(
            &plan,
            budget,
            "use a smaller batch size or fewer atoms, or a larger budget",
        ));
    }
    // Whole training set in memory when it fits beside everything else: later epochs then
    // cost no decoding. The result is the same either way.
    if cache && plan.total() + data <= budget {
        plan.items.push(("training signals (cached)".into(), data));
        plan.in_memory = true;
    }
    Ok(plan)
}

fn mib(b: u64) -> String {
    format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64)
}

fn refusal(plan: &MemoryPlan, budget: u64, hint: &str) -> Error {
    let items: Vec<String> = plan
        .items
        .iter()
        .map(|(w, b)| format!("{w} {}", mib(*b)))
        .collect();
    Error::Param(ParamError::new(
        "memory_budget",
        mib(budget),
        format!(
            "room for the trainer: it needs {} ({}); {hint}",
            mib(plan.total()),
            items.join(", ")
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIB: u64 = 1 << 20;

    /// K = 256, n = 256, s = 8 on `threads` threads with 10,000 held-out rows.
    fn plan(
        threads: usize,
        train_rows: u64,
        algorithm: Algorithm,
        batch: Option<usize>,
        budget: u64,
        cache: bool,
    ) -> Result<MemoryPlan> {
        plan_memory(
            256, 256, 8, threads, 10_000, train_rows, 256, algorithm, batch, budget, cache,
        )
    }

    #[test]
    fn the_default_batch_fits_the_budget_and_ignores_the_thread_count() {
        let roomy = plan(1, 1_000_000, Algorithm::Online, None, 512 * MIB, false).unwrap();
        assert_eq!(roomy.batch, DEFAULT_BATCH);
        assert!(!roomy.in_memory);
        assert!(roomy.total() <= 512 * MIB);
        // A tight budget halves the batch until it fits (K = 64, n = 4096: the batch is a
        // large share of the plan); the thread count changes only the scratch, never the
        // batch, and so never the result.
        for threads in [1, 2, 8] {
            let p = plan_memory(
                64,
                4096,
                4,
                threads,
                0,
                1_000_000,
                64,
                Algorithm::Online,
                None,
                146 * MIB,
                false,
            )
            .unwrap();
            assert_eq!(p.batch, 512, "{threads} threads");
            assert!(p.total() <= 146 * MIB, "{threads}: {}", p.total());
        }
        // At most an eighth of a small data set (at least 64), so an epoch has updates.
        let small = plan(1, 2_000, Algorithm::Online, None, 512 * MIB, false).unwrap();
        assert_eq!(small.batch, 250);
        let tiny = plan(1, 100, Algorithm::Online, None, 512 * MIB, false).unwrap();
        assert_eq!(tiny.batch, 64);
        // An explicit batch is kept, but never more than the rows.
        let given = plan(1, 2_000, Algorithm::Online, Some(5_000), 512 * MIB, false).unwrap();
        assert_eq!(given.batch, 2_000);
    }

    #[test]
    fn the_rows_are_cached_only_when_asked_and_when_they_fit() {
        let rows = 100_000;
        let cached = plan(1, rows, Algorithm::Online, None, 512 * MIB, true).unwrap();
        let streamed = plan(1, rows, Algorithm::Online, None, 512 * MIB, false).unwrap();
        assert!(cached.in_memory && !streamed.in_memory);
        assert_eq!(cached.batch, streamed.batch);
        assert_eq!(
            cached.total() - streamed.total(),
            rows * (256 * 4 + 12),
            "the cache is the one difference"
        );
        let big = plan(1, 10_000_000, Algorithm::Online, None, 512 * MIB, true).unwrap();
        assert!(!big.in_memory, "10M rows of 1 KiB do not fit 512 MiB");
    }

    #[test]
    fn a_budget_too_small_is_refused_with_every_item() {
        let e = plan(1, 1_000_000, Algorithm::Online, None, 4 * MIB, true).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Param(_)), "{e:?}");
        assert!(
            msg.contains("memory_budget = 4.0 MiB: expected room for the trainer")
                && msg.contains("Gram matrix G")
                && msg.contains("mini-batch (64 signals and codes)"),
            "{msg}"
        );
        let e = plan(
            1,
            1_000_000,
            Algorithm::Online,
            Some(1 << 40),
            512 * MIB,
            true,
        );
        assert!(e.is_err(), "an explicit batch that cannot fit is refused");
    }

    #[test]
    fn batch_k_svd_holds_every_signal_or_is_refused() {
        let p = plan(1, 10_000, Algorithm::Batch, None, 512 * MIB, false).unwrap();
        assert!(
            p.in_memory,
            "batch K-SVD always holds the rows, cache or not"
        );
        assert_eq!(p.batch, 10_000);
        assert!(p.items.iter().any(|(w, _)| w == "training signals"));
        let e = plan(1, 10_000_000, Algorithm::Batch, None, 512 * MIB, true).unwrap_err();
        assert!(e.to_string().contains("use the online algorithm"), "{e}");
    }
}
