//! Dictionary learning and sparse coding (§II.B of the paper): Batch-OMP, exact and
//! streaming mini-batch K-SVD with checkpoints, and the `encode` stage.

pub mod checkpoint;
pub mod encode;
pub mod omp;
pub mod output;
pub mod rng;
pub mod signals;
pub mod simd;
pub mod train;
