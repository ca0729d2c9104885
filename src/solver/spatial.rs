//! The spatial model: a Gaussian mixture over reference coordinates (paper eqs. 4–5)
//! and its deterministic k-means++ start (in place of the paper's random start, §5.2).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::geometry::{Mat3, Real, Vec3};

const LOG_2PI: Real = 1.837_877_066_409_345_5;

/// One spatial Gaussian `N(·; μ_k, Σ_k)`, with its inverse and log-normaliser cached.
#[derive(Debug, Clone, PartialEq)]
pub struct SpatialGaussian {
    /// Mean `μ_k`.
    pub mean: Vec3,
    /// Full covariance `Σ_k` (ridge included).
    pub covariance: Mat3,
    inverse: Mat3,
    log_norm: Real,
}

impl SpatialGaussian {
    /// A Gaussian with the given mean and covariance; the covariance must be symmetric
    /// positive definite (the caller adds a ridge). Falls back to an isotropic matrix of
    /// the same trace if it is not.
    pub fn new(mean: Vec3, covariance: Mat3) -> Self {
        let sym = (covariance + covariance.transpose()) * 0.5;
        let chol = nalgebra::Cholesky::new(sym).or_else(|| {
            let s = (sym.trace() / 3.0).abs().max(Real::MIN_POSITIVE.sqrt());
            nalgebra::Cholesky::new(Mat3::identity() * s)
        });
        let chol = chol.expect("isotropic fallback is positive definite");
        let l = chol.l();
        let log_det = 2.0 * (l[(0, 0)].ln() + l[(1, 1)].ln() + l[(2, 2)].ln());
        Self {
            mean,
            covariance: chol.l() * chol.l().transpose(),
            inverse: chol.inverse(),
            log_norm: -0.5 * (3.0 * LOG_2PI + log_det),
        }
    }

    /// `log N(x; μ, Σ)`.
    #[inline]
    pub fn log_density(&self, x: &Vec3) -> Real {
        let d = x - self.mean;
        self.log_norm - 0.5 * d.dot(&(self.inverse * d))
    }
}

/// `log N(o; p, σ² I)` from the squared distance `‖o − p‖²`.
#[inline]
pub fn log_isotropic(sq_dist: Real, sigma2: Real) -> Real {
    -1.5 * (LOG_2PI + sigma2.ln()) - 0.5 * sq_dist / sigma2
}

/// Weighted mean and covariance of points (ridge `ridge2 · I` added).
pub fn weighted_gaussian(points: &[Vec3], weights: &[Real], ridge2: Real) -> Option<(Vec3, Mat3)> {
    let w: Real = weights.iter().sum();
    if !(w > 0.0) {
        return None;
    }
    let mean = points
        .iter()
        .zip(weights)
        .map(|(p, w)| p * *w)
        .sum::<Vec3>()
        / w;
    let cov = points
        .iter()
        .zip(weights)
        .map(|(p, w)| {
            let d = p - mean;
            (d * d.transpose()) * *w
        })
        .sum::<Mat3>()
        / w;
    Some((mean, cov + Mat3::identity() * ridge2))
}

