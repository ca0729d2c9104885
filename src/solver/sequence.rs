//! The sequence driver (paper §5.2): frames enter a sliding window of W processed
//! frames, EM runs jointly over the window, the oldest frame leaves final.
//!
//! Two fixes from `docs/algorithm.md` live here: σ is re-inflated to at least σ0
//! whenever a frame enters, and a part whose weight collapses is re-seeded where the
//! fit is worst (or retired after [`MAX_RESEEDS`]).

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::estep::{Gamma, SearchCache, Spatial, argmax, e_step_frame, rotations};
use super::history::{
    CrossCosts, Dissolve, HistoryScene, SplitCache, UnionCache, apply_history_split, blended_parts,
    displacement, members, plan_absorb, plan_boundaries, plan_dissolve, plan_history_split,
    plan_redistribute, plan_union, refit_parts, relabel_vertices, settle_ambiguous, settle_strays,
};
use super::moves::{
    BirthScene, HistoryFit, HistoryFrame, SplitPlan, Targets, displacement2, history_limit, merge,
    plan_agreeing_merge, plan_birth_missing, plan_birth_outliers, plan_history_merge, plan_merge,
    plan_split, record_disagreement, refit_history, rerecord_disagreement, split, trimmed_icp,
};
use super::mstep::{DEAD_MASS, m_step};
use super::output::{
    FrameResult, PartEvent, PartEventKind, PartModel, PartStatus, SolverOutput, StopReason,
};
use super::spatial::{SpatialGaussian, kmeans_pp, log_sum_exp, weighted_gaussian};
use super::state::{Model, Problem, WindowFrame};
use super::{Control, Observer, Progress, SolverError};
use crate::geometry::{Mat3, Real, RigidTransform, Vec3};

/// Times a part may be re-seeded before it is retired.
pub const MAX_RESEEDS: u32 = 3;
/// Lloyd iterations after the k-means++ seeding.
const LLOYD_ITERATIONS: usize = 10;

/// The initial model: k-means++ on the reference vertices, one Gaussian per cluster,
/// π from the cluster sizes, σ = σ0.
pub(crate) fn initial_model(prob: &Problem, rng: &mut ChaCha8Rng) -> Model {
    let k = prob.k;
    // Slots past `initial_parts` start retired: free for the split and birth moves.
    let start = prob.stages.initial_parts.min(k);
    let labels = kmeans_pp(prob.x, start, LLOYD_ITERATIONS, rng);
    let mut gauss: Vec<SpatialGaussian> = Vec::with_capacity(k);
    let mut log_pi = Vec::with_capacity(k);
    for j in 0..k {
        if j >= start {
            gauss.push(gauss[0].clone());
            log_pi.push(Real::NEG_INFINITY);
            continue;
        }
        let w: Vec<Real> = labels
            .iter()
            .map(|l| if *l == j { 1.0 } else { 0.0 })
            .collect();
        let (mean, cov) =
            weighted_gaussian(prob.x, &w, prob.ridge2()).expect("k-means leaves no cluster empty");
        gauss.push(SpatialGaussian::new(mean, cov));
        log_pi.push((w.iter().sum::<Real>() / prob.x.len() as Real).ln());
    }
    Model {
        log_pi,
        gauss,
        sigma2: vec![prob.sigma2_reset(); k],
        retired: (0..k).map(|j| j >= start).collect(),
        reseeds: vec![0; k],
        evidence: vec![0.0; prob.x.len() * k],
        disagreement: vec![0.0; k * k],
    }
}

/// A frame that left the window, before the final β is known.
struct Finalized {
    /// Index of the frame in the sequence.
    index: usize,
    transforms: Vec<RigidTransform>,
    sigma: Real,
    /// Every part's σ² when the frame left the window: what its E-step is judged with
    /// again once the history passes changed its motions.
    sigma2: Vec<Real>,
    alpha: Real,
    rms: Real,
    outlier_probability: Vec<Real>,
    vertex_of_observation: Vec<Option<u32>>,
}

/// The EM run of a frame entering the window.
struct EntryRun {
    iterations: usize,
    parts: usize,
    stop_reason: StopReason,
    log_likelihood: Real,
    trace: Vec<Real>,
}

