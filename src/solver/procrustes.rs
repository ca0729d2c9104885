//! Weighted orthogonal Procrustes (paper eqs. 22–26), made reflection-safe.
//!
//! The M-step needs, for every part and frame, the rigid transform minimising
//! `Σ w ‖O − (R X + t)‖²` over weighted pairs `(X, O)`. [`Moments`] gathers the
//! sufficient statistics in one pass (shifted by a fixed origin for numerical
//! stability); [`Moments::solve`] turns them into `(R, t)` with
//! `R = V · diag(1, 1, sign det(V Uᵀ)) · Uᵀ` for `H = U D Vᵀ`, which the paper's
//! `R = V Uᵀ` (eq. 25) gets wrong when the SVD returns a reflection.

use nalgebra::{Matrix3, SVD};

use crate::geometry::{Mat3, Real, RigidTransform, Vec3};

/// Sufficient statistics of weighted point pairs for Procrustes and residuals.
///
/// Coordinates are accumulated relative to two fixed shift points (`sx` for the
/// source, `so` for the target) chosen near the data, so that the one-pass formulas
/// lose no precision to cancellation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moments {
    /// Shift applied to source points `X`.
    pub sx: Vec3,
    /// Shift applied to target points `O`.
    pub so: Vec3,
    /// `Σ w`.
    pub w: Real,
    /// `Σ w x` (shifted).
    pub x: Vec3,
    /// `Σ w o` (shifted).
    pub o: Vec3,
    /// `Σ w x oᵀ` (shifted).
    pub xo: Mat3,
    /// `Σ w ‖x‖²` (shifted).
    pub xx: Real,
    /// `Σ w ‖o‖²` (shifted).
    pub oo: Real,
}

impl Moments {
    /// Empty statistics with the given shifts.
    pub fn new(sx: Vec3, so: Vec3) -> Self {
        Self {
            sx,
            so,
            w: 0.0,
            x: Vec3::zeros(),
            o: Vec3::zeros(),
            xo: Mat3::zeros(),
            xx: 0.0,
            oo: 0.0,
        }
    }

    /// Adds the pair `(x → o)` with weight `w`.
    #[inline]
    pub fn add(&mut self, w: Real, x: &Vec3, o: &Vec3) {
        let dx = x - self.sx;
        let dob = o - self.so;
        self.w += w;
        self.x += w * dx;
        self.o += w * dob;
        self.xo += (w * dx) * dob.transpose();
        self.xx += w * dx.norm_squared();
        self.oo += w * dob.norm_squared();
    }

    /// Adds statistics gathered with the same shifts.
    pub fn merge(&mut self, other: &Moments) {
        debug_assert_eq!(self.sx, other.sx);
        debug_assert_eq!(self.so, other.so);
        self.w += other.w;
        self.x += other.x;
        self.o += other.o;
        self.xo += other.xo;
        self.xx += other.xx;
        self.oo += other.oo;
    }

    /// Weighted centroids `(x̄, ō)` in absolute coordinates, `None` without weight.
    pub fn centroids(&self) -> Option<(Vec3, Vec3)> {
        (self.w > 0.0).then(|| (self.x / self.w + self.sx, self.o / self.w + self.so))
    }

    /// Centered cross-covariance `H = Σ w (X − x̄)(O − ō)ᵀ`.
    pub fn cross_covariance(&self) -> Mat3 {
        if self.w <= 0.0 {
            return Mat3::zeros();
        }
        self.xo - (self.x / self.w) * self.o.transpose()
    }

    /// The rigid transform minimising the weighted squared residual, or `None` when the
    /// total weight is not above `min_weight`.
    pub fn solve(&self, min_weight: Real) -> Option<RigidTransform> {
        if !(self.w > min_weight) {
            return None;
        }
        let (xbar, obar) = self.centroids()?;
        let r = rotation_from_cross_covariance(&self.cross_covariance());
        Some(RigidTransform::from_matrix(&r, obar - r * xbar))
    }

    /// `Σ w ‖O − (R X + t)‖²` for any transform, from the statistics alone
    /// (clamped at 0 against rounding).
    pub fn residual(&self, transform: &RigidTransform) -> Real {
        if self.w <= 0.0 {
            return 0.0;
        }
        let r = transform.matrix();
        // With x' = X − sx, o' = O − so:  O − R X − t = o' − R x' − c,  c = R sx + t − so.
        let c = r * self.sx + transform.translation - self.so;
        let cross = (r * self.xo).trace(); // Σ w o'ᵀ R x'
        let value = self.oo + self.xx - 2.0 * cross - 2.0 * c.dot(&self.o)
            + 2.0 * c.dot(&(r * self.x))
            + self.w * c.norm_squared();
        value.max(0.0)
    }
}

