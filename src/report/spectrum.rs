//! The maths behind the spectrum figures: singular values and principal atoms (right
//! singular vectors) of the dictionary, and its coherence.

use crate::error::{Error, Location, Result};
use std::path::Path;

/// The coherence needs the K×K Gram matrix; above this K it is left out.
pub(super) const MAX_COHERENCE_ATOMS: usize = 16384;

/// The singular values of D (K × n), largest first (with their rank index), and the right
/// singular vectors of the largest 4, from the eigen-decomposition of the smaller Gram
/// matrix (D Dᵀ or Dᵀ D), so a long dimension or many atoms cost min(K, n)² memory.
/// `path` names the dictionary in the error for min(K, n) > 8192.
#[allow(clippy::type_complexity)]
pub(super) fn singular(
    d: &[f32],
    k: usize,
    n: usize,
    path: &Path,
) -> Result<(Vec<(f64, usize)>, Vec<Vec<f32>>)> {
    let m = k.min(n);
    if m > 8192 {
        return Err(Error::malformed(
            path,
            Location::File,
            format!("{k} × {n}: too large for the singular-value plots (min(K, n) ≤ 8192)"),
        ));
    }
    let at = |i: usize, j: usize| d[i * n + j] as f64;
    let gram = if k <= n {
        nalgebra::DMatrix::from_fn(k, k, |a, b| {
            (0..n).map(|j| at(a, j) * at(b, j)).sum::<f64>()
        })
    } else {
        nalgebra::DMatrix::from_fn(n, n, |a, b| {
            (0..k).map(|i| at(i, a) * at(i, b)).sum::<f64>()
        })
    };
    let eig = gram.symmetric_eigen();
    let mut sv: Vec<(f64, usize)> = eig
        .eigenvalues
        .iter()
        .map(|&l| l.max(0.0).sqrt())
        .zip(0..)
        .collect();
    sv.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let top = sv.first().map_or(0.0, |p| p.0);
    let mut right = Vec::new();
    for &(s, idx) in sv.iter().take(4) {
        let col = eig.eigenvectors.column(idx);
        let v: Vec<f32> = if k <= n {
            // v = Dᵀ u / σ.
            (0..n)
                // A zero singular value (a rank-deficient dictionary) has no direction.
                .map(|j| {
                    if s <= 1e-9 * top {
                        0.0
                    } else {
                        (0..k).map(|i| at(i, j) * col[i]).sum::<f64>() / s
                    }
                })
                .map(|x| x as f32)
                .collect()
        } else {
            col.iter().map(|&x| x as f32).collect()
        };
        right.push(v);
    }
    Ok((sv, right))
}

/// The largest |⟨dᵢ, dⱼ⟩| (i ≠ j) of the K atoms of length n in `d` (in f32, as the
/// report prints it), or None above [`MAX_COHERENCE_ATOMS`] atoms.
pub(super) fn max_coherence(d: &[f32], k: usize, n: usize) -> Option<f32> {
    (k <= MAX_COHERENCE_ATOMS).then(|| {
        crate::dict::omp::Dictionary::new(n, k, d.to_vec())
            .max_coherence()
            .0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    /// |v| up to sign equals e_j.
    fn is_axis(v: &[f32], j: usize) -> bool {
        v.iter()
            .enumerate()
            .all(|(i, &x)| (x.abs() - if i == j { 1.0 } else { 0.0 }).abs() < 1e-6)
    }

    #[test]
    fn singular_values_of_a_scaled_permutation() {
        // D = [[0, 3, 0], [2, 0, 0]] (K = 2 ≤ n = 3): σ = 3, 2; v = e₁, e₀.
        let d = [0.0, 3.0, 0.0, 2.0, 0.0, 0.0];
        let (sv, right) = singular(&d, 2, 3, Path::new("d.npy")).unwrap();
        assert_eq!(sv.len(), 2);
        assert!(close(sv[0].0, 3.0) && close(sv[1].0, 2.0), "{sv:?}");
        assert_eq!(right.len(), 2);
        assert!(is_axis(&right[0], 1) && is_axis(&right[1], 0), "{right:?}");
    }

    #[test]
    fn singular_values_with_more_atoms_than_dimensions() {
        // K = 3 > n = 2: the n × n Gram DᵀD = diag(1 + 16, 4); σ = √17, 2.
        let d = [1.0, 0.0, 0.0, 2.0, 4.0, 0.0];
        let (sv, right) = singular(&d, 3, 2, Path::new("d.npy")).unwrap();
        assert_eq!(sv.len(), 2);
        assert!(
            close(sv[0].0, 17f64.sqrt()) && close(sv[1].0, 2.0),
            "{sv:?}"
        );
        assert!(is_axis(&right[0], 0) && is_axis(&right[1], 1), "{right:?}");
    }

    #[test]
    fn a_rank_deficient_dictionary_has_zero_vectors() {
        // Two equal atoms: σ = √2·|d|, 0; the second right vector is left at zero.
        let d = [3.0, 4.0, 3.0, 4.0];
        let (sv, right) = singular(&d, 2, 2, Path::new("d.npy")).unwrap();
        assert!(close(sv[0].0, 50f64.sqrt()), "{sv:?}");
        assert!(sv[1].0 < 1e-6, "{sv:?}");
        assert!(right[1].iter().all(|&x| x == 0.0), "{right:?}");
        let v = &right[0];
        assert!((v[0].abs() - 0.6).abs() < 1e-6 && (v[1].abs() - 0.8).abs() < 1e-6);
    }

    #[test]
    fn too_large_a_dictionary_is_refused() {
        let (k, n) = (8193, 8193);
        // The size check comes before any use of `d`.
        let e = singular(&[], k, n, Path::new("d.npy")).err().unwrap();
        assert!(e.to_string().contains("too large"), "{e}");
    }

    #[test]
    fn coherence_of_two_unit_atoms() {
        let d = [1.0, 0.0, 0.6, 0.8];
        let c = max_coherence(&d, 2, 2).unwrap();
        assert!((c - 0.6).abs() < 1e-6, "{c}");
        assert_eq!(max_coherence(&[], MAX_COHERENCE_ATOMS + 1, 1), None);
    }
}