/// Runs the whole sequence.
pub(crate) fn run(
    prob: &Problem,
    seed: u64,
    observer: &mut dyn Observer,
) -> Result<SolverOutput, SolverError> {
    let params = prob.params;
    let k = prob.k;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut model = initial_model(prob, &mut rng);
    let processed: Vec<usize> = (0..prob.frames.len()).step_by(params.frame_step).collect();
    let total = processed.len();
    let mut window: VecDeque<WindowFrame> = VecDeque::with_capacity(params.window + 1);
    // One search cache per window frame, in step with `window`.
    let mut caches: VecDeque<SearchCache> = VecDeque::with_capacity(params.window + 1);
    let mut finalized: Vec<Option<Finalized>> = (0..total).map(|_| None).collect();
    let mut runs: Vec<Option<EntryRun>> = (0..total).map(|_| None).collect();
    let mut events = Vec::new();

    for (ordinal, &index) in processed.iter().enumerate() {
        let transforms = frame_start(prob, &model, &window, &finalized, ordinal, index);
        if window.len() == params.window {
            let leaving = window.pop_front().expect("window is full");
            caches.pop_front();
            let (fin, gamma) = finalize(prob, &model, &leaving);
            finalized[leaving.ordinal] = Some(fin);
            accumulate_evidence(prob, &mut model, &leaving, &gamma);
            record_disagreement(prob, &mut model, &leaving.transforms);
        }
        window.push_back(WindowFrame {
            index,
            ordinal,
            transforms,
            alpha: params.outlier_rate,
        });
        caches.push_back(SearchCache::default());
        // Fix 1: on exact data σ collapses within a frame; the next frame's motion is
        // then hundreds of σ away. Re-inflate it on entry and let EM shrink it again.
        let reset = prob.sigma2_reset();
        model.sigma2.iter_mut().for_each(|s| *s = s.max(reset));

        let mut trace = Vec::with_capacity(params.max_iterations);
        let mut stop_reason = StopReason::MaxIterations;
        // A split or merge after the frame's EM is followed by a second EM.
        for pass in 0..2 {
            let mut last_gammas = Vec::new();
            for iteration in 0..params.max_iterations {
                let spatial = Spatial::compute(prob, &model);
                // The window's frames in parallel too: fewer, larger parallel regions keep
                // both threads busy when the solver itself runs on a pool thread.
                let gammas: Vec<Gamma> = window
                    .par_iter()
                    .zip(caches.par_iter_mut())
                    .map(|(f, c)| e_step_frame(prob, &model, &spatial, f, Some(c)))
                    .collect();
                let ll =
                    spatial.log_likelihood + gammas.iter().map(|g| g.log_likelihood).sum::<Real>();
                trace.push(ll);
                let progress = Progress {
                    frame_index: index,
                    frames_done: ordinal,
                    frames_total: total,
                    iteration: trace.len(),
                    log_likelihood: ll,
                };
                if observer.on_iteration(&progress) == Control::Cancel {
                    return Err(SolverError::Cancelled {
                        frame: index,
                        iteration: trace.len(),
                    });
                }
                if iteration > 0 {
                    let prev = trace[trace.len() - 2];
                    let change = ((ll - prev) / prev.abs().max(Real::MIN_POSITIVE)).abs();
                    if change < params.tolerance {
                        stop_reason = StopReason::Converged { change };
                        last_gammas = gammas;
                        break;
                    }
                }
                // σ may not fall below σ0 · annealing^iteration while the frame settles
                // (on the first pass only: a second pass starts from a settled frame).
                let annealed = if pass == 0 {
                    reset * params.sigma_annealing.powi(2 * iteration as i32 + 2)
                } else {
                    0.0
                };
                let report = m_step(
                    prob,
                    &mut model,
                    &spatial,
                    window.make_contiguous(),
                    &gammas,
                    annealed,
                );
                let reseeded = handle_dead_parts(
                    prob,
                    &mut model,
                    &spatial,
                    &mut window,
                    gammas.last().expect("window is not empty"),
                    &report.mass,
                    &mut rng,
                    &mut events,
                );
                // A re-seeded part is a copy of its owner: in the frames already final
                // too, so that its history agrees with the motion evidence it inherits.
                copy_history(&mut finalized, &reseeded);
                last_gammas = gammas;
            }
            if pass > 0
                || !part_moves(
                    prob,
                    &mut model,
                    &mut window,
                    &last_gammas,
                    &mut finalized,
                    &mut events,
                )
            {
                break;
            }
        }
        runs[ordinal] = Some(EntryRun {
            iterations: trace.len(),
            parts: model.retired.iter().filter(|r| !**r).count(),
            stop_reason,
            log_likelihood: *trace.last().expect("at least one iteration"),
            trace,
        });
    }
    while let Some(leaving) = window.pop_front() {
        finalized[leaving.ordinal] = Some(finalize(prob, &model, &leaving).0);
    }
    let last = processed.last().copied().unwrap_or(0);
    let merged = if prob.stages.learn_parts {
        history_merges(prob, &mut model, &finalized, &mut events, last)
    } else {
        Vec::new()
    };
    if prob.stages.history {
        history_refit(prob, &mut model, &mut finalized, &mut events, last, &merged);
    }
    let spatial = Spatial::compute(prob, &model);
    if prob.stages.learn_parts || prob.stages.history {
        judge_again(prob, &model, &spatial, &mut finalized);
    }
    let frames = processed
        .iter()
        .zip(finalized)
        .zip(runs)
        .map(|((&index, fin), run)| {
            let fin = fin.expect("every processed frame is finalized");
            let run = run.expect("every processed frame ran");
            FrameResult {
                index,
                time: prob.frames[index].time,
                deformed: deform(prob, &spatial, &fin.transforms),
                transforms: fin.transforms,
                sigma: fin.sigma,
                outlier_rate: fin.alpha,
                iterations: run.iterations,
                parts: run.parts,
                stop_reason: run.stop_reason,
                log_likelihood: run.log_likelihood,
                log_likelihood_trace: run.trace,
                rms: fin.rms,
                outlier_probability: fin.outlier_probability,
                vertex_of_observation: fin.vertex_of_observation,
            }
        })
        .collect();
    let parts = (0..k)
        .map(|j| PartModel {
            weight: if model.retired[j] {
                0.0
            } else {
                model.log_pi[j].exp()
            },
            mean: model.gauss[j].mean,
            covariance: model.gauss[j].covariance,
            sigma: model.sigma2[j].sqrt(),
            status: if model.retired[j] {
                PartStatus::Retired
            } else {
                PartStatus::Active
            },
            reseeds: model.reseeds[j],
        })
        .collect();
    Ok(SolverOutput {
        vertex_count: prob.x.len(),
        clusters: k,
        parts,
        beta: spatial.beta,
        frames,
        events,
        seed,
        restarts: Vec::new(),
    })
}

/// EM iterations that polish every frame's motions once the history passes are done.
const POLISH_ITERATIONS: usize = 3;
/// The least σ, as a fraction of the diagonal, that the polish starts from: on exact
/// data σ falls to its floor in the frame's EM, and under it motions right within a
/// fraction of a percent leave most observations outliers (the dancer through files, 10 %
/// outliers, seed 1: outlier precision 0.14 from the σ the frames left the window with).
const POLISH_SIGMA: Real = 0.005;
/// A part's polished motion is kept where it moves the part's vertices less than this
/// fraction of the diagonal (RMS) from the one it had: EM refines what the history
/// refit's ICP found (nearest points, a sample of the vertices) and is not let undo the
/// refit's choices. Unbounded, Fox *Run* at seed 1 rose from 1.91 % to 2.09 %; bounded
/// at 0.5 %, the arm's mean at seed 2 was 0.26 % (0.15 % at 1 %, 0.33 % unpolished).
const POLISH_REACH: Real = 0.01;

