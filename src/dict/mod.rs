//! Dictionary learning and sparse coding (§II.B of the paper): Batch-OMP, exact and
//! streaming mini-batch K-SVD with checkpoints, and the `encode` stage.

pub mod checkpoint;
pub mod encode;
pub mod gemm;
pub mod omp;
pub mod output;
pub mod pages;
mod record;
pub mod signals;
pub mod simd;
pub mod surface;
pub mod train;

/// A rayon pool of `threads` workers (0: one per core) for the coding loops.
pub(crate) fn pool(threads: usize) -> crate::Result<rayon::ThreadPool> {
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |t| t.get())
    } else {
        threads
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| crate::Error::Internal(format!("cannot start threads: {e}")))
}
