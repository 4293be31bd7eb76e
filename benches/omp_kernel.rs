//! Batch-OMP kernel throughput, in memory, without Parquet: `cargo bench --bench omp_kernel`.
//! Prints the median of 7 runs for 1 and for all threads (K = n = 256, s = 8, as the
//! shared anchors measure SPAMS `omp`), and the correlation GEMM alone on one thread
//! (blocks of 256 signals against the packed Dᵀ, as `encode` runs it), in GFLOP/s.

use patchdict::dict::gemm::Packed;
use patchdict::dict::omp::{encode, Codes, Dictionary, BLOCK};
use std::time::Instant;

fn lcg(state: &mut u64) -> f32 {
    *state = patchdict::hash::lcg(*state);
    ((*state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
}

fn main() {
    let (n, k, s, m) = (256usize, 256usize, 8usize, 100_000usize);
    let mut st = 1u64;
    let mut atoms: Vec<f32> = (0..n * k).map(|_| lcg(&mut st)).collect();
    for a in atoms.chunks_mut(n) {
        let norm = a.iter().map(|v| v * v).sum::<f32>().sqrt();
        a.iter_mut().for_each(|v| *v /= norm);
    }
    let dict = Dictionary::new(n, k, atoms);
    let x: Vec<f32> = (0..m * n).map(|_| lcg(&mut st)).collect();
    // The GEMM alone: C = F·Dᵀ block by block, 2·n·K flops a signal.
    let packed = Packed::new(n, k, &dict.atoms);
    let mut c = vec![0f32; BLOCK * k];
    let mut times = Vec::new();
    for _ in 0..7 {
        let t = Instant::now();
        for block in x.chunks(BLOCK * n) {
            packed.correlate(&dict.atoms, block, &mut c);
        }
        times.push(t.elapsed().as_secs_f64());
        std::hint::black_box(&c);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "correlation GEMM n={n} K={k}: 1 thread: median {:.1} GFLOP/s (FMA kernel: {})",
        2.0 * (m * n * k) as f64 / times[3] / 1e9,
        Packed::has_kernel()
    );
    let all = std::thread::available_parallelism().map_or(1, |t| t.get());
    for threads in [1, all] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut times = Vec::new();
        let mut codes = Codes::default();
        for _ in 0..7 {
            let t = Instant::now();
            pool.install(|| encode(&dict, &x, s, &mut codes));
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        println!(
            "omp K={k} n={n} s={s}: {threads} thread(s): median {:.0} signals/s",
            m as f64 / times[3]
        );
    }
}