/// Judges every final frame again under the final model, after [`POLISH_ITERATIONS`] EM
/// iterations on its motions with β fixed (each part's kept within [`POLISH_REACH`]).
/// The passes over the whole history (merges, splits, refits) changed the parts, β and
/// the motions after the frame left the window; its outlier probabilities, matches, rms
/// and σ were those of the model it left with. The EM starts from the σ² the frame left
/// the window with, or [`POLISH_SIGMA`] of the diagonal if more.
/// `spatial`: the final model's.
fn judge_again(
    prob: &Problem,
    model: &Model,
    spatial: &Spatial,
    finalized: &mut [Option<Finalized>],
) {
    let labels: Vec<usize> = spatial.beta.chunks(prob.k).map(argmax).collect();
    let parts = members(&labels, prob.k);
    let sigma2 = (POLISH_SIGMA * prob.diag).powi(2);
    let reach2 = (POLISH_REACH * prob.diag).powi(2);
    // Frames are independent: in parallel, each from its own copy of the model.
    finalized
        .par_iter_mut()
        .enumerate()
        .for_each(|(ordinal, fin)| {
            let Some(f) = fin.as_mut() else {
                return;
            };
            let mut m = model.clone();
            let mut window = [WindowFrame {
                index: f.index,
                ordinal,
                transforms: f.transforms.clone(),
                alpha: f.alpha,
            }];
            m.sigma2 = f.sigma2.iter().map(|s| s.max(sigma2)).collect();
            for _ in 0..POLISH_ITERATIONS {
                let gamma = e_step_frame(prob, &m, spatial, &window[0], None);
                m_step(prob, &mut m, spatial, &mut window, &[gamma], 0.0);
            }
            for (j, vertices) in parts.iter().enumerate() {
                let before = f.transforms[j];
                if displacement(prob, vertices, &before, &window[0].transforms[j]) > reach2 {
                    window[0].transforms[j] = before;
                }
            }
            *f = finalize_with(prob, &m, spatial, &window[0]).0;
        });
}

/// Copies, in the frames already final, the transforms of each `(part, owner)` pair's
/// owner to the part.
fn copy_history(finalized: &mut [Option<Finalized>], copies: &[(usize, usize)]) {
    for &(j, owner) in copies {
        for f in finalized.iter_mut().flatten() {
            f.transforms[j] = f.transforms[owner];
        }
    }
}

/// Frames after a split during which neither side is split again.
const SPLIT_COOLDOWN: usize = 5;
/// Distances over the whole history are clipped at this multiple of the final merge's
/// limit: beyond a few limits a vertex is simply elsewhere.
const HISTORY_CLIP: Real = 2.5;

/// After a frame's EM: splits the part one rigid motion explains worst, into a retired
/// slot or one freed by merging two parts that always moved together (`moves.rs`).
/// Returns whether the model changed.
fn part_moves(
    prob: &Problem,
    model: &mut Model,
    window: &mut VecDeque<WindowFrame>,
    gammas: &[Gamma],
    finalized: &mut [Option<Finalized>],
    events: &mut Vec<PartEvent>,
) -> bool {
    if gammas.len() != window.len() {
        return false;
    }
    if prob.params.split_ratio <= 0.0 {
        return false;
    }
    let frame = window.back().expect("window is not empty").index;
    // A part just split (either side) is not split again for a few frames: its motion
    // evidence and β take some frames to follow, and a second split so soon only peels
    // off a fringe, at the price of a merge.
    let recent = SPLIT_COOLDOWN * prob.params.frame_step;
    let cooling = |part: usize| {
        events.iter().rev().take_while(|e| e.frame + recent > frame).any(|e| {
            matches!(e.kind, PartEventKind::Split { from, .. } if from == part || e.part == part)
        })
    };
    let blocked: Vec<bool> = (0..prob.k).map(cooling).collect();
    let mut merged_agreeing = false;
    if prob.stages.learn_parts {
        let seen = window.back().expect("window is not empty").ordinal + 1;
        let frames: &[WindowFrame] = window.make_contiguous();
        if let Some((into, from)) = plan_agreeing_merge(prob, model, frames, gammas, &blocked, seen)
        {
            merge(prob, model, into, from);
            events.push(PartEvent {
                frame,
                part: from,
                kind: PartEventKind::Merged { into },
            });
            merged_agreeing = true;
        }
    }
    // NOTE: keeping recently split parts out of merges too (they ping-pong: a child is
    // merged back into its parent two frames later to free a slot elsewhere) was
    // measured worse on the dancer (seeds 1–3, worst soft error 5.0 / 2.3 / 1.5 % against
    // 2.5 / 0.9 / 2.9 %), so merges may take any part.
    let no_block = vec![false; prob.k];
    // A slot for the new part: a retired one, or one a merge frees (which must cost
    // less than the plan saves).
    let free = (0..prob.k).find(|j| model.retired[*j]);
    let frames: &[WindowFrame] = window.make_contiguous();
    let usable = |plan: &SplitPlan| -> Option<Option<(usize, usize)>> {
        if blocked[plan.part] {
            return None;
        }
        match free {
            Some(_) => Some(None),
            None => plan_merge(prob, model, frames, gammas, plan, &no_block).map(Some),
        }
    };
    let with_slot = |p: SplitPlan| usable(&p).map(|m| (p, m));
    // The residual split first; a birth when that finds nothing it can do (the two births
    // share what they read from the newest frame).
    let chosen = plan_split(prob, model, frames, gammas, &blocked)
        .and_then(with_slot)
        .or_else(|| {
            let scene = BirthScene::new(prob, model, frames, gammas)?;
            plan_birth_missing(prob, model, frames, &scene)
                .and_then(with_slot)
                .or_else(|| plan_birth_outliers(prob, model, frames, &scene).and_then(with_slot))
        });
    let Some((plan, merge_pair)) = chosen else {
        return merged_agreeing;
    };
    let (child, merged) = match (free, merge_pair) {
        (Some(free), _) => (free, false),
        (None, Some((into, from))) => {
            merge(prob, model, into, from);
            events.push(PartEvent {
                frame,
                part: from,
                kind: PartEventKind::Merged { into },
            });
            (from, true)
        }
        (None, None) => return merged_agreeing,
    };
    // The one motion both sides had, in the oldest window frame.
    let compromise_oldest = window[0].transforms[plan.part];
    if !split(prob, model, window.make_contiguous(), &plan, child) {
        // A merge alone still changed the model.
        return merged || merged_agreeing;
    }
    // Both sides' past frames, which held the one motion: re-fitted to each side's own
    // vertices (every final frame gets both sides' transforms, so no copy is needed).
    let oldest = &window[0];
    let leave: Vec<usize> = plan.leave.iter().map(|(v, _)| *v).collect();
    let keep: Vec<usize> = plan.keep.iter().map(|(v, _)| *v).collect();
    refit_history(
        prob,
        (plan.part, compromise_oldest),
        [
            (child, &leave, oldest.transforms[child]),
            (plan.part, &keep, oldest.transforms[plan.part]),
        ],
        finalized[..oldest.ordinal]
            .iter_mut()
            .rev()
            .flatten()
            .map(|f| (f.index, &mut f.transforms)),
    );
    if prob.stages.learn_parts {
        rerecord_disagreement(
            prob,
            model,
            &[child, plan.part],
            finalized[..oldest.ordinal]
                .iter()
                .flatten()
                .map(|f| f.transforms.as_slice()),
        );
    }
    events.push(PartEvent {
        frame,
        part: child,
        kind: PartEventKind::Split {
            from: plan.part,
            vertices: plan.leave.len(),
        },
    });
    true
}

