//! # The rigidity solver: segmentation and tracking by EM
//!
//! Franco & Boyer, *Learning Temporally Consistent Rigidities* (CVPR 2011), as restated
//! in `docs/algorithm.md`. Pure: no I/O, no async, deterministic for a seed whatever the
//! number of rayon threads. Entry point: [`solve`]; parameters: [`SolverParams`];
//! results: [`SolverOutput`]; progress and cancellation: [`Observer`].
//!
//! ## The model (paper §3)
//!
//! A reference mesh with vertices `X_v`, `v ∈ V`, and frames `t` of unordered points
//! `O_o^t`. `K` rigid parts, each with
//! - a mixing weight `π_k` and a spatial Gaussian `N(·; μ_k, Σ_k)` over *reference*
//!   coordinates (eqs. 4–5): where on the mesh the part lies;
//! - a rigid transform `T_k^t = (R_k^t, t_k^t)` per frame, reference → frame, and an
//!   isotropic motion noise `σ_k` (eq. 2), by default one σ shared by all parts (§6).
//!
//! Every frame also has an outlier rate `α^t`; outliers are uniform in a box of volume
//! `Vol` (eq. 3). The latent variables are, per vertex, its part (posterior
//! `β_v(k)`, eq. 12) and, per observation, a pair `(k, v)` — "this point is vertex v
//! moved by part k" — or the outlier class `∅` (posterior `γ_o^t(k, v)`,
//! `γ_o^t(∅)`, eqs. 13–14). Each observation carries its own copy of the part choice
//! (the "tractable model" of §3.3), which is what makes the E-step factorise.
//!
//! ## One EM iteration over the window
//!
//! - **E-step** (`estep.rs`, eqs. 12–14, in log space):
//!   `a_v(k) = log π_k + log N(X_v; μ_k, Σ_k)`, `β_v(k) = softmax_k a_v(k)`;
//!   `s_o(k, v) = a_v(k) + log((1 − α)/|V|) + log N(O_o; R_k X_v + t_k, σ_k² I)`,
//!   `s_o(∅) = log α − 2 log Vol`, `γ_o = softmax(s_o)`. Sparse (§5.1): each
//!   observation keeps its best `neighbors` pairs, found by a k-d tree query over the
//!   moved positions `R_k X_v + t_k` of the pairs whose `β_v(k)` is not negligible,
//!   fetching `fetch` candidates and rescoring them with the full `s`.
//! - **M-step** (`mstep.rs`, eqs. 16–27): `N_k = Σ_v β_v(k) + Σ γ(k, ·)`,
//!   `π_k = N_k / Σ_j N_j`; `μ_k, Σ_k` the weighted moments of `X_v` under those
//!   weights, plus a ridge; `α^t` the mean outlier posterior; `T_k^t` by weighted
//!   Procrustes ([`procrustes`], eqs. 22–26, reflection-safe); `σ² = Σ γ ‖O − R X − t‖²
//!   / (3 Σ γ)` (eq. 27 with the factor 3), floored.
//! - **Log-likelihood** `L = Σ_v logsumexp_k a_v(k) + Σ_{t,o} logsumexp s_o(·)`, recorded
//!   every iteration; EM stops when its relative change falls below `tolerance`.
//!
//! ## Sequences (paper §5.2, `sequence.rs`)
//!
//! Every `frame_step`-th frame enters a window of `window` frames, starting from the
//! previous frame's transforms (identity for the first); EM runs over the window; the
//! oldest frame leaves final. π, μ, Σ, σ carry over. The start is k-means++ on the
//! reference vertices ([`spatial`]).
//!
//! ## Where this departs from the paper (see `docs/algorithm.md`)
//!
//! - The mixture's points are the surface's, not only the vertices (`surface.rs`,
//!   [`SolverParams::surface_spacing`]): the reference triangles are bisected until no
//!   edge is longer than the spacing, the solve runs on the refined mesh, and the output is
//!   cut back to the original vertices. 0 keeps the paper's model.
//! - σ is raised to at least σ0 (`sigma_reset` × diagonal) whenever a frame enters.
//! - A part whose share of a frame's observation mass falls below `starving_ratio` ×
//!   its share of β takes the rigid motion observed on its own β region (weights
//!   `β_v(k) Σ_j γ_o(j, v)`) instead of its starved fit — but only when that region fit
//!   explains the region's pairs within 4 σ² (unguarded, it snapped the dancer's raised
//!   arms back onto the torso through pairs taken at rest-pose shoulder vertices).
//! - β also carries per-vertex motion evidence: each frame leaving the window scores, from
//!   its final γ, how close every part's transform carries each observed vertex to its
//!   observation, and the sum enters `a_v(k)` ([`SolverParams::motion_evidence`]). A
//!   re-seeded part copies its owner's evidence and, in the frames already final, its
//!   owner's transforms. The spatial Gaussians alone cannot express a rigid part: fitted
//!   to the vertex layout, they split large parts and merge small neighbours.
//! - A part whose mass `N_k` collapses is re-seeded where the fit is worst, and
//!   retired (reported in [`SolverOutput::events`]) after
//!   [`MAX_RESEEDS`] re-seeds.
//! - Split and merge moves after each frame's EM (`moves.rs`, [`SolverParams::split_ratio`]):
//!   a part that one rigid motion no longer explains (an upper arm and forearm learned as
//!   one part while the elbow was straight) is split — by a two-motion fit of its pairs,
//!   or, when the frame calls the region's observations outliers, by registering the
//!   region's unobserved vertices onto them — into a free slot, freed by merging the two
//!   parts whose motions stayed closest over the whole sequence so far.
//! - π is normalised by `Σ_j N_j`; Procrustes is reflection-safe; σ² divides by `3 Σ γ`;
//!   Σ_k has a ridge; α stays in `[1e-6, 1 − 1e-6]`.
//! - The outlier class uses one volume for the reference space and, per frame, the box
//!   of that frame's points for the observation space.
//! - Deterministic annealing of σ on frame entry (`sigma_annealing`): σ may not fall
//!   below σ0 · 0.7^(i+1) at iteration i of a frame's EM, so transforms settle at a
//!   coarse scale before correspondences sharpen (it keeps short tube-like parts from
//!   locking into a spin).
//!
//! ## Speed
//!
//! The k-d tree holds f32 copies of the moved pairs and is searched within 8σ; every
//! kept pair is rescored in f64. A per-frame search cache (`estep.rs`) keeps 1.5 × `fetch`
//! pairs per observation with the transforms they were found under; while every pair
//! has moved less than the gap to the unseen ones, the cached list equals a fresh
//! query's (up to the f32 rounding of near ties) and the tree is not searched (about
//! 80 % of the queries on the cylinder).
//!
//! ## Determinism
//!
//! Every parallel loop writes to its own output slot or reduces fixed-size chunks in
//! chunk order; k-d tree ties are broken by pair index; randomness comes from one
//! ChaCha stream seeded by `seed`. The same inputs give bitwise identical outputs on 1
//! or N threads.

