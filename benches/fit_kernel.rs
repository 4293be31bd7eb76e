//! RBF fit throughput, in memory, one thread: `cargo bench --bench fit_kernel`.
//! Supports of N = 16, 31 (the median at R = 1 on a 10 pts/m² scan), 64 and 96 points,
//! uniform over the unit disc (R = 1), heights a smooth bowl with a step plus noise, fitted
//! with the default grid (G = 16, W = Δ), λ and κ, so every size takes the data-space solve.
//! The lattice tables are made before timing (a run makes them once). Prints
//! the median and the least of 11 runs of µs per fit and a checksum of the coefficients, so
//! that two builds can be compared for speed and for bits. Sizes given as arguments
//! (`cargo bench --bench fit_kernel -- 31`) replace the four.

use patchdict::patches::fit::{Fitter, Prior};
use patchdict::patches::params::{DEFAULT_LAMBDA, DEFAULT_SMOOTHNESS};
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let prior = Arc::new(Prior::new(16, 2.0 / 15.0));
    let mut st = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = move || {
        st = patchdict::hash::lcg(st);
        patchdict::hash::unit(st)
    };
    let given: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let sizes = if given.is_empty() {
        vec![16, 31, 64, 96]
    } else {
        given
    };
    for n in sizes {
        let supports: Vec<(Vec<[f64; 2]>, Vec<f64>)> = (0..1000)
            .map(|_| {
                let (mut uv, mut h) = (Vec::new(), Vec::new());
                while uv.len() < n {
                    let (u, v) = (rnd() * 2.0 - 1.0, rnd() * 2.0 - 1.0);
                    if u * u + v * v <= 1.0 {
                        uv.push([u, v]);
                        let step = if u > 0.2 { 0.1 } else { 0.0 };
                        h.push(0.3 * (u * u + v * v) + step + 0.01 * (rnd() - 0.5));
                    }
                }
                (uv, h)
            })
            .collect();
        let mut fitter = Fitter::new(prior.clone(), 1.0, DEFAULT_LAMBDA, DEFAULT_SMOOTHNESS);
        // Warm: makes the lattice tables.
        fitter.fit(&supports[0].0, &supports[0].1);
        let mut times = Vec::new();
        let mut sum = 0u64;
        for _ in 0..11 {
            let t = Instant::now();
            sum = 0;
            for (uv, h) in &supports {
                let fit = fitter.fit(uv, h);
                for c in &fit.coeffs {
                    sum = sum.wrapping_mul(31).wrapping_add(u64::from(c.to_bits()));
                }
            }
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        println!(
            "fit N = {n}: median {:.2} µs per fit, least {:.2} (coefficient checksum {sum:016x})",
            times[5] / supports.len() as f64 * 1e6,
            times[0] / supports.len() as f64 * 1e6
        );
    }
}
