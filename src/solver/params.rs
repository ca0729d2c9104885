//! Solver parameters, their defaults and their validation.
//!
//! Defaults come from the paper (§5–§6) where it gives one, and otherwise from the
//! measurements in `docs/algorithm.md` ("Measured on a prototype").

use serde::{Deserialize, Serialize};

use super::SolverError;
use crate::geometry::Real;

/// How the sparse γ-tables are filled (paper §5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CandidateSearch {
    /// k-nearest-neighbour queries in a k-d tree of moved vertices `R_k X_v + t_k`,
    /// rebuilt once per iteration and frame (the paper's method).
    #[default]
    KdTree,
    /// Every (part, vertex) pair for every observation: exact, `O(K·|V|)` per
    /// observation. For tests and small problems only.
    Dense,
}

/// Every knob of the EM. Construct with [`SolverParams::default`] and override fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverParams {
    /// Number of rigid parts `K`: an over-estimate of the true number (paper §6).
    /// Default 10, the paper's dancer setting.
    pub clusters: usize,
    /// Sliding window size `W` in processed frames (paper §5.2). Default 2: W = 1–3
    /// changed results by ±0.5 % of the diagonal on the prototype, W = 1 is 2–3× cheaper,
    /// and the paper's real sequences use 2.
    pub window: usize,
    /// Process every `frame_step`-th frame (paper §6.2 keeps observations 5 frames apart
    /// on real data). Default 1: every frame.
    pub frame_step: usize,
    /// Pairs `(k, v)` kept per observation in its γ-table (paper §5.1: 5–10). Default 10:
    /// 5 loses track on the cylinder observed at its vertices.
    pub neighbors: usize,
    /// Pairs fetched from the k-d tree per observation before rescoring with the full
    /// score and keeping the best `neighbors`. Default 20: fetching twice as many as are
    /// kept repairs short lists crowded by near-identical moved positions.
    pub fetch: usize,
    /// EM iterations per frame entering the window, at most. Default 50.
    pub max_iterations: usize,
    /// Convergence threshold on the relative change of the log-likelihood between two
    /// iterations. Default 1e-4: re-selected candidates make the likelihood jitter, so
    /// 1e-5 is rarely met.
    pub tolerance: Real,
    /// Seed of every random choice (k-means++ start, part re-seeding).
    pub seed: u64,
    /// Whole solves run, each from its own seed (the first from `seed`), of which the one
    /// with the least score is kept: the mean over the frames of the rms plus the
    /// roughness of the deformed mesh (the mean distance of a vertex from where keeping
    /// its velocity would have put it), both as fractions of the diagonal
    /// ([`super::RestartScore`]). A start that goes wrong (k-means++ puts two limbs in one
    /// part, say) leads the online stage somewhere the history refit cannot undo; the
    /// data fit alone does not tell it from a good one (its parts slide along the observed
    /// surface), its jerky motion does. Default 1. Measured on Fox *Run* through `synth
    /// gltf` files with `"clusters": "auto"`: of 13 single solves (seeds 1-9 and the
    /// restarts of seed 2), 4 broke the bounds (worst frame 5.0-9.9 %); the score
    /// puts all 4 behind all 9 others (scores 1.37-2.68 % against 0.80-1.31 %), where the
    /// rms alone put one of them (0.54 %) ahead of two that kept the bounds (0.58 %,
    /// 0.59 %). With 4 restarts, seeds 1-3 give 1.01 / 1.32 / 0.89 % (one solve: 1.61 /
    /// 8.00 / 0.89 %), each at 4 times the time.
    pub restarts: usize,
    /// The observation model: the longest edge of the mesh the mixture is made of, as a
    /// fraction of the bounding-box diagonal. A longer triangle of the reference is cut
    /// in two at its longest edge's middle until no edge is longer, and the new points
    /// join the mixture, each a fixed mix of its triangle's vertices that moves with them
    /// (`surface.rs`), so that a point a sensor samples anywhere on the surface finds the
    /// mixture within about the noise.
    /// 0 keeps the paper's model: every observation a noisy copy of a vertex, which is
    /// what points taken at the vertices want. Default 0.025: on the accuracy suite's
    /// surface capture the real models fail in 25 % of the solves instead of 67 %
    /// (`docs/algorithm.md` §2.2a).
    pub surface_spacing: Real,
    /// One motion noise σ shared by all parts (paper §6: "best and more stable").
    /// `false` gives every part its own σ_k. Default `true`.
    pub shared_variance: bool,
    /// Outlier rate α a frame starts from when it enters the window, in (0, 1).
    /// Default 0.1.
    pub outlier_rate: Real,
    /// σ is raised to at least this fraction of the bounding-box diagonal whenever a
    /// frame enters the window. Default 0.05: on exact data σ collapses within a frame and
    /// the next frame's motion is then hundreds of σ away; 2–10 % behaved the same.
    pub sigma_reset: Real,
    /// Floor of σ as a fraction of the diagonal. Default 1e-4.
    pub sigma_floor: Real,
    /// A pair `(k, v)` is indexed for the search only when `β_v(k)` reaches this (the
    /// most likely part of each vertex always is): pairs the spatial prior rules out carry
    /// little weight and crowd useful neighbours out of short lists. Default 1e-3 (the
    /// notes'); indexing every pair (0) lost the dancer at frame 20 and cost 2.5× per
    /// iteration. Without motion evidence 1e-2 tracked the dancer better; with it, 1e-3
    /// gave the lower errors (cylinder K=6: 0.57 % against 0.76 % soft).
    pub beta_threshold: Real,
    /// A part whose share of the observation mass in a frame falls below this fraction of
    /// its share of β follows the rigid motion observed on its own β region instead of its
    /// own (starved) fit. Default 0.25; 0 disables the rule.
    pub starving_ratio: Real,
    /// Ridge added to every Σ_k, as a fraction of the diagonal (squared). Default 1e-3.
    pub covariance_ridge: Real,
    /// Deterministic annealing of σ on frame entry: during the EM of a frame that just
    /// entered, σ may not fall below `σ0 · sigma_annealing^(i+1)` at iteration i, so the
    /// transforms settle at a coarse scale before correspondences sharpen. Default 0.7:
    /// with it the cylinder with K=6 is tracked (soft error below 0.6 %, every part inside
    /// one segment; without it, a failure at frame 16); it costs about twice the
    /// iterations per frame. 0 disables it.
    pub sigma_annealing: Real,
    /// A frame entering the window starts from a constant-velocity prediction of the two
    /// previous frames' transforms (clamped to σ0 of motion per part) instead of a copy of
    /// the previous frame's. Default `false` (the paper copies).
    pub motion_prediction: bool,
    /// Candidate search strategy. Default [`CandidateSearch::KdTree`].
    pub search: CandidateSearch,
    /// Weight λ of the per-vertex motion evidence in the segmentation. Every frame that
    /// leaves the window adds, for each observation o and vertex v it may be (weight
    /// `w = Σ_j γ_o(j, v)`), `−λ w min(d², 4 σ0²) / (2 σ0²)` to `a_v(k)`, d the distance
    /// from `R_k X_v + t_k` to `O_o` (each row shifted so that its best part has 0): β
    /// then follows the motion each vertex was seen to make, not only the spatial
    /// Gaussians. Default 3; 0 disables it (the paper's model).
    pub motion_evidence: Real,
    /// Distance scale s of the motion evidence, as a fraction of the diagonal (the
    /// model's σ when that is larger): an observation d away from where part k carries
    /// vertex v counts `min(d², 4 s²) / (2 s²)` against k. Default 0.05 (σ0).
    pub evidence_scale: Real,
    /// Weight of a Potts smoothness term over the reference surface (issue 6): `a_v(k)`
    /// gains `smoothness × (mean of β_u(k) over v's mesh neighbours u)`, applied by
    /// [`SMOOTHNESS_SWEEPS`] mean-field sweeps per E-step, so parts are connected along the
    /// surface. Vertices at the same position (glTF splits them at seams) are welded
    /// first. Default 0: off (the paper's model).
    pub smoothness: Real,
    /// Split and merge moves (issue 6; see `moves.rs`), after each frame's EM: a part is
    /// split when its RMS residual over the window exceeds this multiple of the median
    /// part's and two rigid motions explain its pairs far better than one, or when
    /// observations it calls outliers lie next to it and, registered rigidly onto its
    /// vertices, explain part of it (an upper arm and forearm learned as one part, once
    /// the elbow bends). The new part takes a free slot: a retired part, or one merged into
    /// the part it moved with most closely over the whole sequence so far (within
    /// `merge_distance`, and only when the merge costs less than the split saves). Both
    /// sides' past frames are re-fitted to their own vertices, and neither is split or
    /// merged again for a few frames. Default 3: on the dancer (K=13, seed 1) the worst
    /// soft error fell from 3.54 % to under 3 % of the diagonal, and the robot arm of
    /// boxes (`synth::arm`, K=5, seeds 1–3) is segmented with ARI 1.000 / 1.000 / 0.707
    /// instead of 0.697 / 0.698 / 0.699. 0 disables the moves (the paper's model).
    pub split_ratio: Real,
    /// Two parts whose motions never carried a region further apart than this fraction
    /// of the diagonal (RMS over the region) may be merged to free a slot for a split.
    /// Default 0.05: at 0.01 no pair of the dancer's learned parts ever qualified.
    pub merge_distance: Real,
    /// Weight of the spatial Gaussians' log-density in `a_v(k)` (1: the paper's model).
    /// Below 1 the Gaussians become a weak prior and β follows the motion evidence more.
    pub spatial_weight: Real,
    /// Weight of a prior on every part's transform towards the previous frame's, relative
    /// to the part's observation mass in the frame: seven points standing for the part's
    /// region (mean and ±1 standard deviation on each principal axis of its Gaussian)
    /// enter its weighted Procrustes as extra pairs onto their predicted positions, so the
    /// M-step keeps its closed form. It stops parts that are symmetric about an axis from
    /// spinning or sliding freely. 0 disables it (the paper's model).
    pub motion_prior: Real,
    /// The prior of an observation being drawn from vertex v (issue 6, part 3): `true`
    /// makes it v's share of the surface area (a third of its triangles' areas), as
    /// observations sample a surface by area; `false` (the paper's model) makes it
    /// `1/|V|`, so that a densely meshed small region pulls more matches than its area
    /// warrants. Falls back to `1/|V|` for a mesh without triangles.
    pub area_prior: bool,
    /// Learn the number of parts (issue 6, part 5): `clusters` becomes an upper bound.
    /// After each frame, once the sequence is 20 frames long, the two parts whose motions
    /// stayed within max(3σ, 2 % of the diagonal) of each other in every frame so far
    /// merge (the freed slot is there for the split and birth moves when parts that moved
    /// together part), and a split re-measures both sides' disagreement over the past
    /// frames from their refitted history. After the last frame, parts under 0.5 % of the
    /// vertices, and pairs either of whose motions carries the other's vertices within 1 %
    /// of the diagonal of the nearest observations and within 2 % of their matched ones
    /// over every 10 frames, merge too. The result's parts marked active are the ones
    /// learnt; [`super::FrameResult::parts`] is the number in use when each frame was
    /// solved. Default `false`: K parts throughout. Measured (seeds 1–3): the cylinder
    /// from 6 parts, or from 24 with 6 at the start, ends with its 3 (ARI 1.0, worst frame
    /// ≤ 0.12 %; 0.44 % with 0.5 % noise); the robot arm from 10 with its 5 (ARI 0.976,
    /// seed 1), from 24 with 6 at the start with 5, 5, 6 (ARI 1.00, 1.00, 0.99); the
    /// dancer from 26 with 16, 17, 18 of its 13 (ARI 0.80, 0.80, 0.81, above the fixed
    /// K = 13's 0.67, 0.82, 0.69; worst frame 2.3, 2.7, 6.8 %), from 24 with 6 at the
    /// start with 14, 19, 18 (ARI 0.84, 0.83, 0.81; 2.8, 4.8, 3.1 %).
    /// With `history_refit`, after its relabelling, a part whose vertices the parts
    /// touching it along the surface carry within the noise (each vertex under whichever
    /// of their motions carries it best; the bound a split's weaker side must pass), or
    /// that has fewer vertices than a split's side may have, is dissolved into them: each
    /// vertex goes to the part that carries it clearly best of those that reach it along
    /// the surface, or the nearest of those that carry it about as well. The dancer with
    /// `"clusters": "auto"` ends with 13 / 14 / 14 parts (without dissolving 14 / 16 / 16),
    /// ARI 0.980 / 0.972 / 0.971, worst frame 0.73 / 1.74 / 1.59 % (0.76 / 3.05 / 1.77 %).
    pub learn_parts: bool,
    /// Parts in use at the start (0: all `clusters`); the other slots are free for the
    /// split and birth moves. `"clusters": "auto"` starts from [`AUTO_INITIAL_PARTS`]:
    /// the cylinder tracks with up to 6 parts and fails with 8 or more from the start
    /// (learning or not: 12 % of the diagonal at 8, 34 % at 12).
    pub initial_parts: usize,
    /// Refine over the whole history once every frame is final (issue 6): each part's
    /// motion is re-estimated in every frame from its own vertices (trimmed ICP onto the
    /// frame's points, frame after frame from the first, from the part's motion with the
    /// offset of the frame before kept or from the motion itself), kept per frame where it
    /// carries the part's vertices nearer to the observations — by point-to-plane distance
    /// to the nearest observation plus its excess over the frame's sample spacing, so that
    /// the sampling does not count; then a part whose vertices two such motions explain,
    /// each carrying the other side's vertices more than max(1 % of the diagonal, 3σ) off
    /// over some 10 frames (one side more than twice that, the other more than a tenth,
    /// or more for a side with few observations), is split, into a free slot or one freed
    /// by merging two parts the final merge of `learn_parts` would join; a part that
    /// another part's motion carries within the noise of its own fit is merged into it
    /// first, and last each vertex that another part's motion carries clearly better, frame
    /// after frame, moves to it, and each vertex that the motions do not tell apart (within
    /// a tenth of the square of that distance or of the sample spacing, on average per
    /// frame) moves to the part nearest along the surface when its own part's clearly
    /// carried vertices do not reach it; each piece of a part that the surface cuts off
    /// from the part's largest piece goes, vertex by vertex, to whichever of its part and
    /// the parts it touches carries it best. The online moves only see the window. Default
    /// `false`; on with `"clusters": "auto"`. Where a split found no slot and the
    /// relabelling left parts smaller than a split's side, those are dissolved and the
    /// splits run once more, so a fixed K may end with fewer parts in use. Measured (W=2,
    /// seeds 1–3): the dancer at
    /// K=13, worst frame 1.27 / 0.72 / 2.03 % against 1.65 / 0.87 / 2.24 %, ARI 0.94 / 0.98
    /// / 0.92 against 0.67 / 0.82 / 0.69; the robot arm at K=5, ARI 0.999 / 0.999 / 0.960
    /// against 1.000 / 1.000 / 0.707 (worst 0.96 / 0.89 / 0.58 % against 0.55 / 0.67 /
    /// 1.65 %); on the Fox, more parts, each tracked over the whole clip (Fox Run
    /// with `auto`, seed 1: mean 2.1 % against 2.7 %). Of a frame's candidate motions that
    /// the data cannot tell apart, the refit keeps the one nearest to the motion before
    /// carried on: the dancer at K=13 then 1.10 / 0.67 / 2.08 %, ARI 0.95 / 0.98 / 0.94; the
    /// arm at K=5 0.999 / 0.999 / 0.966, worst 1.23 / 0.87 / 0.80 %. Last, every
    /// frame's motions are polished by 3 EM iterations with β fixed, each part's kept
    /// where it moves the part's vertices less than 1 % of the diagonal, and the frame is
    /// judged again (σ, α, rms, outliers) under the final model: the noisy cylinder with
    /// `auto`, worst frame 0.15 / 0.17 / 0.22 % before, 0.11 / 0.11 / 0.19 %; the dancer
    /// with 10 % outliers through files, outlier precision 0.37 before, 1.00. Two parts
    /// touching along the surface that one motion, refitted to both over the history,
    /// carries within half the bound of a merge become one (the halves of a limb turned
    /// about its axis from each other, which neither's motion carries): the dancer with
    /// `auto` through files, seeds 1–3, ends with 13 / 14 / 13 parts (15 / 14 / 13
    /// before), worst frame 0.75 / 1.03 / 1.03 % (1.42 / 1.03 / 0.80 %).
    pub history_refit: bool,
    /// With `history_refit`, each refit of a part's motion over the history also starts
    /// from the motion of every part that touches it along the surface (the part's offset
    /// to it in the frame before kept), and a frame's motion is judged by its vertices'
    /// cost plus the observations it leaves unexplained: each observation's squared
    /// distance (clipped) to the nearest vertex of any part as moved, so a motion that
    /// sits on points another part already explains, or leaves its own, pays for them. The
    /// cost of the vertices alone is blind to where on the observed surface a part lands:
    /// refits from the neighbours' motions without the second term made Fox *Run* fail at
    /// every seed (worst frame 6.7 / 9.7 / 6.0 %), and the second term alone lowered the
    /// dancer's ARI (seed 3, K=13: 0.84 against 0.92). Without the surface graph (history
    /// refit off) there are no neighbours. Default `false`; on with `"clusters": "auto"`.
    /// Measured with `auto` (W=2, seeds 1–3), mean soft error: Fox *Run* 1.87 / 4.86 /
    /// 1.18 % against 2.08 / 4.98 / 2.09 %, Fox *Walk* 1.33 / 1.06 / 1.56 % against 1.57 /
    /// 2.36 / 1.63 %, CesiumMan 0.91 / 1.29 / 0.99 % against 0.92 / 1.61 / 3.34 % (seed 3
    /// no longer fails), the dancer 0.34 / 0.85 / 0.56 % with 14 / 16 / 16 parts against
    /// 1.03 / 1.16 / 1.11 % with 16 / 17 / 18; RobotExpressive *Running* 1.63 / 1.29 /
    /// 1.48 % against 1.60 / 1.35 / 1.32 %, its worst frame 3.4–3.6 % against 2.2–3.3 %.
    /// At the dancer's true count (K=13, `history_refit`) seed 3's worst frame rises from
    /// 2.03 % to 3.25 %. (These figures were measured before `learn_parts` dissolved parts
    /// in the history refit.) With the second term the refit also tries each frame from
    /// the motion before carried on at its speed (without it, the cost cannot see that
    /// prediction slide along the surface: the dancer at K=13 rose to 2.38 / 1.00 / 2.42
    /// %). With `auto`, worst frame against before: the dancer 0.56 / 0.89 / 1.34 %
    /// against 0.73 / 1.74 / 1.59 %, RobotExpressive *Running* 2.07 / 1.62 / 1.63 %
    /// against 3.45 / 3.60 / 3.73 %, Fox *Walk* 1.43 / 2.55 / 1.66 % against 2.60 / 2.31 /
    /// 3.75 %; Fox *Run* 3.21 / 8.21 / 1.87 % against 2.61 / 8.89 / 1.93 %, CesiumMan 2.35
    /// / 3.83 / 2.66 % against 2.11 / 3.21 / 2.43 %, and the arm, which now splits the
    /// hand's edge off at seeds 1 and 2, 1.01 / 1.02 / 0.92 % against 0.57 / 0.91 / 0.72
    /// %. With the second term, too, the parts that jump out and back in one frame, where
    /// the frames on both sides agree, are settled halfway between them where the frame
    /// costs about the same: with `auto`, CesiumMan at seed 3 4.61 → 2.42 %, Fox *Walk*
    /// at seed 2 2.02 → 1.50 %, the dancer through files at seed 3 4.56 → 1.16 %. Before
    /// the last refit, the vertices blended between parts (largest β under 0.99) go
    /// sharply to the part that carries them best where the observations they leave
    /// uncovered show it: the noisy cylinder with `auto`, seeds 1–3, 0.20 / 0.39 / 0.42 %
    /// → 0.15 / 0.17 / 0.22 % (K=3: 0.12 %), through files at seeds 2 / 3 0.82 / 0.43 %
    /// → 0.59 / 0.22 %; noise-free 0.046 / 0.047 / 0.055 → 0.003 / 0.002 / 0.028 %.
    /// After the last refit, every vertex on a boundary between parts, blended or not,
    /// goes the same way, the motions kept: with `auto`, seeds 1–3, the noisy cylinder
    /// 0.105 / 0.105 / 0.189 → 0.119 / 0.113 / 0.122 % (K=3: 0.119 / 0.116 / 0.126 %),
    /// through files at seeds 2 / 3 0.588 / 0.215 → 0.137 / 0.122 %; Fox *Run* 1.93 /
    /// 8.10 / 1.35 → 1.61 / 8.00 / 0.89 %, Fox *Walk* 1.10 / 1.86 / 1.61 → 0.88 / 1.52 /
    /// 1.54 %, but the dancer 0.52 / 0.44 / 0.85 → 0.56 / 0.46 / 0.86 % (mean 0.22 / 0.20
    /// / 0.25 → 0.27 / 0.24 / 0.29 %) and RobotExpressive *Running* at seed 1 1.99 →
    /// 2.39 %.
    pub coverage_refit: bool,
    /// A part that moved more than σ0 (`sigma_reset`) in the last step, and whose start in a
    /// frame entering the window leaves its vertices further than twice the frame's sample
    /// spacing from the nearest observations (in the median), starts from a trimmed-ICP
    /// registration of its vertices onto the frame's points, from the start or from its
    /// constant-velocity step, when that lands it clearly nearer to them. For fast motion,
    /// which the EM cannot follow from the previous frame's transforms: RobotExpressive
    /// *Running* moves its hands and feet up to 17 % of the diagonal per frame (with
    /// `auto`, seeds 1–3: worst frame 3.4 / 3.3 / 3.3 % against 17.4 / 13.1 / 17.3 %).
    /// Without the σ0 gate it tracked CesiumMan's walk worse (seed 3: 11 % against 5.6 %)
    /// Default `false` (the paper starts every frame from the previous
    /// one's); on with `"clusters": "auto"`.
    pub registered_start: bool,
}

