//! The refinement over the whole history ([`super::SolverParams::history_refit`]): once
//! every frame is final, each part's motion is re-estimated in every frame from its own
//! vertices, and a part whose vertices one motion carries badly away from the
//! observations in some run of frames is split in two, each side with its own motion in
//! every frame of the sequence.
//!
//! The online moves (`moves.rs`) see only the window: a part that moves apart from its
//! neighbour for a while (the dancer's head nodding) may be split there and merged back
//! when the two agree again, or never be split at all because its slot went to a fragment;
//! a part's motion in the early frames was fitted while β was still wrong. With every frame
//! final the whole sequence is the evidence. A fit is judged by each vertex's distance to
//! the frame's nearest observation under a motion, along the moved normal plus the excess
//! over the sample spacing (clipped): fair to every motion, where the online matches were
//! made by one, and blind to the sampling. Blind, too, to a part turning about its own axis
//! of symmetry: the dancer's pelvis, nearly round about the hip axis, fits its thigh's
//! motion as well as its own, so the two are not told apart here.

use kiddo::SquaredEuclidean;
use rayon::prelude::*;

use super::moves::{HISTORY_SPAN, TINY_PART, Targets, as_array, best_fit, divide};
use super::state::{Model, Problem};
use crate::geometry::{Real, RigidTransform};

/// The worst-fitted fraction of a part's vertices (by their summed distance over the
/// sequence) that starts the second motion.
const SEED_FRACTION: Real = 0.3;
/// Rounds of fitting the second motion and moving each vertex to the motion that
/// explains it better.
const ROUNDS: usize = 4;
/// ICP iterations per frame and start.
const ICP_ITERATIONS: usize = 5;
/// Vertices a side's ICP uses at most (evenly strided): a rigid fit needs a few hundred.
const FIT_VERTICES: usize = 400;
/// Each side of a split needs at least this many vertices, and twice [`TINY_PART`] of the
/// mesh (a small side fits its own motion to the samples: the dancer's foot in two).
const MIN_SIDE: usize = 20;

/// Every final frame's points, as the history refit reads them, their sample spacing and
/// the distance clip.
pub(crate) struct HistoryScene<'a> {
    frames: Vec<Targets<'a>>,
    /// Per frame, the median distance between an observation and its nearest other one:
    /// how far a vertex on the surface may be from the nearest observation.
    spacing: Vec<Real>,
    clip2: Real,
}

impl<'a> HistoryScene<'a> {
    /// `indices`: the final frames, in order; `clip`: beyond it a vertex is simply elsewhere.
    pub fn new(prob: &'a Problem, indices: &[usize], clip: Real) -> Self {
        let (frames, spacing) = indices
            .par_iter()
            .map(|&i| {
                let targets = Targets::new(&prob.frames[i].points);
                let spacing = targets.spacing();
                (targets, spacing)
            })
            .unzip();
        Self {
            frames,
            spacing,
            clip2: clip * clip,
        }
    }

    /// Per frame, each vertex's cost under the frame's motion: from its moved position to
    /// the frame's nearest observation, the squared distance along the moved normal plus
    /// the squared excess of the distance over the frame's spacing (clipped): a vertex on
    /// the observed surface costs next to nothing wherever the samples fall, one off it
    /// pays the distance. A frame without points costs 0. The normals are the problem's
    /// (computed when `history_refit` is on).
    fn costs(
        &self,
        prob: &Problem,
        vertices: &[usize],
        motion: &[RigidTransform],
    ) -> Vec<Vec<Real>> {
        self.frames
            .par_iter()
            .zip(&self.spacing)
            .zip(motion)
            .map(|((targets, &spacing), t)| {
                if targets.points.is_empty() {
                    return vec![0.0; vertices.len()];
                }
                let r = t.matrix();
                vertices
                    .iter()
                    .map(|&v| {
                        let p = r * prob.x[v] + t.translation;
                        let nn = targets.tree.nearest_one::<SquaredEuclidean>(&as_array(&p));
                        let d = targets.points[nn.item as usize] - p;
                        let along = (r * prob.normals[v]).dot(&d);
                        let off = (nn.distance.sqrt() - spacing).max(0.0);
                        (along * along + off * off).min(self.clip2)
                    })
                    .collect()
            })
            .collect()
    }

