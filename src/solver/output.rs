//! What the solver returns: plain structs, no behaviour beyond small accessors.

use serde::{Deserialize, Serialize};

use crate::geometry::{Mat3, Real, RigidTransform, Vec3};

/// Why the EM of a frame stopped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StopReason {
    /// The relative change of the log-likelihood fell below the tolerance.
    Converged {
        /// The last relative change.
        change: Real,
    },
    /// `max_iterations` was reached first.
    MaxIterations,
}

/// Lifecycle of a part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PartStatus {
    /// In the model.
    Active,
    /// Its weight collapsed more often than it could be re-seeded; it owns no vertex.
    Retired,
}

/// The spatial model of one part at the end of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartModel {
    /// Mixing weight π_k.
    pub weight: Real,
    /// Centroid μ_k over reference coordinates.
    pub mean: Vec3,
    /// Covariance Σ_k (ridge included).
    pub covariance: Mat3,
    /// Motion noise σ_k at the end of the run.
    pub sigma: Real,
    /// Active or retired.
    pub status: PartStatus,
    /// Times the part was re-seeded after its weight collapsed.
    pub reseeds: u32,
}

/// Something that happened to a part during the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartEvent {
    /// Sequence index of the frame being processed.
    pub frame: usize,
    /// The part.
    pub part: usize,
    /// What happened (its fields flattened into the event's: `kind`, then the kind's own).
    #[serde(flatten)]
    pub kind: PartEventKind,
}

/// The kinds of [`PartEvent`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PartEventKind {
    /// Its weight collapsed; it was re-seeded at this reference vertex, where the fit
    /// was worst.
    Reseeded {
        /// The vertex it was re-seeded at.
        vertex: usize,
    },
    /// Its weight collapsed once too often; it was taken out of the model.
    Retired,
    /// It had moved with part `into` all along and was merged into it, freeing its slot.
    Merged {
        /// The part that took it over.
        into: usize,
    },
    /// It was split off part `from`, whose observations two rigid motions explain far
    /// better than one; it took `vertices` of `from`'s observed vertices.
    Split {
        /// The part split.
        from: usize,
        /// Observed vertices that went to the new part (points of the refined mesh, with
        /// `surface_spacing` > 0).
        vertices: usize,
    },
}

/// The result for one processed frame. σ, α, the rms and the per-observation results
/// are those of the frame's E-step when it left the window; with `"clusters": "auto"`,
/// of its E-step again under the final model and motions, once the
/// passes over the whole history are done.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameResult {
    /// Index of the frame in the input sequence.
    pub index: usize,
    /// The frame's time, as given.
    pub time: Real,
    /// `T_k^t` for every part k, reference pose → this frame.
    pub transforms: Vec<RigidTransform>,
    /// Motion noise σ (the shared σ, or the mass-weighted RMS of σ_k).
    pub sigma: Real,
    /// Outlier rate α^t.
    pub outlier_rate: Real,
    /// EM iterations run when the frame entered the window.
    pub iterations: usize,
    /// Parts in use (not retired) after that EM and the part moves.
    pub parts: usize,
    /// Why that EM stopped.
    pub stop_reason: StopReason,
    /// Log-likelihood of the window at the end of that EM.
    pub log_likelihood: Real,
    /// Log-likelihood after every iteration of that EM.
    pub log_likelihood_trace: Vec<Real>,
    /// The paper's RMS: distance between each observation and its expected model
    /// position `Σ γ(k,v)(R_k X_v + t_k) / Σ γ(k,v)`, weighted by `1 − γ(∅)`.
    pub rms: Real,
    /// `Y_v = Σ_k β_v(k)(R_k X_v + t_k)` with the final β: the deformed reference mesh.
    pub deformed: Vec<Vec3>,
    /// `γ_o(∅)` of every observation, in input order.
    pub outlier_probability: Vec<Real>,
    /// The most likely reference vertex of every observation (`None` if it had no
    /// candidate pair).
    pub vertex_of_observation: Vec<Option<u32>>,
}

/// Everything the solver learned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverOutput {
    /// Number of reference vertices |V|.
    pub vertex_count: usize,
    /// Number of parts K.
    pub clusters: usize,
    /// π, μ, Σ, σ of every part.
    pub parts: Vec<PartModel>,
    /// β, row-major `vertex_count × clusters`: `beta[v * clusters + k] = β_v(k)`.
    pub beta: Vec<Real>,
    /// One entry per processed frame, in sequence order.
    pub frames: Vec<FrameResult>,
    /// Re-seeded and retired parts, in the order it happened.
    pub events: Vec<PartEvent>,
    /// The seed of the solve this output is (one of the restarts' with `restarts` > 1).
    pub seed: u64,
    /// Every whole solve run with `restarts`, in order, and how well it fitted: the one
    /// with the least mean rms is this output. Empty with `restarts` = 1.
    pub restarts: Vec<RestartScore>,
}

/// One of the whole solves run with [`super::SolverParams::restarts`], and how it was
/// judged: by `score`, the least wins (of equal ones, the first).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RestartScore {
    /// Its seed.
    pub seed: u64,
    /// The mean over its frames of each frame's rms, as a fraction of the reference's
    /// bounding-box diagonal: how far the observations are from the model.
    pub mean_rms: Real,
    /// The mean over its vertices and inner frames of `‖Y_v(f+1) − 2 Y_v(f) + Y_v(f−1)‖`
    /// (the deformed mesh, consecutive processed frames), as a fraction of the diagonal:
    /// how far each vertex is from where keeping its velocity would have put it.
    pub roughness: Real,
    /// `mean_rms + roughness`.
    pub score: Real,
}

impl SolverOutput {
    /// β row of vertex `v` (sums to 1).
    pub fn beta_row(&self, v: usize) -> &[Real] {
        &self.beta[v * self.clusters..(v + 1) * self.clusters]
    }

    /// The mean over the frames of each frame's rms: how far the observations are from
    /// the model (0 without frames).
    pub fn mean_rms(&self) -> Real {
        let n = self.frames.len().max(1) as Real;
        self.frames.iter().map(|f| f.rms).sum::<Real>() / n
    }

    /// The mean over the vertices and the inner frames of the deformed mesh's second
    /// difference, `‖Y_v(f+1) − 2 Y_v(f) + Y_v(f−1)‖`: how far each vertex is from where
    /// keeping its velocity would have put it (0 with fewer than three frames).
    pub fn roughness(&self) -> Real {
        let (mut sum, mut count) = (0.0, 0usize);
        for f in self.frames.windows(3) {
            for ((a, b), c) in f[0].deformed.iter().zip(&f[1].deformed).zip(&f[2].deformed) {
                sum += (c - 2.0 * b + a).norm();
                count += 1;
            }
        }
        if count == 0 { 0.0 } else { sum / count as Real }
    }

    /// The most likely part of every vertex (`argmax_k β_v(k)`).
    pub fn labels(&self) -> Vec<usize> {
        (0..self.vertex_count)
            .map(|v| super::estep::argmax(self.beta_row(v)))
            .collect()
    }
}