/// The transforms a frame entering the window starts from: the identity for the first
/// frame, else the newest window frame's, each part then registered on the frame's
/// points where it moves fast ([`registered_start`], with `"clusters": "auto"`).
fn frame_start(
    prob: &Problem,
    model: &Model,
    window: &VecDeque<WindowFrame>,
    finalized: &[Option<Finalized>],
    ordinal: usize,
    index: usize,
) -> Vec<RigidTransform> {
    let Some(last) = window.back() else {
        return vec![RigidTransform::identity(); prob.k];
    };
    let before = if window.len() >= 2 {
        Some(&window[window.len() - 2].transforms)
    } else if ordinal >= 2 {
        finalized[ordinal - 2].as_ref().map(|f| &f.transforms)
    } else {
        None
    };
    let Some(velocity) = before
        .filter(|_| prob.stages.registered_start)
        .map(|before| velocity_step(&last.transforms, before))
    else {
        // Without a step no part has moved, and none is registered.
        return last.transforms.clone();
    };
    registered_start(prob, model, (&last.transforms, &velocity), index)
}

/// Each part's constant-velocity step `T^t = T^{t-1} (T^{t-2})^{-1} T^{t-1}` from its
/// transforms in the last two frames.
fn velocity_step(last: &[RigidTransform], before: &[RigidTransform]) -> Vec<RigidTransform> {
    last.iter()
        .zip(before)
        .map(|(l, b)| l.extrapolate(b))
        .collect()
}

/// Trimmed-ICP iterations of each registered start.
const START_ICP: usize = 20;
/// A part is registered only when its start leaves its vertices further, in the median,
/// from the frame's nearest observations than this multiple of the frame's spacing (the
/// median distance between an observation and its nearest other one): at the sampling
/// level a refit only slides the part over the samples (the dancer, moving at most 2 %
/// of the diagonal per frame, tracked worse registering every part: 4.3 % against
/// 1.7 %).
const START_GATE: Real = 2.0;
/// Vertices a part's registration uses at most (evenly strided).
const START_VERTICES: usize = 400;
/// Parts with fewer vertices keep their start: a few vertices fit anywhere.
const MIN_START_VERTICES: usize = 8;

/// With [`super::state::Stages::registered_start`]: each active part that moved more than
/// σ0 in the last step (RMS over its region: its constant-velocity step `velocity` from
/// `last`, the newest window frame's transforms, where the frame starts) and whose start
/// there is off the frame's points ([`START_GATE`]) is registered on them by trimmed ICP
/// of its vertices (β's argmax) from `last` and from `velocity`, and starts from whichever
/// of the two, or `last` itself, leaves its vertices nearest to the points in the median
/// (by a fifth, the earlier preferred).
fn registered_start(
    prob: &Problem,
    model: &Model,
    (last, velocity): (&[RigidTransform], &[RigidTransform]),
    index: usize,
) -> Vec<RigidTransform> {
    let start = last;
    // A part moving less than σ0 per frame is within the EM's reach; when every part is,
    // nothing below is needed (the frame's tree, its spacing, β).
    let moving: Vec<bool> = (0..prob.k)
        .map(|j| {
            !model.retired[j]
                && displacement2(&velocity[j], &last[j], &model.gauss[j]) > prob.sigma2_reset()
        })
        .collect();
    let points = &prob.frames[index].points;
    if points.is_empty() || !moving.contains(&true) {
        return start.to_vec();
    }
    let targets = Targets::new(points);
    let spacing = targets.spacing();
    let spatial = Spatial::compute(prob, model);
    let labels: Vec<usize> = spatial.beta.chunks(prob.k).map(argmax).collect();
    let tolerance = 1e-9 * prob.diag;
    (0..prob.k)
        .into_par_iter()
        .map(|j| {
            if !moving[j] {
                return start[j];
            }
            let vertices: Vec<usize> = (0..prob.x.len()).filter(|v| labels[*v] == j).collect();
            if vertices.len() < MIN_START_VERTICES {
                return start[j];
            }
            let stride = vertices.len().div_ceil(START_VERTICES);
            let sample: Vec<usize> = vertices.iter().step_by(stride).copied().collect();
            let Some((_, at_start)) = trimmed_icp(prob, &sample, &targets, start[j], 0) else {
                return start[j];
            };
            if at_start <= START_GATE * spacing {
                return start[j];
            }
            let mut best = (start[j], at_start);
            for from in [start[j], velocity[j]] {
                if let Some((t, d)) = trimmed_icp(prob, &sample, &targets, from, START_ICP) {
                    if d + tolerance < 0.8 * best.1 {
                        best = (t, d);
                    }
                }
            }
            best.0
        })
        .collect()
}

/// Linear blend skinning with β: `Y_v = Σ_k β_v(k) (R_k X_v + t_k)`.
fn deform(prob: &Problem, spatial: &Spatial, transforms: &[RigidTransform]) -> Vec<Vec3> {
    let k = prob.k;
    let rot: Vec<Mat3> = transforms.iter().map(|t| t.matrix()).collect();
    prob.x
        .iter()
        .enumerate()
        .map(|(v, x)| {
            let row = spatial.beta_row(v, k);
            (0..k)
                .filter(|j| row[*j] > 0.0)
                .map(|j| row[j] * (rot[j] * x + transforms[j].translation))
                .sum()
        })
        .collect()
}