    /// The motion of `vertices` in every frame, from the first on: each frame starts from
    /// `parent`'s motion with the side's offset to it in the frame before kept, or from
    /// `parent`'s motion itself, refined by trimmed ICP onto the frame's points (the
    /// nearer start wins, as in the online refit).
    fn fit(
        &self,
        prob: &Problem,
        vertices: &[usize],
        parent: &[RigidTransform],
    ) -> Vec<RigidTransform> {
        let stride = vertices.len().div_ceil(FIT_VERTICES).max(1);
        let sample: Vec<usize> = vertices.iter().step_by(stride).copied().collect();
        let mut out = Vec::with_capacity(parent.len());
        let mut before: Option<(RigidTransform, RigidTransform)> = None;
        for (targets, tp) in self.frames.iter().zip(parent) {
            let offset = match before {
                Some((pp, sp)) => tp.compose(&pp.inverse()).compose(&sp),
                None => *tp,
            };
            let t = if targets.points.is_empty() {
                offset
            } else {
                best_fit(prob, &sample, targets, &[offset, *tp], ICP_ITERATIONS).unwrap_or(offset)
            };
            out.push(t);
            before = Some((*tp, t));
        }
        out
    }
}

/// Re-estimates every active part's motion over the whole sequence from its vertices
/// (`labels`), frame by frame as [`HistoryScene::fit`] does, and keeps, per frame, the
/// refit where its vertices cost less than under the motion they had.
pub(crate) fn refit_parts(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &mut [&mut Vec<RigidTransform>],
) {
    let parts: Vec<usize> = (0..prob.k).filter(|j| !model.retired[*j]).collect();
    let refits: Vec<(usize, Vec<Option<RigidTransform>>)> = parts
        .par_iter()
        .filter_map(|&part| {
            let vertices: Vec<usize> = (0..prob.x.len()).filter(|v| labels[*v] == part).collect();
            if vertices.len() < MIN_SIDE {
                return None;
            }
            let old: Vec<RigidTransform> = motion.iter().map(|m| m[part]).collect();
            let new = scene.fit(prob, &vertices, &old);
            let (c_old, c_new) = (
                scene.costs(prob, &vertices, &old),
                scene.costs(prob, &vertices, &new),
            );
            let better = new
                .iter()
                .zip(c_old.iter().zip(&c_new))
                .map(|(t, (a, b))| (b.iter().sum::<Real>() < a.iter().sum::<Real>()).then_some(*t))
                .collect();
            Some((part, better))
        })
        .collect();
    for (part, better) in refits {
        for (frame, t) in motion.iter_mut().zip(better) {
            if let Some(t) = t {
                frame[part] = t;
            }
        }
    }
}

/// A split over the whole history.
pub(crate) struct HistorySplit {
    /// The part split.
    pub part: usize,
    /// Vertices staying with `part`, with their summed cost under the kept motion and the
    /// new one.
    pub keep: Vec<(usize, Real, Real)>,
    /// Vertices going to the new part, likewise.
    pub leave: Vec<(usize, Real, Real)>,
    /// `part`'s motion in every final frame.
    pub kept_motion: Vec<RigidTransform>,
    /// The new part's motion in every final frame.
    pub left_motion: Vec<RigidTransform>,
    /// Summed squared distance the split removes.
    pub gain: Real,
}

