//! The state the EM carries: the problem (fixed inputs and derived constants), the
//! model Θ (π, μ, Σ, σ) and the frames of the sliding window (T^t, α^t).

use crate::geometry::{Aabb, Frame, Real, RigidTransform, Vec3};

use super::params::SolverParams;
use super::spatial::SpatialGaussian;

/// Fixed inputs and the constants derived from them.
#[derive(Debug)]
pub(crate) struct Problem<'a> {
    /// Reference vertices `X_v`.
    pub x: &'a [Vec3],
    /// All frames of the sequence.
    pub frames: &'a [Frame],
    pub params: &'a SolverParams,
    /// Number of parts K.
    pub k: usize,
    /// Diagonal of the reference bounding box: the unit of σ floors and resets.
    pub diag: Real,
    /// `2 log Vol`, Vol the volume of a box holding the reference and every observation.
    pub log_vol2: Real,
    /// `log |V|`.
    pub log_v: Real,
}

impl<'a> Problem<'a> {
    pub fn new(x: &'a [Vec3], frames: &'a [Frame], params: &'a SolverParams) -> Self {
        let reference = Aabb::from_points(x);
        let diag = reference.diagonal();
        let all = frames
            .iter()
            .fold(reference, |b, f| b.union(&Aabb::from_points(&f.points)));
        // NOTE: the outlier density only has to be finite and fixed; a margin keeps the
        // volume positive for flat meshes and holds points on the box boundary.
        let vol = all.expanded(0.05 * diag).volume();
        Self {
            x,
            frames,
            params,
            k: params.clusters,
            diag,
            log_vol2: 2.0 * vol.ln(),
            log_v: (x.len() as Real).ln(),
        }
    }

    /// σ floor, squared.
    pub fn sigma2_floor(&self) -> Real {
        (self.params.sigma_floor * self.diag).powi(2)
    }

    /// σ reset value σ0, squared.
    pub fn sigma2_reset(&self) -> Real {
        (self.params.sigma_reset * self.diag).powi(2)
    }

    /// Ridge added to every Σ_k.
    pub fn ridge2(&self) -> Real {
        (self.params.covariance_ridge * self.diag).powi(2)
    }
}

/// The model Θ shared by all frames: π, the spatial Gaussians and σ.
#[derive(Debug, Clone)]
pub(crate) struct Model {
    /// `log π_k` (−∞ for a retired part).
    pub log_pi: Vec<Real>,
    /// `N(·; μ_k, Σ_k)`.
    pub gauss: Vec<SpatialGaussian>,
    /// `σ_k²` (all equal when the variance is shared).
    pub sigma2: Vec<Real>,
    /// Parts taken out of the model after their weight collapsed too often.
    pub retired: Vec<bool>,
    /// How many times each part was re-seeded.
    pub reseeds: Vec<u32>,
}

/// A frame of the sliding window: its transforms `T_k^t` and outlier rate `α^t`.
#[derive(Debug, Clone)]
pub(crate) struct WindowFrame {
    /// Index of the frame in the sequence.
    pub index: usize,
    /// Position among the processed frames.
    pub ordinal: usize,
    pub transforms: Vec<RigidTransform>,
    pub alpha: Real,
}