mod estep;
mod history;
mod moves;
mod mstep;
mod output;
mod params;
pub mod procrustes;
mod sequence;
pub mod spatial;
mod state;
mod surface;

use thiserror::Error;

pub use output::{
    FrameResult, PartEvent, PartEventKind, PartModel, PartStatus, RestartScore, SolverOutput,
    StopReason,
};
pub use params::{
    AUTO_CLUSTERS, AUTO_INITIAL_PARTS, CandidateSearch, Clusters, MAX_FETCH, MAX_NEIGHBORS,
    MAX_RESTARTS, SolverParams,
};
pub use sequence::MAX_RESEEDS;

use crate::geometry::{Frame, Mesh, Real};

/// Why the solver refused its input or stopped.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolverError {
    /// A parameter is out of range.
    #[error("invalid parameter `{field}`: {message}")]
    InvalidParameter {
        /// The field's name, as in [`SolverParams`].
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// The reference mesh is unusable.
    #[error("invalid mesh: {0}")]
    InvalidMesh(String),
    /// A frame is unusable.
    #[error("invalid frame {frame}: {message}")]
    InvalidFrame {
        /// Index of the frame in the sequence.
        frame: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The sequence holds no frame.
    #[error("the sequence has no frames")]
    NoFrames,
    /// The observer asked to stop.
    #[error("cancelled at frame {frame}, iteration {iteration}")]
    Cancelled {
        /// Sequence index of the frame being processed.
        frame: usize,
        /// Iteration of its EM.
        iteration: usize,
    },
}

/// Progress reported after every E-step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Sequence index of the frame that entered the window.
    pub frame_index: usize,
    /// Processed frames whose EM has finished (counted on over the restarts).
    pub frames_done: usize,
    /// Frames that will be processed in all (`ceil(frames / frame_step)`, times
    /// `restarts`).
    pub frames_total: usize,
    /// Iteration of the current frame's EM, from 1.
    pub iteration: usize,
    /// Log-likelihood of the window at this iteration.
    pub log_likelihood: Real,
}