/// The largest mean, over runs of [`HISTORY_SPAN`] consecutive frames, of `excess[f]`
/// per vertex (`n` vertices).
fn worst_run(excess: &[Real], n: usize) -> Real {
    let span = HISTORY_SPAN.clamp(1, excess.len().max(1));
    let mut worst: Real = 0.0;
    let mut sum = 0.0;
    for f in 0..excess.len() {
        sum += excess[f];
        if f >= span {
            sum -= excess[f - span];
        }
        if f + 1 >= span {
            worst = worst.max(sum / (span * n.max(1)) as Real);
        }
    }
    worst
}

/// The best split over the history (the largest gain) of any active part, if some
/// part's vertices split into two sides each of whose motions carries the other side's
/// vertices more than `limit` further from the observations (RMS over the side, in some
/// run of [`HISTORY_SPAN`] frames) than that side's own: the final merge
/// (`moves::plan_history_merge`) would not join them again. `labels`: each vertex's
/// part; `motion[f][k]`: part k's transform in final frame f.
pub(crate) fn plan_history_split(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
) -> Option<HistorySplit> {
    let min_side = MIN_SIDE.max((2.0 * TINY_PART * prob.x.len() as Real).ceil() as usize);
    let candidates: Vec<usize> = (0..prob.k).filter(|j| !model.retired[*j]).collect();
    // Each part's search is independent (and chained over frames inside): in parallel.
    let plans: Vec<HistorySplit> = candidates
        .par_iter()
        .filter_map(|&part| {
            let vertices: Vec<usize> = (0..prob.x.len()).filter(|v| labels[*v] == part).collect();
            if vertices.len() < 2 * min_side {
                return None;
            }
            let parent: Vec<RigidTransform> = motion.iter().map(|m| m[part]).collect();
            split_part(prob, scene, part, &vertices, &parent, min_side, limit)
        })
        .collect();
    plans
        .into_iter()
        .max_by(|a, b| a.gain.total_cmp(&b.gain).then(b.part.cmp(&a.part)))
}

/// Sums each vertex's costs over the frames.
fn totals(costs: &[Vec<Real>], n: usize) -> Vec<Real> {
    let mut t = vec![0.0; n];
    for frame in costs {
        for (s, c) in t.iter_mut().zip(frame) {
            *s += c;
        }
    }
    t
}