/// The outputs of a frame leaving the window, from a last E-step with the current model.
/// Returns the frame's final γ too, for the motion evidence.
fn finalize(prob: &Problem, model: &Model, frame: &WindowFrame) -> (Finalized, Gamma) {
    finalize_with(prob, model, &Spatial::compute(prob, model), frame)
}

/// [`finalize`] under a spatial model already computed.
fn finalize_with(
    prob: &Problem,
    model: &Model,
    spatial: &Spatial,
    frame: &WindowFrame,
) -> (Finalized, Gamma) {
    let gamma = e_step_frame(prob, model, spatial, frame, None);
    let rot = rotations(frame);
    let points = &prob.frames[frame.index].points;
    let mut vertex_of_observation = Vec::with_capacity(points.len());
    let (mut sq, mut w_sum) = (0.0, 0.0);
    let mut on_vertex = Vec::new();
    for (o, obs) in points.iter().enumerate() {
        gamma.vertex_posteriors(o, &mut on_vertex);
        let mut best: Option<(usize, Real)> = None;
        for &(v, w) in &on_vertex {
            if best.is_none_or(|(bv, bw)| w > bw || (w == bw && v < bv)) {
                best = Some((v, w));
            }
        }
        vertex_of_observation.push(best.map(|b| b.0 as u32));
        let expected = gamma.expected_position(o, prob.x, &rot, &frame.transforms);
        if let Some(expected) = expected {
            let w = 1.0 - gamma.outlier[o];
            sq += w * (obs - expected).norm_squared();
            w_sum += w;
        }
    }
    let sigma = if prob.params.shared_variance {
        model.sigma2[0].sqrt()
    } else {
        let active = (0..prob.k).filter(|j| !model.retired[*j]);
        active
            .map(|j| model.log_pi[j].exp() * model.sigma2[j])
            .sum::<Real>()
            .sqrt()
    };
    let fin = Finalized {
        index: frame.index,
        transforms: frame.transforms.clone(),
        sigma,
        sigma2: model.sigma2.clone(),
        alpha: frame.alpha,
        rms: if w_sum > 0.0 {
            (sq / w_sum).sqrt()
        } else {
            0.0
        },
        outlier_probability: gamma.outlier.clone(),
        vertex_of_observation,
    };
    (fin, gamma)
}

/// Upper bound of one observation's squared distance in the motion evidence, in s²: far
/// is far, however far (outliers, parts on the other side of a joint).
const EVIDENCE_CLIP: Real = 4.0;

/// Adds a frame leaving the window to the motion evidence, from its final γ: every
/// observation o and vertex v it may be (`w = Σ_j γ_o(j, v)`: vertices compete for an
/// observation, parts do not) add `−λ w min(d², EVIDENCE_CLIP s²) / (2 s²)` to
/// `E_v(k)` for every active part k, d the distance from `R_k X_v + t_k` to `O_o`, s the
/// evidence scale or the model's σ, whichever is larger (below the noise, distances
/// carry no information); then
/// each row that changed is shifted so that its best part has 0 (only differences between
/// parts matter to β). Unobserved vertices are left as they are. Nearest-observation
/// distances instead of γ were measured worse: a wrong part can carry a vertex near a joint
/// onto the neighbouring part's surface.
fn accumulate_evidence(prob: &Problem, model: &mut Model, frame: &WindowFrame, gamma: &Gamma) {
    let lambda = prob.params.motion_evidence;
    let points = &prob.frames[frame.index].points;
    if lambda <= 0.0 || points.is_empty() {
        return;
    }
    let k = prob.k;
    let rot = rotations(frame);
    let sigma2 = model.largest_sigma2();
    let s2 = (prob.params.evidence_scale * prob.diag).powi(2).max(sigma2);
    let mut touched = vec![false; prob.x.len()];
    let mut on_vertex: Vec<(usize, Real)> = Vec::new();
    for (o, obs) in points.iter().enumerate() {
        // Vertices compete for an observation, parts do not.
        gamma.vertex_posteriors(o, &mut on_vertex);
        for &(v, w) in &on_vertex {
            touched[v] = true;
            let x = &prob.x[v];
            let row = &mut model.evidence[v * k..(v + 1) * k];
            for j in 0..k {
                if model.retired[j] {
                    continue;
                }
                let d2 = (obs - (rot[j] * x + frame.transforms[j].translation)).norm_squared();
                row[j] -= lambda * w * d2.min(EVIDENCE_CLIP * s2) / (2.0 * s2);
            }
        }
    }
    for (v, row) in model.evidence.chunks_mut(k).enumerate() {
        if !touched[v] {
            continue;
        }
        let best = (0..k)
            .filter(|j| !model.retired[*j])
            .map(|j| row[j])
            .fold(Real::NEG_INFINITY, Real::max);
        if best.is_finite() {
            row.iter_mut().for_each(|e| *e -= best);
        }
    }
}

/// The final merge of [`super::state::Stages::learn_parts`], once every frame is final:
/// parts too small to tell from a neighbour, and pairs either of whose motions carries the
/// other's vertices as close to the observations in every run of frames
/// ([`plan_history_merge`]), become one, until no pair agrees. Each merge is an event of
/// the last frame; β, and so every frame's deformed mesh, follow. Returns the vertices
/// of each part merged, for the history refit to redistribute.
fn history_merges(
    prob: &Problem,
    model: &mut Model,
    finalized: &[Option<Finalized>],
    events: &mut Vec<PartEvent>,
    last_frame: usize,
) -> Vec<Vec<usize>> {
    let frames = history_frames(finalized);
    let limit = history_limit(prob, model);
    let labels = labels_of(prob, model);
    let mut fit = HistoryFit::new(prob, model, &labels, &frames, HISTORY_CLIP * limit);
    let mut merged = Vec::new();
    while let Some((into, from)) = plan_history_merge(prob, model, &fit, limit) {
        merged.push(members(&labels_of(prob, model), prob.k).swap_remove(from));
        merge(prob, model, into, from);
        fit.merge(into, from);
        events.push(PartEvent {
            frame: last_frame,
            part: from,
            kind: PartEventKind::Merged { into },
        });
    }
    merged
}