/// What an observer wants after a progress report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Go on.
    Continue,
    /// Stop now: [`solve`] returns [`SolverError::Cancelled`].
    Cancel,
}

/// Receives progress and may cancel. Called on the solver's thread, once per
/// iteration: keep it cheap.
pub trait Observer {
    /// Called after every E-step.
    fn on_iteration(&mut self, progress: &Progress) -> Control;
}

/// An observer that ignores progress and never cancels.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {
    fn on_iteration(&mut self, _: &Progress) -> Control {
        Control::Continue
    }
}

/// An observer from a closure.
#[derive(Debug, Clone, Copy)]
pub struct FnObserver<F>(pub F);

impl<F: FnMut(&Progress) -> Control> Observer for FnObserver<F> {
    fn on_iteration(&mut self, progress: &Progress) -> Control {
        (self.0)(progress)
    }
}

/// Segments `mesh` into rigid parts and tracks them through `frames`.
///
/// With `params.restarts` above 1 the whole solve runs once per restart, each from its own
/// seed, and the output is the one with the least [`RestartScore::score`] (its `restarts`
/// lists them all). Runs on the current rayon thread pool (install a pool of the size you
/// want); the output is the same whatever its size.
///
/// # Errors
/// [`SolverError::InvalidParameter`], [`SolverError::InvalidMesh`],
/// [`SolverError::InvalidFrame`] or [`SolverError::NoFrames`] for bad input, each
/// naming what is wrong and where; [`SolverError::Cancelled`] if the observer cancels.
pub fn solve(
    mesh: &Mesh,
    frames: &[Frame],
    params: &SolverParams,
    observer: &mut dyn Observer,
) -> Result<SolverOutput, SolverError> {
    validate_input(mesh, frames)?;
    params.validate(mesh.vertices.len())?;
    let stages = state::Stages::of(params, mesh.vertices.len());
    solve_stages(mesh, frames, params, stages, observer)
}

/// [`solve`] with its `stages` given (the tests switch stages one at a time).
pub(crate) fn solve_stages(
    mesh: &Mesh,
    frames: &[Frame],
    params: &SolverParams,
    stages: state::Stages,
    observer: &mut dyn Observer,
) -> Result<SolverOutput, SolverError> {
    let spacing = params.surface_spacing * mesh.bbox().diagonal();
    let refined = surface::refine(&mesh.vertices, &mesh.triangles, spacing);
    let (x, triangles) = match &refined {
        Some(r) => (&r.vertices[..], &r.triangles[..]),
        None => (&mesh.vertices[..], &mesh.triangles[..]),
    };
    let problem = state::Problem::new(x, triangles, frames, params, stages);
    let mut output = solve_problem(&problem, params, observer)?;
    if let Some(r) = &refined {
        restrict(&mut output, r, mesh.vertices.len());
    }
    Ok(output)
}