/// The proper rotation `R` maximising `tr(R H)` for `H = Σ w x̂ ôᵀ`
/// (Kabsch/Umeyama with the reflection fix).
pub fn rotation_from_cross_covariance(h: &Mat3) -> Mat3 {
    let svd = SVD::new(*h, true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Mat3::identity();
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    // NOTE: nalgebra sorts singular values in decreasing order, so the sign fix goes on
    // the smallest one (the last column), which costs least in tr(R H).
    let fix = Matrix3::from_diagonal(&Vec3::new(1.0, 1.0, if d < 0.0 { -1.0 } else { 1.0 }));
    let r = v * fix * u.transpose();
    if r.iter().all(|x| x.is_finite()) {
        r
    } else {
        Mat3::identity()
    }
}

/// Weighted Procrustes on explicit pairs: the transform minimising
/// `Σ w_i ‖o_i − (R x_i + t)‖²`, or `None` without positive total weight.
pub fn weighted_procrustes(x: &[Vec3], o: &[Vec3], w: &[Real]) -> Option<RigidTransform> {
    assert!(
        x.len() == o.len() && x.len() == w.len(),
        "pair lists differ in length"
    );
    let first = x.first().zip(o.first())?;
    let mut m = Moments::new(*first.0, *first.1);
    for ((x, o), w) in x.iter().zip(o).zip(w) {
        m.add(*w, x, o);
    }
    m.solve(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_transform(rng: &mut ChaCha8Rng) -> RigidTransform {
        let axis = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let angle = rng.random_range(-3.1..3.1);
        RigidTransform {
            rotation: UnitQuaternion::from_scaled_axis(axis.normalize() * angle),
            translation: Vec3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
            ),
        }
    }

    fn assert_close(a: &RigidTransform, b: &RigidTransform, tol: Real) {
        let dr = (a.matrix() - b.matrix()).abs().max();
        let dt = (a.translation - b.translation).abs().max();
        assert!(
            dr < tol && dt < tol,
            "rotation diff {dr:e}, translation diff {dt:e}"
        );
    }

    #[test]
    fn recovers_random_rigid_transforms_to_1e9() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let truth = random_transform(&mut rng);
            let n = rng.random_range(3..40);
            let x: Vec<Vec3> = (0..n)
                .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) * 2.0)
                .collect();
            let w: Vec<Real> = (0..n).map(|_| rng.random_range(0.1..1.0)).collect();
            let o: Vec<Vec3> = x.iter().map(|p| truth.apply(p)).collect();
            let est = weighted_procrustes(&x, &o, &w).unwrap();
            assert_close(&est, &truth, 1e-9);
        }
    }

    #[test]
    fn planar_points_where_naive_svd_reflects() {
        // Coplanar source points: H has a zero singular value and the naive R = V Uᵀ
        // may be a reflection (det −1). The fixed R must be the true rotation.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut reflections_seen = 0;
        for _ in 0..200 {
            let truth = random_transform(&mut rng);
            let x: Vec<Vec3> = (0..12)
                .map(|_| {
                    Vec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        0.0,
                    )
                })
                .collect();
            let o: Vec<Vec3> = x.iter().map(|p| truth.apply(p)).collect();
            let w = vec![1.0; x.len()];
            let mut m = Moments::new(Vec3::zeros(), Vec3::zeros());
            for (a, b) in x.iter().zip(&o) {
                m.add(1.0, a, b);
            }
            let svd = SVD::new(m.cross_covariance(), true, true);
            let naive = svd.v_t.unwrap().transpose() * svd.u.unwrap().transpose();
            if naive.determinant() < 0.0 {
                reflections_seen += 1;
            }
            let est = weighted_procrustes(&x, &o, &w).unwrap();
            assert!((est.matrix().determinant() - 1.0).abs() < 1e-9);
            assert_close(&est, &truth, 1e-9);
        }
        assert!(
            reflections_seen > 0,
            "the test never exercised the reflection case"
        );
    }

    #[test]
    fn mirrored_targets_give_a_proper_rotation() {
        // Targets that are a true reflection of the sources: the best *rotation* still
        // has det +1 (a naive SVD would return the reflection).
        let x = [
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(1.0, 1.0, 1.0),
        ];
        let o: Vec<Vec3> = x.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        let est = weighted_procrustes(&x, &o, &[1.0; 4]).unwrap();
        assert!((est.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn residual_from_moments_matches_direct_sum() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let t = random_transform(&mut rng);
        let x: Vec<Vec3> = (0..50)
            .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()))
            .collect();
        let o: Vec<Vec3> = x
            .iter()
            .map(|p| t.apply(p) + Vec3::new(rng.random(), rng.random(), rng.random()) * 0.1)
            .collect();
        let mut m = Moments::new(Vec3::new(0.3, 0.2, 0.1), Vec3::new(-1.0, 2.0, 0.5));
        let mut direct = 0.0;
        let other = random_transform(&mut rng);
        for (i, (a, b)) in x.iter().zip(&o).enumerate() {
            let w = 0.5 + (i % 3) as Real;
            m.add(w, a, b);
            direct += w * (b - other.apply(a)).norm_squared();
        }
        assert!((m.residual(&other) - direct).abs() < 1e-9 * direct.max(1.0));
    }

    #[test]
    fn no_weight_gives_no_transform() {
        let m = Moments::new(Vec3::zeros(), Vec3::zeros());
        assert!(m.solve(0.0).is_none());
    }
}