fn history_frames(finalized: &[Option<Finalized>]) -> Vec<HistoryFrame<'_>> {
    finalized
        .iter()
        .flatten()
        .map(|f| HistoryFrame {
            index: f.index,
            transforms: &f.transforms,
            matches: &f.vertex_of_observation,
            outlier_probability: &f.outlier_probability,
        })
        .collect()
}

/// Each vertex's most likely part under the model.
fn labels_of(prob: &Problem, model: &Model) -> Vec<usize> {
    Spatial::compute(prob, model)
        .beta
        .chunks(prob.k)
        .map(argmax)
        .collect()
}

/// Every final frame's transforms, to be changed in place.
fn final_motion(finalized: &mut [Option<Finalized>]) -> Vec<&mut Vec<RigidTransform>> {
    finalized
        .iter_mut()
        .flatten()
        .map(|f| &mut f.transforms)
        .collect()
}

/// The refinement over the whole history ([`super::state::Stages::history`]), once
/// every frame is final: every part's motion re-estimated from its own vertices
/// ([`refit_parts`]); the vertices of each part that the final merge merged whole
/// (`merged`) given to the part touching them that takes them ([`plan_redistribute`]),
/// and the parts refitted; the parts another part's motion carries within the noise of
/// their own fit merged into it ([`plan_absorb`]), their vertices redistributed in the
/// same way; the pairs of touching parts that one motion refitted to both carries about
/// as well as their own ([`plan_union`]) merged, the merged part refitted; the splits over
/// the history
/// ([`split_over_history`]); then the vertices another part's motion carries clearly
/// better moved to it ([`relabel_vertices`]), those that no motion tells apart and the
/// surface cuts off from their part's vertices moved to the part that reaches them
/// ([`settle_ambiguous`]), the pieces of a part cut off along the surface from its
/// largest moved to the touching part that carries them best ([`settle_strays`]); where a
/// split found no slot and this left parts smaller than a split's side, those dissolved,
/// every part refitted, and the splits and the relabelling run once more; when the count
/// is learnt the parts whose vertices the touching parts' motions carry within the
/// noise dissolved into them ([`plan_dissolve`]), and every part refitted; last, every
/// vertex on a boundary between parts given to the part whose
/// motion covers its place where that is clear, the motions kept. Each split,
/// merge and dissolution (a merge into the part that takes most of its vertices) is an
/// event of the last frame.
fn history_refit(
    prob: &Problem,
    model: &mut Model,
    finalized: &mut [Option<Finalized>],
    events: &mut Vec<PartEvent>,
    last_frame: usize,
    merged: &[Vec<usize>],
) {
    let indices: Vec<usize> = finalized.iter().flatten().map(|f| f.index).collect();
    let limit = history_limit(prob, model);
    let clip = HISTORY_CLIP * limit;
    let scene = HistoryScene::new(prob, &indices, clip);
    // `only`: the parts to refit, all of them where `None`.
    let refit = |model: &Model, finalized: &mut [Option<Finalized>], only: Option<&[bool]>| {
        refit_parts(
            prob,
            model,
            &labels_of(prob, model),
            &scene,
            &mut final_motion(finalized),
            limit,
            only,
        );
    };
    refit(model, finalized, None);
    // A part that the final merge merged whole may hold vertices that a part touching it
    // carries clearly better: on the noisy cylinder with `auto`, parts that had kept only
    // a strip along the hinges' axis (where the bend moves the surface along itself) took
    // the strip's vertices of the top and of the bottom to the middle (seeds 2 and 3:
    // worst 1.32 / 0.76 % before, 0.39 / 0.42 % redistributed).
    // Only the parts that gave or took vertices are refitted (all of them, refitted once
    // more side by side, sent the dancer's left arm 11–15 % off in frames 119–123 at seed
    // 2).
    let changed = redistribute(prob, model, &scene, &motion_of(finalized), limit, merged);
    if changed.contains(&true) {
        refit(model, finalized, Some(&changed));
    }
    let labels = labels_of(prob, model);
    let cross = CrossCosts::new(prob, model, &labels, &scene, &motion_of(finalized));
    let mut absorbed: Vec<Vec<usize>> = Vec::new();
    for (into, from) in plan_absorb(prob, model, &labels, cross, &scene, limit) {
        absorbed.push(members(&labels_of(prob, model), prob.k).swap_remove(from));
        merge(prob, model, into, from);
        events.push(PartEvent {
            frame: last_frame,
            part: from,
            kind: PartEventKind::Merged { into },
        });
    }
    // The same for the parts absorbed whole: on the dancer with `auto`, 13 / 13 / 13 parts
    // at seeds 1–3 (13 / 13 / 14 without), ARI 0.980 / 0.985 / 0.995 (0.980 / 0.966 /
    // 0.971), worst soft error 0.58 / 0.92 / 0.97 % (0.56 / 0.89 / 1.19 %).
    let changed = redistribute(prob, model, &scene, &motion_of(finalized), limit, &absorbed);
    if changed.contains(&true) {
        refit(model, finalized, Some(&changed));
    }
    // Pieces of a part that one motion carries together and neither's the other's (the
    // halves of a limb turned about its axis from each other) become one; only the merged
    // part is refitted.
    let mut joints = UnionCache::default();
    while let Some((into, from)) = plan_union(
        prob,
        model,
        &labels_of(prob, model),
        &scene,
        &motion_of(finalized),
        limit,
        &mut joints,
    ) {
        merge(prob, model, into, from);
        events.push(PartEvent {
            frame: last_frame,
            part: from,
            kind: PartEventKind::Merged { into },
        });
        let mut changed = vec![false; prob.k];
        changed[into] = true;
        refit(model, finalized, Some(&changed));
    }
    let mut searched = SplitCache::default();
    let split = |model: &mut Model,
                 finalized: &mut [Option<Finalized>],
                 events: &mut Vec<PartEvent>,
                 searched: &mut SplitCache| {
        split_over_history(
            prob,
            model,
            finalized,
            events,
            last_frame,
            &scene,
            (limit, clip),
            searched,
        )
    };
    let blocked = split(model, finalized, events, &mut searched);
    let relabel = |model: &mut Model, finalized: &[Option<Finalized>]| {
        let (labels, motion) = (labels_of(prob, model), motion_of(finalized));
        let cross = CrossCosts::new(prob, model, &labels, &scene, &motion);
        relabel_vertices(prob, model, &labels, &scene, &cross, &motion, limit);
        settle(prob, model, &scene, &cross, limit);
    };
    relabel(model, finalized);
    // A split that found no slot may find one now: the relabel can leave a part smaller
    // than a split's side, no part the history refit fits. Such parts are dissolved into
    // the parts touching them, every part refitted, and the splits and the relabel run
    // once more (the arm at K=5, seed 3: the drop of the boom and a piece of the forearm
    // held the slot that the forearm, left with the hand, needed; the relabel gave the
    // drop to the boom and left 6 vertices).
    if blocked
        && dissolve_all(
            prob,
            model,
            &scene,
            &motion_of(finalized),
            limit,
            true,
            events,
            last_frame,
        )
    {
        refit(model, finalized, None);
        split(model, finalized, events, &mut searched);
        relabel(model, finalized);
    }
    if prob.stages.learn_parts {
        dissolve_all(
            prob,
            model,
            &scene,
            &motion_of(finalized),
            limit,
            false,
            events,
            last_frame,
        );
    }
    // With the coverage, the vertices blended between parts (with `every`, all those on a
    // boundary between parts) go sharply to the part that carries them best where what
    // they leave uncovered shows it ([`plan_boundaries`]).
    let settle_boundaries = |model: &mut Model, finalized: &[Option<Finalized>], every: bool| {
        let blend = blended_parts(&Spatial::compute(prob, model).beta, prob.k);
        let (retired, motion) = (model.retired.clone(), motion_of(finalized));
        move_through_evidence(prob, model, REDISTRIBUTE_MARGIN, |labels| {
            plan_boundaries(
                prob, labels, &blend, &retired, &scene, &motion, limit, every,
            )
        });
    };
    settle_boundaries(model, finalized, false);
    refit(model, finalized, None);
    // Last, every vertex on a boundary between parts, blended or not, and the motions stay:
    // the noisy cylinder kept a few vertices of the ring at a joint sharply on the wrong
    // side, 5–12 % off each in the last frames (through `synth` files at seed 2: worst
    // 0.59 %, 0.14 % now). Refitted after such a move, a part that lost 5 vertices went
    // 38 % off in one frame (the CesiumMan at seed 3, where the legs cross).
    settle_boundaries(model, finalized, true);
}