/// Mean-field sweeps of the smoothness term per E-step.
pub const SMOOTHNESS_SWEEPS: usize = 3;

impl Default for SolverParams {
    fn default() -> Self {
        Self {
            clusters: 10,
            window: 2,
            frame_step: 1,
            neighbors: 10,
            fetch: 20,
            max_iterations: 50,
            tolerance: 1e-4,
            seed: 0,
            shared_variance: true,
            outlier_rate: 0.1,
            sigma_reset: 0.05,
            sigma_floor: 1e-4,
            beta_threshold: 1e-3,
            starving_ratio: 0.25,
            covariance_ridge: 1e-3,
            sigma_annealing: 0.7,
            motion_prediction: false,
            search: CandidateSearch::KdTree,
            motion_evidence: 3.0,
            evidence_scale: 0.05,
            smoothness: 0.0,
            split_ratio: 3.0,
            merge_distance: 0.05,
            spatial_weight: 1.0,
            motion_prior: 0.0,
            area_prior: false,
            learn_parts: false,
            initial_parts: 0,
            history_refit: false,
            coverage_refit: false,
            registered_start: false,
            restarts: 1,
            surface_spacing: 0.025,
        }
    }
}

/// The upper bound on the number of parts of `"clusters": "auto"` (capped by a server's
/// `max_clusters`).
pub const AUTO_CLUSTERS: usize = 24;
/// The parts in use at the start with `"clusters": "auto"` (unless `initial_parts` says).
pub const AUTO_INITIAL_PARTS: usize = 6;