/// The solve of `problem`, restarted `params.restarts` times.
fn solve_problem(
    problem: &state::Problem,
    params: &SolverParams,
    observer: &mut dyn Observer,
) -> Result<SolverOutput, SolverError> {
    if params.restarts <= 1 {
        return sequence::run(problem, params.seed, observer);
    }
    let mut best: Option<(Real, SolverOutput)> = None;
    let mut scores = Vec::with_capacity(params.restarts);
    for restart in 0..params.restarts {
        let mut shifted = Restarted {
            inner: &mut *observer,
            restart,
            restarts: params.restarts,
        };
        let seed = restart_seed(params.seed, restart);
        let output = sequence::run(problem, seed, &mut shifted)?;
        let mean_rms = output.mean_rms() / problem.diag;
        let roughness = output.roughness() / problem.diag;
        let score = mean_rms + roughness;
        scores.push(RestartScore {
            seed,
            mean_rms,
            roughness,
            score,
        });
        if best.as_ref().is_none_or(|(b, _)| score < *b) {
            best = Some((score, output));
        }
    }
    let mut best = best.expect("at least one restart").1;
    best.restarts = scores;
    Ok(best)
}

/// An output over the refined mesh `r` as the output over its first `n` points, the
/// original vertices: β and the deformed mesh cut to them, matches to a new point
/// reported at its parent vertex.
fn restrict(output: &mut SolverOutput, r: &surface::Refined, n: usize) {
    output.vertex_count = n;
    output.beta.truncate(n * output.clusters);
    for f in &mut output.frames {
        f.deformed.truncate(n);
        for v in f.vertex_of_observation.iter_mut().flatten() {
            *v = r.parent[*v as usize];
        }
    }
    for e in &mut output.events {
        if let PartEventKind::Reseeded { vertex } = &mut e.kind {
            *vertex = r.parent[*vertex] as usize;
        }
    }
}

/// The seed of restart `r` (restart 0 runs from `seed` itself).
fn restart_seed(seed: u64, r: usize) -> u64 {
    seed.wrapping_add((r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// An observer seen through restart `restart` of `restarts`: frames count on across the
/// restarts, so that progress runs once from 0 to all of them.
struct Restarted<'a> {
    inner: &'a mut dyn Observer,
    restart: usize,
    restarts: usize,
}

impl Observer for Restarted<'_> {
    fn on_iteration(&mut self, progress: &Progress) -> Control {
        self.inner.on_iteration(&Progress {
            frames_done: self.restart * progress.frames_total + progress.frames_done,
            frames_total: self.restarts * progress.frames_total,
            ..*progress
        })
    }
}

fn validate_input(mesh: &Mesh, frames: &[Frame]) -> Result<(), SolverError> {
    if mesh.vertices.is_empty() {
        return Err(SolverError::InvalidMesh("it has no vertices".into()));
    }
    if mesh.vertices.len() > u32::MAX as usize {
        return Err(SolverError::InvalidMesh("more than 2^32 vertices".into()));
    }
    if let Some(v) = mesh
        .vertices
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(SolverError::InvalidMesh(format!(
            "vertex {v} has a non-finite coordinate"
        )));
    }
    let n = mesh.vertices.len() as u32;
    if let Some(t) = mesh
        .triangles
        .iter()
        .position(|t| t.iter().any(|i| *i >= n))
    {
        return Err(SolverError::InvalidMesh(format!(
            "triangle {t} refers to a vertex beyond the {n} vertices"
        )));
    }
    if !(mesh.bbox().diagonal() > 0.0) {
        return Err(SolverError::InvalidMesh(
            "all vertices coincide (zero bounding box)".into(),
        ));
    }
    if frames.is_empty() {
        return Err(SolverError::NoFrames);
    }
    for (i, f) in frames.iter().enumerate() {
        if f.points.is_empty() {
            return Err(SolverError::InvalidFrame {
                frame: i,
                message: "it has no points".into(),
            });
        }
        if let Some(p) = f
            .points
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(SolverError::InvalidFrame {
                frame: i,
                message: format!("point {p} has a non-finite coordinate"),
            });
        }
        if !f.time.is_finite() {
            return Err(SolverError::InvalidFrame {
                frame: i,
                message: "its time is not finite".into(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
