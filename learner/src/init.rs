//! Orthogonal initialisation (Saxe et al. 2014), as `torch.nn.init.orthogonal_` does it.
//!
//! Draw a Gaussian matrix, orthonormalise it (QR with a positive diagonal in R, here by modified
//! Gram-Schmidt in f64), scale by the gain. For a weight `[out, in]` the rows are orthonormal when
//! `out <= in` and the columns are when `out >= in`: `W W^T = gain^2 I` or `W^T W = gain^2 I`.
//! `[out, in]` is also `candle_nn::Linear`'s layout, so the matrix is used as drawn.

use rand::Rng;
use rand_distr::StandardNormal;

/// A `[rows, cols]` row-major matrix, orthogonal up to `gain` (see the module doc).
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut impl Rng) -> Vec<f32> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    // Work on a tall matrix `[tall, wide]` (tall >= wide) whose columns we orthonormalise.
    let (tall, wide, transpose) = if rows >= cols {
        (rows, cols, false)
    } else {
        (cols, rows, true)
    };
    // Column-major storage: column j is a[j * tall .. (j + 1) * tall].
    let mut a: Vec<f64> = (0..tall * wide)
        .map(|_| rng.sample::<f64, _>(StandardNormal))
        .collect();
    for j in 0..wide {
        let (done, rest) = a.split_at_mut(j * tall);
        let col = &mut rest[..tall];
        // Two rounds of Gram-Schmidt keep orthogonality at machine precision.
        for _ in 0..2 {
            for k in 0..j {
                let q = &done[k * tall..(k + 1) * tall];
                let dot: f64 = q.iter().zip(col.iter()).map(|(x, y)| x * y).sum();
                col.iter_mut().zip(q).for_each(|(c, x)| *c -= dot * x);
            }
        }
        let norm: f64 = col.iter().map(|x| x * x).sum::<f64>().sqrt();
        // A Gaussian column is almost surely independent of the others; guard anyway.
        let norm = if norm > 1e-12 { norm } else { 1.0 };
        col.iter_mut().for_each(|c| *c /= norm);
    }
    let mut w = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            // Element (r, c) of the result; in the tall frame it is (r, c) or (c, r).
            let v = if transpose {
                a[r * tall + c]
            } else {
                a[c * tall + r]
            };
            w[r * cols + c] = (gain * v) as f32;
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn gram(w: &[f32], rows: usize, cols: usize, by_rows: bool) -> Vec<f64> {
        let n = if by_rows { rows } else { cols };
        let mut g = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                g[i * n + j] = if by_rows {
                    (0..cols)
                        .map(|k| w[i * cols + k] as f64 * w[j * cols + k] as f64)
                        .sum()
                } else {
                    (0..rows)
                        .map(|k| w[k * cols + i] as f64 * w[k * cols + j] as f64)
                        .sum()
                };
            }
        }
        g
    }

    #[test]
    fn orthogonal_with_the_right_gain() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for &(rows, cols, gain) in &[
            (64usize, 52usize, 2f64.sqrt()),
            (64, 64, 2f64.sqrt()),
            (1, 64, 1.0),
            (2, 64, 0.01),
        ] {
            let w = orthogonal(rows, cols, gain, &mut rng);
            let by_rows = rows <= cols;
            let g = gram(&w, rows, cols, by_rows);
            let n = if by_rows { rows } else { cols };
            for i in 0..n {
                for j in 0..n {
                    let want = if i == j { gain * gain } else { 0.0 };
                    assert!(
                        (g[i * n + j] - want).abs() < 1e-5 * gain.max(1.0).powi(2),
                        "{rows}x{cols} ({i},{j}) {}",
                        g[i * n + j]
                    );
                }
            }
        }
        // Seeded: the same seed gives the same matrix.
        let a = orthogonal(8, 4, 1.0, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let b = orthogonal(8, 4, 1.0, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        assert_eq!(a, b);
    }
}