/// Gives the vertices of each part merged whole (`sets`) to the parts touching them that
/// take them ([`plan_redistribute`], under `motion`); returns which parts gave or took
/// vertices.
fn redistribute(
    prob: &Problem,
    model: &mut Model,
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    sets: &[Vec<usize>],
) -> Vec<bool> {
    let mut changed = vec![false; prob.k];
    for set in sets {
        let labels = labels_of(prob, model);
        let moves = plan_redistribute(prob, &labels, scene, motion, limit, set);
        for &(v, q) in &moves {
            changed[labels[v]] = true;
            changed[q] = true;
        }
        move_through_evidence(prob, model, REDISTRIBUTE_MARGIN, |_| moves);
    }
    changed
}

/// The history refit's splits ([`plan_history_split`]) into a free slot, or into one the
/// final merge's rule frees (`plan_history_merge`), until none is left or K splits were
/// made. Whether it stopped for want of a slot.
#[allow(clippy::too_many_arguments)]
fn split_over_history(
    prob: &Problem,
    model: &mut Model,
    finalized: &mut [Option<Finalized>],
    events: &mut Vec<PartEvent>,
    last_frame: usize,
    scene: &HistoryScene,
    (limit, clip): (Real, Real),
    searched: &mut SplitCache,
) -> bool {
    for _ in 0..prob.k {
        let labels = labels_of(prob, model);
        let motion = motion_of(finalized);
        let Some(plan) = plan_history_split(prob, model, &labels, scene, &motion, limit, searched)
        else {
            break;
        };
        let child = match (0..prob.k).find(|j| model.retired[*j]) {
            Some(j) => j,
            None => {
                let fit = HistoryFit::new(prob, model, &labels, &history_frames(finalized), clip);
                let Some((into, from)) = plan_history_merge(prob, model, &fit, limit) else {
                    return true;
                };
                merge(prob, model, into, from);
                events.push(PartEvent {
                    frame: last_frame,
                    part: from,
                    kind: PartEventKind::Merged { into },
                });
                if into == plan.part || from == plan.part {
                    continue;
                }
                from
            }
        };
        if !apply_history_split(
            prob,
            model,
            &plan,
            child,
            &mut final_motion(finalized),
            scene,
            limit,
        ) {
            break;
        }
        events.push(PartEvent {
            frame: last_frame,
            part: child,
            kind: PartEventKind::Split {
                from: plan.part,
                vertices: plan.leave.len(),
            },
        });
    }
    false
}

/// Dissolves parts as long as [`plan_dissolve`] finds one (with `small_only`, only the
/// parts smaller than a split's side), each a `Merged` event of the last frame. Whether
/// any part was dissolved.
#[allow(clippy::too_many_arguments)]
fn dissolve_all(
    prob: &Problem,
    model: &mut Model,
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    small_only: bool,
    events: &mut Vec<PartEvent>,
    last_frame: usize,
) -> bool {
    let mut any = false;
    while let Some(plan) = plan_dissolve(
        prob,
        model,
        &labels_of(prob, model),
        scene,
        motion,
        limit,
        small_only,
    ) {
        events.push(PartEvent {
            frame: last_frame,
            part: plan.part,
            kind: PartEventKind::Merged { into: plan.into },
        });
        dissolve(prob, model, plan);
        any = true;
    }
    any
}

