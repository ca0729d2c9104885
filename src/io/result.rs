//! The result documents: what `rigidity run` writes as `result.json` and what the service
//! serves at `/v1/jobs/{id}/result` and `/v1/jobs/{id}/frames/{index}`.
//!
//! The field names are a public contract (the service's API v1): add fields, never rename.

use serde::{Deserialize, Serialize};

use crate::geometry::{Real, RigidTransform};
use crate::solver::{FrameResult, PartEvent, PartStatus, RestartScore, SolverOutput};

/// The summary of a solver run: parts, weights β, and every frame's transforms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultDocument {
    /// The job that produced it (service only; `null` from the command line).
    pub job_id: Option<String>,
    /// Vertices of the reference mesh.
    pub vertex_count: usize,
    /// Parts K.
    pub clusters: usize,
    /// The spatial model of each part.
    pub parts: Vec<PartDocument>,
    /// β: one row of K weights per vertex, each row summing to 1.
    pub weights: Vec<Vec<Real>>,
    /// The most likely part of each vertex (argmax of its β row).
    pub labels: Vec<usize>,
    /// One entry per processed frame, in order.
    pub frames: Vec<FrameSummary>,
    /// What happened to the parts, in the order it happened: `reseeded` (its weight
    /// collapsed; re-seeded at `vertex`), `retired`, `merged` (`into` the part it had
    /// moved with), `split` (off part `from`, taking `vertices` of its observed
    /// vertices). `frame` is the sequence index being processed; the history passes at
    /// the end carry the last frame's. Absent from documents written before it existed.
    #[serde(default)]
    pub part_events: Vec<PartEvent>,
    /// The seed of the solve kept: `params.seed`, or with `restarts` the seed of the
    /// restart kept. Absent from documents written before it existed.
    #[serde(default)]
    pub seed: u64,
    /// With `restarts` above 1, every whole solve run, in order: its `seed`, `mean_rms`
    /// and `roughness` (fractions of the bounding-box diagonal) and `score` (their sum;
    /// the least was kept). Empty otherwise.
    #[serde(default)]
    pub restarts: Vec<RestartScore>,
}

/// One part's spatial model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartDocument {
    /// Mixing weight π_k.
    pub weight: Real,
    /// Centroid μ_k in reference coordinates.
    pub mean: [Real; 3],
    /// Covariance Σ_k, row-major.
    pub covariance: [[Real; 3]; 3],
    /// Motion noise σ_k at the end of the run.
    pub sigma: Real,
    /// `active`, or `retired` when its weight collapsed more often than it was re-seeded.
    pub status: PartStatus,
}

/// A rigid transform `x ↦ R x + t` in glTF conventions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransformDocument {
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation: [Real; 4],
    /// `[x, y, z]`.
    pub translation: [Real; 3],
}

/// One processed frame: the parts' transforms and the fit's statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameSummary {
    /// The frame's index in the uploaded sequence.
    pub index: usize,
    /// Its time in seconds.
    pub time: Real,
    /// One transform per part, reference pose → this frame.
    pub transforms: Vec<TransformDocument>,
    /// Motion noise σ (shared, or the mean over parts).
    pub sigma: Real,
    /// Estimated fraction of outliers among the frame's points.
    pub outlier_rate: Real,
    /// Root-mean-square distance from each inlier observation to its expected position.
    pub rms: Real,
    /// EM iterations run on the frame.
    pub iterations: usize,
    /// Parts in use (not retired) after the frame: K unless parts were retired, or
    /// merged with `"clusters": "auto"`. Absent from documents written before it existed.
    #[serde(default)]
    pub parts: usize,
    /// Final log-likelihood of the frame's observations.
    pub log_likelihood: Real,
}

/// One frame in full: the deformed reference mesh and the per-observation results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameDocument {
    /// The frame's index in the uploaded sequence.
    pub index: usize,
    /// Its time in seconds.
    pub time: Real,
    /// The reference vertices moved by the β-blended part transforms.
    pub vertices: Vec<[Real; 3]>,
    /// Per observation, in upload order: the probability that it is an outlier.
    pub outlier_probability: Vec<Real>,
    /// Per observation: its most likely vertex, or `null` when it is most likely an outlier.
    pub vertex_of_observation: Vec<Option<u32>>,
}

impl ResultDocument {
    /// The summary of `output`; `job_id` is the service's job, `None` from the command line.
    pub fn new(output: &SolverOutput, job_id: Option<String>) -> Self {
        Self {
            job_id,
            vertex_count: output.vertex_count,
            clusters: output.clusters,
            parts: output
                .parts
                .iter()
                .map(|p| PartDocument {
                    weight: p.weight,
                    mean: p.mean.into(),
                    covariance: std::array::from_fn(|r| {
                        std::array::from_fn(|c| p.covariance[(r, c)])
                    }),
                    sigma: p.sigma,
                    status: p.status,
                })
                .collect(),
            weights: (0..output.vertex_count)
                .map(|v| output.beta_row(v).to_vec())
                .collect(),
            labels: output.labels(),
            frames: output.frames.iter().map(FrameSummary::new).collect(),
            part_events: output.events.clone(),
            seed: output.seed,
            restarts: output.restarts.clone(),
        }
    }
}

impl FrameSummary {
    /// The summary of one solved frame.
    pub fn new(frame: &FrameResult) -> Self {
        Self {
            index: frame.index,
            time: frame.time,
            transforms: frame
                .transforms
                .iter()
                .map(|t| TransformDocument {
                    rotation: t.quaternion_xyzw(),
                    translation: t.translation.into(),
                })
                .collect(),
            sigma: frame.sigma,
            outlier_rate: frame.outlier_rate,
            rms: frame.rms,
            iterations: frame.iterations,
            parts: frame.parts,
            log_likelihood: frame.log_likelihood,
        }
    }
}

impl FrameDocument {
    /// The full document of one solved frame.
    pub fn new(frame: &FrameResult) -> Self {
        Self {
            index: frame.index,
            time: frame.time,
            vertices: frame.deformed.iter().map(|&p| p.into()).collect(),
            outlier_probability: frame.outlier_probability.clone(),
            vertex_of_observation: frame.vertex_of_observation.clone(),
        }
    }
}

impl From<&TransformDocument> for RigidTransform {
    fn from(t: &TransformDocument) -> Self {
        let [x, y, z, w] = t.rotation;
        Self {
            rotation: nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                w, x, y, z,
            )),
            translation: t.translation.into(),
        }
    }
}