/// Switched on by `"clusters": "auto"` unless given: what tracks real models (Fox,
/// RobotExpressive, CesiumMan) better when the parts are learnt.
pub const AUTO_ON: [&str; 3] = ["registered_start", "history_refit", "coverage_refit"];

/// Rewrites `"clusters": "auto"` in a JSON object of parameters as `"learn_parts": true`
/// with `"clusters": bound` (normally [`AUTO_CLUSTERS`]) and, unless given,
/// `"initial_parts"`: [`AUTO_INITIAL_PARTS`] (at most `bound`) and every [`AUTO_ON`]
/// field `true`. Returns whether it did;
/// anything else is left as it is, for deserialisation to judge.
///
/// # Errors
///
/// `"clusters": "auto"` together with `"learn_parts": false`.
pub fn expand_auto_clusters(
    params: &mut serde_json::Value,
    bound: usize,
) -> Result<bool, SolverError> {
    let Some(object) = params.as_object_mut() else {
        return Ok(false);
    };
    if object.get("clusters").and_then(|c| c.as_str()) != Some("auto") {
        return Ok(false);
    }
    if object.get("learn_parts") == Some(&serde_json::Value::Bool(false)) {
        return Err(SolverError::InvalidParameter {
            field: "learn_parts",
            message: "must not be false with `clusters: \"auto\"` (auto learns the parts)".into(),
        });
    }
    object.insert("clusters".into(), bound.into());
    object.insert("learn_parts".into(), true.into());
    object
        .entry("initial_parts")
        .or_insert_with(|| AUTO_INITIAL_PARTS.min(bound).into());
    for field in AUTO_ON {
        object.entry(field).or_insert(true.into());
    }
    Ok(true)
}

