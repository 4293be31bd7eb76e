//! Grid k-nearest-neighbour and seed-rule throughput, in memory:
//! `cargo bench --bench knn_kernel`.
//! The 2M-point terrain of `datasets-tools terrain` (10 pts/m², zig-zag scan order, hills,
//! buildings and trees), written to a temporary LAS file and read back; k = 16 as the
//! normals take them, alone and with the PCA normal of every neighbourhood (the normals'
//! kernel), and the seeds at the spacing for R = 1. Prints the median of 5 runs for 1 and
//! for all threads, whether any query needed the k-d tree, and the seed count.

use patchdict::patches::extract::{pca_normal, seeds};
use patchdict::patches::knn::{for_each_knn, LazyTree};
use std::time::Instant;

fn main() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("terrain.las");
    datasets_tools::write_terrain(&path, 2_000_000, 10.0, 1).expect("terrain");
    let mut reader = las::Reader::from_path(&path).expect("read terrain");
    let pts: Vec<[f64; 3]> = reader
        .read_all()
        .expect("read terrain")
        .points()
        .map(|p| {
            let p = p.expect("point");
            [p.x, p.y, p.z]
        })
        .collect();
    let sources: Vec<u64> = (0..pts.len() as u64).collect();
    let all = std::thread::available_parallelism().map_or(1, |t| t.get());
    for threads in [1, all] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut times = Vec::new();
        let mut tree_built = false;
        for _ in 0..5 {
            let t = Instant::now();
            let tree = LazyTree::new(&pts);
            let kth = pool
                .install(|| for_each_knn(&pts, &sources, &tree, 16, |_, _, _, kth| kth))
                .expect("knn");
            times.push(t.elapsed().as_secs_f64());
            assert!(kth.iter().all(|d| d.is_finite()));
            tree_built = tree.is_built();
        }
        times.sort_by(f64::total_cmp);
        println!(
            "knn k=16, {} points: {threads} thread(s): median {:.2} M points/s (k-d tree built: {tree_built})",
            pts.len(),
            pts.len() as f64 / times[2] / 1e6,
        );
        // The normals' kernel: the same scan with the PCA of every neighbourhood.
        let mut times = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let tree = LazyTree::new(&pts);
            let normals = pool
                .install(|| for_each_knn(&pts, &sources, &tree, 16, |_, _, nb, _| pca_normal(nb)))
                .expect("knn");
            times.push(t.elapsed().as_secs_f64());
            assert!(normals.iter().all(|n| (n.norm() - 1.0).abs() < 1e-9));
        }
        times.sort_by(f64::total_cmp);
        println!(
            "knn k=16 + PCA normal, {} points: {threads} thread(s): median {:.2} M points/s",
            pts.len(),
            pts.len() as f64 / times[2] / 1e6,
        );
        // The seed rule on the same points at the default spacing for R = 1 (0.66 m).
        let mut times = Vec::new();
        let mut count = 0;
        for _ in 0..5 {
            let t = Instant::now();
            count = pool.install(|| seeds(&pts, &sources, 0.66)).len();
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        println!(
            "seeds S=0.66, {} points: {threads} thread(s): median {:.2} M points/s ({count} seeds)",
            pts.len(),
            pts.len() as f64 / times[2] / 1e6,
        );
    }
}
