//! Judges a solver run against the ground truth of a synthetic sequence, with the
//! measures of `docs/algorithm.md`: adjusted Rand index of the segmentation, soft /
//! hard / surface tracking errors as fractions of the reference bounding-box diagonal,
//! and outlier precision and recall. Entry point: [`evaluate`].

use serde::Serialize;

use crate::geometry::{Mesh, Real, RigidTransform, Vec3};
use crate::metrics::{
    PrecisionRecall, SurfaceDistance, adjusted_rand_index, part_composition, part_purity,
    precision_recall, rms_distance,
};
use crate::solver::SolverOutput;
use crate::synth::{GroundTruth, SynthSequence};

/// A frame is a tracking failure when its soft error exceeds this fraction of the
/// diagonal.
pub const FAILURE_THRESHOLD: Real = 0.05;

/// Scores of one processed frame (errors as fractions of the diagonal).
#[derive(Debug, Clone, Serialize)]
pub struct FrameScore {
    /// Index of the frame in the sequence.
    pub index: usize,
    /// RMS of `Y_v` (β-blended) against the true vertex positions: what the skinned
    /// mesh shows.
    pub soft: Real,
    /// The same with every vertex moved by its most likely part only: the pose error,
    /// free of blending.
    pub hard: Real,
    /// RMS distance from `Y_v` to the true posed surface (blind to spin about a
    /// symmetry axis).
    pub surface: Real,
    /// The solver's own RMS (observations to expected model positions), as a fraction
    /// of the diagonal.
    pub rms: Real,
    /// Outliers flagged (`γ(∅) > 0.5`) against those injected in this frame.
    pub outliers: PrecisionRecall,
}

/// Scores of a whole run.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// ARI of `argmax β` against the true parts.
    pub ari: f64,
    /// For every learned part with vertices: the fraction of them inside its majority
    /// true part.
    pub purity: Vec<(usize, f64)>,
    /// For every learned part with vertices: its vertex count per true part, largest first.
    pub composition: Vec<(usize, Vec<(usize, usize)>)>,
    /// Per processed frame.
    pub frames: Vec<FrameScore>,
    /// Outlier precision and recall pooled over all frames.
    pub outliers: PrecisionRecall,
}

impl Evaluation {
    /// Largest soft error over the frames.
    pub fn max_soft(&self) -> Real {
        self.frames.iter().map(|f| f.soft).fold(0.0, Real::max)
    }

    /// Largest hard error over the frames.
    pub fn max_hard(&self) -> Real {
        self.frames.iter().map(|f| f.hard).fold(0.0, Real::max)
    }

    /// Largest surface error over the frames.
    pub fn max_surface(&self) -> Real {
        self.frames.iter().map(|f| f.surface).fold(0.0, Real::max)
    }

    /// The first frame whose soft error exceeds [`FAILURE_THRESHOLD`].
    pub fn first_failure(&self) -> Option<usize> {
        self.frames
            .iter()
            .find(|f| f.soft > FAILURE_THRESHOLD)
            .map(|f| f.index)
    }

    /// A fixed-width table, one line per frame, for reports.
    pub fn table(&self) -> String {
        let mut s = String::from("frame    soft%    hard%  surface%    rms%  outlierP  outlierR\n");
        for f in &self.frames {
            s += &format!(
                "{:>5} {:>8.3} {:>8.3} {:>9.3} {:>7.3} {:>9.3} {:>9.3}\n",
                f.index,
                100.0 * f.soft,
                100.0 * f.hard,
                100.0 * f.surface,
                100.0 * f.rms,
                f.outliers.precision,
                f.outliers.recall
            );
        }
        s += &format!(
            "ARI {:.4}  max soft {:.3}%  max hard {:.3}%  max surface {:.3}%  outliers P {:.3} R {:.3}\n",
            self.ari,
            100.0 * self.max_soft(),
            100.0 * self.max_hard(),
            100.0 * self.max_surface(),
            self.outliers.precision,
            self.outliers.recall
        );
        s
    }
}

/// One solved frame, as the scoring needs it: borrowed from a [`SolverOutput`] or read
/// back from the files `rigidity run` writes.
#[derive(Debug, Clone, Copy)]
pub struct SolvedFrame<'a> {
    /// Index of the frame in the sequence.
    pub index: usize,
    /// One transform per part.
    pub transforms: &'a [RigidTransform],
    /// The β-blended reference vertices.
    pub deformed: &'a [Vec3],
    /// Per observation: the probability that it is an outlier.
    pub outlier_probability: &'a [Real],
    /// The solver's own RMS.
    pub rms: Real,
}

/// Scores `output` against the truth of `sequence`.
///
/// # Panics
/// If `output` was not computed from `sequence` (vertex or frame counts differ).
pub fn evaluate(sequence: &SynthSequence, output: &SolverOutput) -> Evaluation {
    assert_eq!(
        output.vertex_count,
        sequence.mesh.vertices.len(),
        "output of another mesh"
    );
    let frames = output.frames.iter().map(|f| SolvedFrame {
        index: f.index,
        transforms: &f.transforms,
        deformed: &f.deformed,
        outlier_probability: &f.outlier_probability,
        rms: f.rms,
    });
    evaluate_frames(&sequence.mesh, &sequence.truth, &output.labels(), frames)
}

/// Scores solved frames and a segmentation (`labels`: the most likely part of each
/// reference vertex) against `truth`; `reference` is the reference mesh.
///
/// # Panics
/// If a frame index is not in the truth, or the vertex counts differ.
pub fn evaluate_frames<'a>(
    reference: &Mesh,
    truth: &GroundTruth,
    labels: &[usize],
    frames: impl IntoIterator<Item = SolvedFrame<'a>>,
) -> Evaluation {
    let mesh = reference;
    assert_eq!(labels.len(), mesh.vertices.len(), "labels of another mesh");
    let diag = mesh.bbox().diagonal();
    let mut all_pred = Vec::new();
    let mut all_true = Vec::new();
    let frames = frames
        .into_iter()
        .map(|f| {
            let true_pos = &truth.positions[f.index];
            let hard: Vec<_> = mesh
                .vertices
                .iter()
                .zip(labels)
                .map(|(x, l)| f.transforms[*l].apply(x))
                .collect();
            let surface = SurfaceDistance::new(true_pos, &mesh.triangles);
            let predicted: Vec<bool> = f.outlier_probability.iter().map(|p| *p > 0.5).collect();
            let injected = &truth.outliers[f.index];
            all_pred.extend_from_slice(&predicted);
            all_true.extend_from_slice(injected);
            FrameScore {
                index: f.index,
                soft: rms_distance(f.deformed, true_pos) / diag,
                hard: rms_distance(&hard, true_pos) / diag,
                surface: surface.rms(f.deformed) / diag,
                rms: f.rms / diag,
                outliers: precision_recall(&predicted, injected),
            }
        })
        .collect();
    Evaluation {
        ari: adjusted_rand_index(labels, &truth.labels),
        purity: part_purity(labels, &truth.labels),
        composition: part_composition(labels, &truth.labels),
        frames,
        outliers: precision_recall(&all_pred, &all_true),
    }
}