/// Two motions for part `part`'s vertices over the whole history (`parent`: the part's
/// motion in every frame), if both sides keep [`MIN_SIDE`] and each side's motion carries
/// the other side's vertices more than `limit` further from the observations than their
/// own, in some run of [`HISTORY_SPAN`] frames (RMS over the side).
fn split_part(
    prob: &Problem,
    scene: &HistoryScene,
    part: usize,
    vertices: &[usize],
    parent: &[RigidTransform],
    min_side: usize,
    limit: Real,
) -> Option<HistorySplit> {
    let n = vertices.len();
    let one = scene.costs(prob, vertices, parent);
    let one_total = totals(&one, n);
    let before: Real = one_total.iter().sum();
    // The vertices nearest to the worst-fitted one start the second motion: one region
    // (the worst-fitted vertices alone lie at both ends of a part that a compromise motion
    // carries, and the two ends make another compromise: the dancer's pelvis and thigh).
    let worst = (0..n).max_by(|a, b| one_total[*a].total_cmp(&one_total[*b]).then(b.cmp(a)))?;
    let centre = prob.x[vertices[worst]];
    let gap = |s: usize| (prob.x[vertices[s]] - centre).norm_squared();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|a, b| gap(*a).total_cmp(&gap(*b)).then(a.cmp(b)));
    let mut second = vec![false; n];
    for &s in &order[..((n as Real * SEED_FRACTION) as usize).max(min_side)] {
        second[s] = true;
    }
    let side = |second: &[bool], which: bool| -> Vec<usize> {
        (0..n)
            .filter(|s| second[*s] == which)
            .map(|s| vertices[s])
            .collect()
    };
    // Both motions fitted, every vertex to the one that explains it better, repeated.
    let (mut first_motion, mut first_cost, mut first_total);
    let (mut second_motion, mut second_cost, mut second_total);
    let mut round = 0;
    loop {
        round += 1;
        first_motion = scene.fit(prob, &side(&second, false), parent);
        first_cost = scene.costs(prob, vertices, &first_motion);
        first_total = totals(&first_cost, n);
        second_motion = scene.fit(prob, &side(&second, true), parent);
        second_cost = scene.costs(prob, vertices, &second_motion);
        second_total = totals(&second_cost, n);
        let next: Vec<bool> = (0..n).map(|s| second_total[s] < first_total[s]).collect();
        let changed = next != second;
        second = next;
        let m = second.iter().filter(|s| **s).count();
        if m < min_side || n - m < min_side {
            return None;
        }
        if !changed || round == ROUNDS {
            break;
        }
    }
    // Each side against the other's motion, run by run.
    let excess = |which: bool| -> Real {
        let per_frame: Vec<Real> = first_cost
            .iter()
            .zip(&second_cost)
            .map(|(a, b)| {
                (0..n)
                    .filter(|s| second[*s] == which)
                    .map(|s| if which { a[s] - b[s] } else { b[s] - a[s] })
                    .sum()
            })
            .collect();
        let m = second.iter().filter(|s| **s == which).count();
        worst_run(&per_frame, m)
    };
    let limit2 = limit * limit;
    if !(excess(true) > limit2 && excess(false) > limit2) {
        return None;
    }
    let after: Real = (0..n).map(|s| first_total[s].min(second_total[s])).sum();
    let (mut keep, mut leave) = (Vec::new(), Vec::new());
    for s in 0..n {
        let entry = (vertices[s], first_total[s], second_total[s]);
        if second[s] {
            leave.push(entry);
        } else {
            keep.push(entry);
        }
    }
    // The larger side keeps the part.
    if leave.len() > keep.len() {
        std::mem::swap(&mut keep, &mut leave);
        std::mem::swap(&mut first_motion, &mut second_motion);
        for e in keep.iter_mut().chain(leave.iter_mut()) {
            std::mem::swap(&mut e.1, &mut e.2);
        }
    }
    Some(HistorySplit {
        part,
        keep,
        leave,
        kept_motion: first_motion,
        left_motion: second_motion,
        gain: before - after,
    })
}

/// Applies a history split into the free slot `child`: [`divide`] by vertex count, and then
/// each side's vertices evidence against the other side's motion (the
/// summed clipped distances, on the evidence's scale) so that β follows the split; every
/// final frame gets both sides' motions. Returns `false`, changing nothing, when a side
/// has no proper Gaussian.
pub(crate) fn apply_history_split(
    prob: &Problem,
    model: &mut Model,
    plan: &HistorySplit,
    child: usize,
    motion: &mut [&mut Vec<RigidTransform>],
) -> bool {
    let parent = plan.part;
    let k = prob.k;
    let unit = |side: &[(usize, Real, Real)]| -> Vec<(usize, Real)> {
        side.iter().map(|(v, _, _)| (*v, 1.0)).collect()
    };
    if !divide(
        prob,
        model,
        parent,
        child,
        &unit(&plan.keep),
        &unit(&plan.leave),
    ) {
        return false;
    }
    let lambda = prob.params.motion_evidence.max(1.0);
    let s2 = (prob.params.evidence_scale * prob.diag)
        .powi(2)
        .max(model.largest_sigma2());
    for &(v, kept, left) in plan.keep.iter().chain(&plan.leave) {
        let row = &mut model.evidence[v * k..(v + 1) * k];
        row[parent] -= lambda * (kept - left).max(0.0) / (2.0 * s2);
        row[child] -= lambda * (left - kept).max(0.0) / (2.0 * s2);
    }
    for ((frame, kept), left) in motion
        .iter_mut()
        .zip(&plan.kept_motion)
        .zip(&plan.left_motion)
    {
        frame[parent] = *kept;
        frame[child] = *left;
    }
    true
}
