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
        /// Observed vertices that went to the new part.
        vertices: usize,
    },
}

/// The result for one processed frame. σ, α, the rms and the per-observation results
/// are those of the frame's E-step when it left the window; with `learn_parts` or
/// `history_refit`, of its E-step again under the final model and motions, once the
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
}

impl SolverOutput {
    /// β row of vertex `v` (sums to 1).
    pub fn beta_row(&self, v: usize) -> &[Real] {
        &self.beta[v * self.clusters..(v + 1) * self.clusters]
    }

    /// The most likely part of every vertex (`argmax_k β_v(k)`).
    pub fn labels(&self) -> Vec<usize> {
        (0..self.vertex_count)
            .map(|v| super::estep::argmax(self.beta_row(v)))
            .collect()
    }
}