/// Gives each of the dissolved part's vertices the part that `plan` moves it to, through
/// its motion evidence as [`move_through_evidence`] does, and retires the part.
fn dissolve(prob: &Problem, model: &mut Model, plan: Dissolve) {
    move_through_evidence(prob, model, SETTLE_MARGIN, |_| plan.moves);
    model.retire(plan.part);
}

/// How much more likely, in log, a vertex that [`settle_ambiguous`] or [`settle_strays`]
/// moves is made to be in its new part than in its old one.
const SETTLE_MARGIN: Real = 2.0;
/// The same for a vertex of a part merged whole that [`plan_redistribute`] gives to
/// another part: the merge had decided it whole, so β follows the redistribution
/// sharply. At [`SETTLE_MARGIN`] the old part kept about a tenth of β on the moved
/// vertices of the noisy cylinder's strip, and the blend of the two motions cost soft
/// error (`auto`, seed 2: 0.57 % against 0.39 %, the hard error 0.28 % either way).
const REDISTRIBUTE_MARGIN: Real = 5.0;

/// Moves each vertex that [`settle_ambiguous`] gives another part there, then each that
/// [`settle_strays`] gives another part on the labels that result
/// ([`move_through_evidence`]).
fn settle(
    prob: &Problem,
    model: &mut Model,
    scene: &HistoryScene,
    cross: &CrossCosts,
    limit: Real,
) {
    move_through_evidence(prob, model, SETTLE_MARGIN, |labels| {
        settle_ambiguous(prob, labels, scene, cross, limit)
    });
    // On the labels the settling left.
    move_through_evidence(prob, model, SETTLE_MARGIN, |labels| {
        settle_strays(prob, labels, cross)
    });
}

/// Gives each vertex the part `plan` (on the current labels, argmax β) moves it to,
/// through its motion evidence: the log ratio of β between its part and the new one, and
/// `margin` more.
fn move_through_evidence(
    prob: &Problem,
    model: &mut Model,
    margin: Real,
    plan: impl FnOnce(&[usize]) -> Vec<(usize, usize)>,
) {
    let k = prob.k;
    let spatial = Spatial::compute(prob, model);
    let labels: Vec<usize> = spatial.beta.chunks(k).map(argmax).collect();
    for (v, part) in plan(&labels) {
        let row = spatial.beta_row(v, k);
        let gap = row[labels[v]].ln() - row[part].max(Real::MIN_POSITIVE).ln();
        model.evidence[v * k + part] += gap + margin;
    }
}

/// Every final frame's transforms, copied.
fn motion_of(finalized: &[Option<Finalized>]) -> Vec<Vec<RigidTransform>> {
    finalized
        .iter()
        .flatten()
        .map(|f| f.transforms.clone())
        .collect()
}

/// Re-seeds (or retires) every part whose mass `N_k` collapsed in the last M-step.
#[allow(clippy::too_many_arguments)]
fn handle_dead_parts(
    prob: &Problem,
    model: &mut Model,
    spatial: &Spatial,
    window: &mut VecDeque<WindowFrame>,
    newest_gamma: &Gamma,
    mass: &[Real],
    rng: &mut ChaCha8Rng,
    events: &mut Vec<PartEvent>,
) -> Vec<(usize, usize)> {
    let k = prob.k;
    let mut reseeded = Vec::new();
    let frame_index = window.back().expect("window is not empty").index;
    let mut taken = Vec::new();
    for j in 0..k {
        if model.retired[j] || mass[j] > DEAD_MASS {
            continue;
        }
        let active = (0..k).filter(|i| !model.retired[*i]).count();
        if model.reseeds[j] >= MAX_RESEEDS && active > 1 {
            model.retire(j);
            events.push(PartEvent {
                frame: frame_index,
                part: j,
                kind: PartEventKind::Retired,
            });
        } else {
            // Parts re-seeded in the same step go to different places.
            let vertex = worst_fit_vertex(
                prob,
                window.back().expect("not empty"),
                newest_gamma,
                &taken,
            )
            .unwrap_or_else(|| rng.random_range(0..prob.x.len()));
            taken.push(vertex);
            let owner = {
                let row = spatial.beta_row(vertex, k);
                let mut masked = row.to_vec();
                masked[j] = Real::NEG_INFINITY;
                argmax(&masked)
            };
            let spread = (0.05 * prob.diag).powi(2);
            model.gauss[j] = SpatialGaussian::new(prob.x[vertex], Mat3::identity() * spread);
            model.log_pi[j] = (1.0 / k as Real).ln();
            model.sigma2[j] = model.sigma2[owner];
            for f in window.iter_mut() {
                f.transforms[j] = f.transforms[owner];
            }
            // It takes the owner's motion, so it takes the owner's motion evidence too.
            model.inherit(j, owner);
            model.reseeds[j] += 1;
            reseeded.push((j, owner));
            events.push(PartEvent {
                frame: frame_index,
                part: j,
                kind: PartEventKind::Reseeded { vertex },
            });
        }
        // Keep Σ π = 1 over the active parts.
        let norm = log_sum_exp(model.log_pi.iter().copied());
        model.log_pi.iter_mut().for_each(|l| *l -= norm);
    }
    reseeded
}

/// The most likely vertex of the inlier observation that the model explains worst:
/// the largest `(1 − γ(∅)) ‖O − E[model position]‖²` in the newest frame.
fn worst_fit_vertex(
    prob: &Problem,
    frame: &WindowFrame,
    gamma: &Gamma,
    taken: &[usize],
) -> Option<usize> {
    let rot = rotations(frame);
    let points = &prob.frames[frame.index].points;
    let mut worst: Option<(usize, Real)> = None;
    for (o, obs) in points.iter().enumerate() {
        let Some(expected) = gamma.expected_position(o, prob.x, &rot, &frame.transforms) else {
            continue;
        };
        let mut best = (0usize, Real::NEG_INFINITY);
        for ((v, _), g) in gamma.entries(o) {
            if g > best.1 {
                best = (v, g);
            }
        }
        if taken.contains(&best.0) {
            continue;
        }
        let score = (1.0 - gamma.outlier[o]) * (obs - expected).norm_squared();
        if worst.is_none_or(|(_, s)| score > s) {
            worst = Some((best.0, score));
        }
    }
    worst.map(|w| w.0)
}