/// The largest `restarts` accepted.
pub const MAX_RESTARTS: usize = 8;
/// The largest `neighbors` accepted.
pub const MAX_NEIGHBORS: usize = 64;
/// The largest `fetch` accepted.
pub const MAX_FETCH: usize = 256;

impl SolverParams {
    /// Checks every field against its range for a mesh of `vertex_count` vertices.
    ///
    /// # Errors
    /// [`SolverError::InvalidParameter`] naming the first offending field.
    pub fn validate(&self, vertex_count: usize) -> Result<(), SolverError> {
        fn bad(field: &'static str, message: String) -> Result<(), SolverError> {
            Err(SolverError::InvalidParameter { field, message })
        }
        if self.clusters < 1 || self.clusters > vertex_count {
            return bad(
                "clusters",
                format!(
                    "must be between 1 and the vertex count ({vertex_count}), got {}",
                    self.clusters
                ),
            );
        }
        if self.clusters > u16::MAX as usize {
            return bad("clusters", format!("must be at most {}", u16::MAX));
        }
        if self.initial_parts > self.clusters {
            return bad(
                "initial_parts",
                format!(
                    "must be at most `clusters` ({}), got {}",
                    self.clusters, self.initial_parts
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.surface_spacing) {
            return bad(
                "surface_spacing",
                format!("must be between 0 and 1, got {}", self.surface_spacing),
            );
        }
        if !(1..=MAX_RESTARTS).contains(&self.restarts) {
            return bad(
                "restarts",
                format!(
                    "must be between 1 and {MAX_RESTARTS}, got {}",
                    self.restarts
                ),
            );
        }
        if self.window < 1 {
            return bad("window", "must be at least 1".into());
        }
        if self.frame_step < 1 {
            return bad("frame_step", "must be at least 1".into());
        }
        if !(1..=MAX_NEIGHBORS).contains(&self.neighbors) {
            return bad(
                "neighbors",
                format!(
                    "must be between 1 and {MAX_NEIGHBORS}, got {}",
                    self.neighbors
                ),
            );
        }
        if self.fetch < self.neighbors || self.fetch > MAX_FETCH {
            return bad(
                "fetch",
                format!(
                    "must be between neighbors ({}) and {MAX_FETCH}, got {}",
                    self.neighbors, self.fetch
                ),
            );
        }
        if self.max_iterations < 1 {
            return bad("max_iterations", "must be at least 1".into());
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return bad(
                "tolerance",
                format!("must be finite and non-negative, got {}", self.tolerance),
            );
        }
        if !(self.outlier_rate > 0.0 && self.outlier_rate < 1.0) {
            return bad(
                "outlier_rate",
                format!(
                    "must be strictly between 0 and 1, got {}",
                    self.outlier_rate
                ),
            );
        }
        for (field, value) in [
            ("sigma_reset", self.sigma_reset),
            ("sigma_floor", self.sigma_floor),
            ("covariance_ridge", self.covariance_ridge),
        ] {
            if !(value.is_finite() && value > 0.0 && value < 1.0) {
                return bad(
                    field,
                    format!(
                        "must be strictly between 0 and 1 (a fraction of the diagonal), got {value}"
                    ),
                );
            }
        }
        if self.sigma_floor > self.sigma_reset {
            return bad(
                "sigma_floor",
                format!(
                    "must not exceed sigma_reset ({}), got {}",
                    self.sigma_reset, self.sigma_floor
                ),
            );
        }
        if !(self.beta_threshold.is_finite() && (0.0..1.0).contains(&self.beta_threshold)) {
            return bad(
                "beta_threshold",
                format!("must be in [0, 1), got {}", self.beta_threshold),
            );
        }
        if !(self.starving_ratio.is_finite() && (0.0..=1.0).contains(&self.starving_ratio)) {
            return bad(
                "starving_ratio",
                format!("must be in [0, 1], got {}", self.starving_ratio),
            );
        }
        if !(self.smoothness.is_finite() && self.smoothness >= 0.0) {
            return Err(SolverError::InvalidParameter {
                field: "smoothness",
                message: format!("must be finite and ≥ 0, got {}", self.smoothness),
            });
        }
        if !(self.motion_evidence.is_finite() && self.motion_evidence >= 0.0) {
            return bad(
                "motion_evidence",
                format!("must be finite and ≥ 0, got {}", self.motion_evidence),
            );
        }
        if !(self.split_ratio.is_finite() && (self.split_ratio == 0.0 || self.split_ratio > 1.0)) {
            return bad(
                "split_ratio",
                format!("must be 0 (off) or above 1, got {}", self.split_ratio),
            );
        }
        if !(self.evidence_scale > 0.0 && self.evidence_scale <= 1.0) {
            return bad(
                "evidence_scale",
                format!("must be in (0, 1], got {}", self.evidence_scale),
            );
        }
        if !(self.motion_prior.is_finite() && self.motion_prior >= 0.0) {
            return bad(
                "motion_prior",
                format!("must be finite and ≥ 0, got {}", self.motion_prior),
            );
        }
        if !(self.spatial_weight.is_finite() && self.spatial_weight > 0.0) {
            return bad(
                "spatial_weight",
                format!("must be finite and above 0, got {}", self.spatial_weight),
            );
        }
        if !(self.merge_distance.is_finite() && self.merge_distance >= 0.0) {
            return bad(
                "merge_distance",
                format!("must be finite and ≥ 0, got {}", self.merge_distance),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(p: &SolverParams, v: usize) -> Option<&'static str> {
        match p.validate(v) {
            Err(SolverError::InvalidParameter { field, .. }) => Some(field),
            _ => None,
        }
    }

    #[test]
    fn defaults_are_valid() {
        assert_eq!(field_of(&SolverParams::default(), 100), None);
    }

    #[test]
    fn each_error_names_its_field() {
        let d = SolverParams::default;
        let cases: Vec<(SolverParams, &str)> = vec![
            (SolverParams { clusters: 0, ..d() }, "clusters"),
            (
                SolverParams {
                    clusters: 101,
                    ..d()
                },
                "clusters",
            ),
            (SolverParams { window: 0, ..d() }, "window"),
            (
                SolverParams {
                    frame_step: 0,
                    ..d()
                },
                "frame_step",
            ),
            (
                SolverParams {
                    neighbors: 0,
                    ..d()
                },
                "neighbors",
            ),
            (
                SolverParams {
                    neighbors: 65,
                    fetch: 100,
                    ..d()
                },
                "neighbors",
            ),
            (SolverParams { fetch: 5, ..d() }, "fetch"),
            (
                SolverParams {
                    max_iterations: 0,
                    ..d()
                },
                "max_iterations",
            ),
            (
                SolverParams {
                    tolerance: Real::NAN,
                    ..d()
                },
                "tolerance",
            ),
            (
                SolverParams {
                    outlier_rate: 0.0,
                    ..d()
                },
                "outlier_rate",
            ),
            (
                SolverParams {
                    outlier_rate: 1.0,
                    ..d()
                },
                "outlier_rate",
            ),
            (
                SolverParams {
                    sigma_reset: -1.0,
                    ..d()
                },
                "sigma_reset",
            ),
            (
                SolverParams {
                    sigma_floor: 0.5,
                    ..d()
                },
                "sigma_floor",
            ),
            (
                SolverParams {
                    beta_threshold: 1.0,
                    ..d()
                },
                "beta_threshold",
            ),
            (
                SolverParams {
                    starving_ratio: 2.0,
                    ..d()
                },
                "starving_ratio",
            ),
        ];
        for (p, field) in cases {
            assert_eq!(field_of(&p, 100), Some(field), "{p:?}");
        }
    }

    #[test]
    fn auto_clusters_learns_the_parts_from_the_bound() {
        let mut v = serde_json::json!({"clusters": "auto", "seed": 3});
        assert!(expand_auto_clusters(&mut v, 24).unwrap());
        let p: SolverParams = serde_json::from_value(v).unwrap();
        assert_eq!((p.clusters, p.learn_parts, p.seed), (24, true, 3));
        assert_eq!(p.initial_parts, AUTO_INITIAL_PARTS);
        assert!(p.registered_start && p.history_refit && p.coverage_refit);
        // What is given stays.
        let mut v =
            serde_json::json!({"clusters": "auto", "initial_parts": 2, "history_refit": false});
        expand_auto_clusters(&mut v, 4).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"clusters": 4, "learn_parts": true, "initial_parts": 2,
                               "registered_start": true, "history_refit": false,
                               "coverage_refit": true})
        );
        // A count, another word, or no object are left to deserialisation.
        for mut v in [
            serde_json::json!({"clusters": 7}),
            serde_json::json!({"clusters": "many"}),
            serde_json::json!([1, 2]),
        ] {
            let before = v.clone();
            assert!(!expand_auto_clusters(&mut v, 24).unwrap());
            assert_eq!(v, before);
        }
        let mut v = serde_json::json!({"clusters": "auto", "learn_parts": false});
        match expand_auto_clusters(&mut v, 24) {
            Err(SolverError::InvalidParameter { field, .. }) => assert_eq!(field, "learn_parts"),
            other => panic!("{other:?}"),
        }
    }
}