/// Hard k-means on the reference vertices, seeded by k-means++ with `rng`, then
/// `lloyd_iterations` Lloyd steps. Returns the label of every point; every label in
/// `0..k` has at least one point (requires `k ≤ points.len()`).
pub fn kmeans_pp(
    points: &[Vec3],
    k: usize,
    lloyd_iterations: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    assert!(k >= 1 && k <= points.len(), "k-means needs 1 ≤ k ≤ points");
    let n = points.len();
    let mut centers = Vec::with_capacity(k);
    centers.push(points[rng.random_range(0..n)]);
    let mut d2: Vec<Real> = points
        .iter()
        .map(|p| (p - centers[0]).norm_squared())
        .collect();
    while centers.len() < k {
        let total: Real = d2.iter().sum();
        let next = if total > 0.0 {
            let mut target = rng.random::<Real>() * total;
            let mut chosen = n - 1;
            for (i, d) in d2.iter().enumerate() {
                if target < *d {
                    chosen = i;
                    break;
                }
                target -= d;
            }
            chosen
        } else {
            // All remaining points coincide with centres: any unused index will do.
            centers.len()
        };
        let c = points[next];
        centers.push(c);
        for (d, p) in d2.iter_mut().zip(points) {
            *d = d.min((p - c).norm_squared());
        }
    }
    let mut labels = vec![0usize; n];
    for _ in 0..=lloyd_iterations {
        for (l, p) in labels.iter_mut().zip(points) {
            *l = nearest(&centers, p);
        }
        let mut sums = vec![Vec3::zeros(); k];
        let mut counts = vec![0usize; k];
        for (l, p) in labels.iter().zip(points) {
            sums[*l] += p;
            counts[*l] += 1;
        }
        for j in 0..k {
            if counts[j] > 0 {
                centers[j] = sums[j] / counts[j] as Real;
            }
        }
    }
    // NOTE: an empty cluster (possible with duplicate points) takes the point farthest
    // from its centre, so that every part starts with support.
    loop {
        let mut counts = vec![0usize; k];
        for l in &labels {
            counts[*l] += 1;
        }
        let Some(empty) = counts.iter().position(|c| *c == 0) else {
            break;
        };
        let far = (0..n)
            .filter(|i| counts[labels[*i]] > 1)
            .max_by(|a, b| {
                let da = (points[*a] - centers[labels[*a]]).norm_squared();
                let db = (points[*b] - centers[labels[*b]]).norm_squared();
                da.total_cmp(&db).then(b.cmp(a))
            })
            .expect("k ≤ n leaves a cluster with two points");
        labels[far] = empty;
        centers[empty] = points[far];
    }
    labels
}

fn nearest(centers: &[Vec3], p: &Vec3) -> usize {
    let mut best = 0;
    let mut best_d = Real::INFINITY;
    for (j, c) in centers.iter().enumerate() {
        let d = (p - c).norm_squared();
        if d < best_d {
            best_d = d;
            best = j;
        }
    }
    best
}

/// `log Σ exp(values)`, `−∞` for an empty or all-`−∞` input.
#[inline]
pub fn log_sum_exp(values: impl Iterator<Item = Real> + Clone) -> Real {
    let max = values.clone().fold(Real::NEG_INFINITY, Real::max);
    if max == Real::NEG_INFINITY {
        return max;
    }
    max + values.map(|v| (v - max).exp()).sum::<Real>().ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn log_density_matches_closed_form() {
        let cov = Mat3::new(2.0, 0.3, 0.0, 0.3, 1.0, 0.1, 0.0, 0.1, 0.5);
        let g = SpatialGaussian::new(Vec3::new(1.0, 2.0, 3.0), cov);
        let x = Vec3::new(1.5, 1.0, 2.0);
        let d = x - g.mean;
        let expected = -0.5 * (3.0 * LOG_2PI + cov.determinant().ln())
            - 0.5 * d.dot(&(cov.try_inverse().unwrap() * d));
        assert!((g.log_density(&x) - expected).abs() < 1e-12);
    }

    #[test]
    fn kmeans_separates_two_blobs_and_is_seeded() {
        let mut pts = vec![];
        for i in 0..50 {
            let f = i as Real * 0.01;
            pts.push(Vec3::new(f, 0.0, 0.0));
            pts.push(Vec3::new(10.0 + f, 0.0, 0.0));
        }
        let a = kmeans_pp(&pts, 2, 5, &mut ChaCha8Rng::seed_from_u64(1));
        let b = kmeans_pp(&pts, 2, 5, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(a, b);
        for i in 0..50 {
            assert_eq!(a[2 * i], a[0]);
            assert_eq!(a[2 * i + 1], a[1]);
        }
        assert_ne!(a[0], a[1]);
    }

    #[test]
    fn kmeans_gives_every_cluster_a_point_even_with_duplicates() {
        let pts = vec![Vec3::zeros(); 5];
        let l = kmeans_pp(&pts, 5, 3, &mut ChaCha8Rng::seed_from_u64(0));
        let mut sorted = l.clone();
        sorted.sort();
        assert_eq!(sorted, vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn log_sum_exp_is_stable() {
        let v = [-1000.0, -1000.0];
        assert!((log_sum_exp(v.iter().copied()) - (-1000.0 + 2f64.ln())).abs() < 1e-12);
        assert_eq!(
            log_sum_exp([Real::NEG_INFINITY].iter().copied()),
            Real::NEG_INFINITY
        );
    }
}
