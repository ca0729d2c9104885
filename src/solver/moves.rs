//! Split and merge moves on the parts (issue 6, "learning the number of parts").
//!
//! The spatial mixture fixes the segmentation early, while nothing moves yet: two true
//! parts that move together in the first frames (an upper arm and its forearm) end up in
//! one learned part, and other learned parts end up as fragments of one true part. Once
//! the two start to move differently no single rigid motion explains that part, and EM
//! cannot repair it: no other part tracks the second motion.
//!
//! After every frame's EM, [`plan_split`] looks for the part whose observations the model
//! explains worst relative to the others (its RMS residual over the window at least
//! [`super::SolverParams::split_ratio`] times the median part's) and fits *two* rigid
//! motions to its pairs (a small k-means over motions, per vertex). If two motions explain
//! them far better than one, the part is split: the badly fitted side goes to a free part
//! slot — a retired part, or a part merged into another one it has always moved with
//! ([`plan_merge`]: the largest displacement between the two parts' motions over the
//! whole sequence so far stays within [`super::SolverParams::merge_distance`]).

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use rayon::prelude::*;

use super::estep::{Gamma, Spatial, argmax, rotations};
use super::history::Surface;
use super::procrustes::Moments;
use super::spatial::{SpatialGaussian, log_sum_exp, weighted_gaussian};
use super::state::{Model, Problem, WindowFrame};
use crate::geometry::{Mat3, Real, RigidTransform, Vec3};

/// Observation mass a part needs over the window before its residual is trusted.
const MIN_PART_MASS: Real = 20.0;
/// Vertices each side of a split needs.
const MIN_SPLIT_VERTICES: usize = 8;
/// Iterations of the two-motion fit.
const SPLIT_ITERATIONS: usize = 10;
/// Fraction of a part's vertices (the worst fitted) that start the second motion.
const SPLIT_SEED_FRACTION: Real = 0.3;
/// A split is made only when two motions leave at most this fraction of the one-motion
/// residual. Traced on the suite's surface captures, two motions fitted to a part that
/// moves rigidly still leave 0.8–0.95 of it (they chase the noise): the gate sits below.
const SPLIT_GAIN: Real = 0.7;
/// γ below which a pair is ignored by the two-motion fit.
const MIN_PAIR_GAMMA: Real = 1e-3;

/// The upper median (the element at `len / 2` in sorted order) of a non-empty list.
pub(crate) fn median_of(mut values: Vec<Real>) -> Real {
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, Real::total_cmp).1
}

/// `E_{X ~ N(μ, Σ)} ‖(R_a X + t_a) − (R_b X + t_b)‖²`: how far apart two motions carry a
/// part's region.
pub(crate) fn displacement2(a: &RigidTransform, b: &RigidTransform, g: &SpatialGaussian) -> Real {
    let dr = a.matrix() - b.matrix();
    let dm = dr * g.mean + a.translation - b.translation;
    dm.norm_squared() + (dr * g.covariance * dr.transpose()).trace()
}

/// Folds one frame's transforms into the running maxima `D[i·K + j]` (part j's region
/// carried by part i's motion instead of its own).
pub(crate) fn record_disagreement(
    prob: &Problem,
    model: &mut Model,
    transforms: &[RigidTransform],
) {
    let k = prob.k;
    let active = |j: usize| !model.retired[j];
    let pairs: Vec<(usize, usize)> = (0..k)
        .flat_map(|i| (0..k).map(move |j| (i, j)))
        .filter(|&(i, j)| i != j && active(i) && active(j))
        .collect();
    fold_disagreement(model, &pairs, transforms);
}

/// Folds one frame's transforms into `D[i·K + j]` for each pair `(i, j)`.
fn fold_disagreement(model: &mut Model, pairs: &[(usize, usize)], transforms: &[RigidTransform]) {
    let k = model.log_pi.len();
    for &(i, j) in pairs {
        let d = displacement2(&transforms[i], &transforms[j], &model.gauss[j]);
        let slot = &mut model.disagreement[i * k + j];
        *slot = slot.max(d);
    }
}

/// Recomputes, from the final frames' transforms, the disagreement of `parts` with every
/// other part (both directions): after a split, whose refitted history tells the two
/// sides apart where the inherited rows said they always agreed.
pub(crate) fn rerecord_disagreement<'h>(
    prob: &Problem,
    model: &mut Model,
    parts: &[usize],
    history: impl Iterator<Item = &'h [RigidTransform]>,
) {
    let k = prob.k;
    let pairs: Vec<(usize, usize)> = (0..k)
        .flat_map(|i| (0..k).map(move |j| (i, j)))
        .filter(|(i, j)| i != j && (parts.contains(i) || parts.contains(j)))
        .filter(|(i, j)| !model.retired[*i] && !model.retired[*j])
        .collect();
    for &(i, j) in &pairs {
        model.disagreement[i * k + j] = 0.0;
    }
    for transforms in history {
        fold_disagreement(model, &pairs, transforms);
    }
}

/// A part to split and how.
pub(crate) struct SplitPlan {
    /// The part split.
    pub part: usize,
    /// Vertices (with their γ mass over the window) staying with `part`.
    pub keep: Vec<(usize, Real)>,
    /// Vertices going to the new part.
    pub leave: Vec<(usize, Real)>,
    /// The new part's transform in every window frame.
    pub transforms: Vec<RigidTransform>,
    /// `part`'s refitted transform in every window frame.
    pub kept_transforms: Vec<RigidTransform>,
    /// What the split saves, in squared distance × observation mass: the γ-weighted
    /// squared residual over the window that the second motion removes. A birth's gain
    /// (observations called outliers that it explains) is not in the residual: each
    /// outlier it explains counts as one observation at the merge limit
    /// ([`super::SolverParams::merge_distance`]). (Counting each with its distance to the
    /// model before made fewer, more cautious births and tracked the dancer worse.)
    pub gain: Real,
}

/// The squared residual `d` of a pair on vertex `v` (the part's rotation `rot`) as the
/// split moves judge it: along the vertex's normal, times 3 to read as an isotropic 3-D
/// residual, where the mesh has normals. A surface sample lies up to half an edge from
/// every mixture point along the surface but only its noise off it, so the tangential
/// gap, the same for every part, would hide a part that one motion no longer fits.
fn split_residual2(prob: &Problem, rot: &Mat3, v: usize, d: &Vec3) -> Real {
    match prob.normals.get(v) {
        Some(n) if n.norm_squared() > 0.0 => 3.0 * d.dot(&(rot * n)).powi(2),
        _ => d.norm_squared(),
    }
}

/// One pair of the two-motion fit: vertex, observation, window frame, γ.
struct Pair {
    v: usize,
    o: Vec3,
    frame: usize,
    g: Real,
}

/// Finds the part, of those not `blocked`, that one rigid motion explains worst and, if
/// two motions explain it far better, how to split it. `gammas` are the window's last
/// γ-tables. The caller runs the moves only when `split_ratio` is on.
pub(crate) fn plan_split(
    prob: &Problem,
    model: &Model,
    window: &[WindowFrame],
    gammas: &[Gamma],
    blocked: &[bool],
) -> Option<SplitPlan> {
    let k = prob.k;
    let ratio = prob.params.split_ratio;
    // Residual and mass of every part over the window.
    let mut residual = vec![0.0; k];
    let mut mass = vec![0.0; k];
    for (frame, gamma) in window.iter().zip(gammas) {
        let rot = rotations(frame);
        let points = &prob.frames[frame.index].points;
        for (o, obs) in points.iter().enumerate() {
            for ((v, j), g) in gamma.entries(o) {
                let p = rot[j] * prob.x[v] + frame.transforms[j].translation;
                residual[j] += g * split_residual2(prob, &rot[j], v, &(obs - p));
                mass[j] += g;
            }
        }
    }
    let mut rms: Vec<(usize, Real)> = (0..k)
        .filter(|j| !model.retired[*j] && mass[*j] >= MIN_PART_MASS)
        .map(|j| (j, (residual[j] / (3.0 * mass[j])).sqrt()))
        .collect();
    if rms.len() < 2 {
        return None;
    }
    let median = median_of(rms.iter().map(|r| r.1).collect());
    // The residual must also stand out from the σ floor: exact data fits at the floor.
    let floor = 3.0 * prob.sigma2_floor().sqrt();
    rms.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let &(part, worst) = rms.iter().find(|r| !blocked[r.0])?;
    if !(worst > ratio * median.max(floor)) {
        return None;
    }
    two_motions(prob, window, gammas, part)
}

/// Fits two rigid motions to part `part`'s pairs over the window: each vertex goes with
/// the motion that explains its pairs better.
fn two_motions(
    prob: &Problem,
    window: &[WindowFrame],
    gammas: &[Gamma],
    part: usize,
) -> Option<SplitPlan> {
    let mut pairs = Vec::new();
    for (f, (frame, gamma)) in window.iter().zip(gammas).enumerate() {
        let points = &prob.frames[frame.index].points;
        for (o, obs) in points.iter().enumerate() {
            for ((v, j), g) in gamma.entries(o) {
                if j == part && g >= MIN_PAIR_GAMMA {
                    pairs.push(Pair {
                        v,
                        o: *obs,
                        frame: f,
                        g,
                    });
                }
            }
        }
    }
    // Vertices with pairs, in increasing order, and each pair's vertex slot.
    let mut vertices: Vec<usize> = pairs.iter().map(|p| p.v).collect();
    vertices.sort_unstable();
    vertices.dedup();
    if vertices.len() < 2 * MIN_SPLIT_VERTICES {
        return None;
    }
    let slot: Vec<usize> = pairs
        .iter()
        .map(|p| vertices.binary_search(&p.v).expect("listed"))
        .collect();
    // Each vertex's neighbours along the surface that have pairs too (their slots);
    // none without the surface graph.
    let ring: Vec<Vec<usize>> = Surface::of(prob).map_or_else(Vec::new, |surface| {
        vertices
            .iter()
            .map(|&v| {
                let mut r: Vec<usize> = surface
                    .around(v)
                    .filter_map(|u| vertices.binary_search(&u).ok())
                    .collect();
                r.sort_unstable();
                r.dedup();
                r
            })
            .collect()
    });
    let cost = |transforms: &[RigidTransform]| -> Vec<(Real, Real)> {
        let rot: Vec<Mat3> = transforms.iter().map(|t| t.matrix()).collect();
        let mut per_vertex = vec![(0.0, 0.0); vertices.len()];
        for (p, &s) in pairs.iter().zip(&slot) {
            let d = p.o - (rot[p.frame] * prob.x[p.v] + transforms[p.frame].translation);
            per_vertex[s].0 += p.g * split_residual2(prob, &rot[p.frame], p.v, &d);
            per_vertex[s].1 += p.g;
        }
        per_vertex
    };
    let current: Vec<RigidTransform> = window.iter().map(|f| f.transforms[part]).collect();
    let before = cost(&current);
    let total_before: Real = before.iter().map(|c| c.0).sum();
    if !(total_before > 0.0) {
        return None;
    }
    // The worst-fitted vertices (by mean residual) start the second motion.
    let mut order: Vec<usize> = (0..vertices.len()).collect();
    let mean = |c: &(Real, Real)| c.0 / c.1.max(Real::MIN_POSITIVE);
    order.sort_by(|a, b| {
        mean(&before[*b])
            .total_cmp(&mean(&before[*a]))
            .then(a.cmp(b))
    });
    let seeds = ((vertices.len() as Real * SPLIT_SEED_FRACTION) as usize).max(MIN_SPLIT_VERTICES);
    let mut second = vec![false; vertices.len()];
    for &s in &order[..seeds] {
        second[s] = true;
    }
    let fit = |side: bool, second: &[bool]| -> Option<Vec<RigidTransform>> {
        let mut moments: Vec<Moments> = window
            .iter()
            .map(|f| Moments::new(Vec3::zeros(), f.transforms[part].translation))
            .collect();
        for (p, &s) in pairs.iter().zip(&slot) {
            if second[s] == side {
                moments[p.frame].add(p.g, &prob.x[p.v], &p.o);
            }
        }
        // The newest frame must be fitted; older ones fall back on the part's motion.
        let newest = window.len() - 1;
        let mut out = Vec::with_capacity(window.len());
        for (f, m) in moments.iter().enumerate() {
            match m.solve(super::mstep::MIN_FIT_MASS) {
                Some(t) => out.push(t),
                None if f == newest => return None,
                None => out.push(current[f]),
            }
        }
        Some(out)
    };
    // Fit both motions, move every vertex to the one that explains it better, repeat.
    let (mut first_t, mut second_t, mut a, mut b);
    let mut iteration = 0;
    loop {
        first_t = fit(false, &second)?;
        second_t = fit(true, &second)?;
        a = cost(&first_t);
        b = cost(&second_t);
        // A vertex goes with the motion that explains it and its neighbours better: one
        // vertex's few pairs alone pick whichever motion chases their noise.
        let next: Vec<bool> = (0..vertices.len())
            .map(|s| {
                let around = ring.get(s).map_or(&[][..], Vec::as_slice);
                let (mut x, mut y) = (a[s].0, b[s].0);
                for &u in around {
                    x += a[u].0;
                    y += b[u].0;
                }
                y < x
            })
            .collect();
        let changed = next != second;
        second = next;
        let n2 = second.iter().filter(|s| **s).count();
        if n2 < MIN_SPLIT_VERTICES || vertices.len() - n2 < MIN_SPLIT_VERTICES {
            return None;
        }
        iteration += 1;
        if !changed || iteration == SPLIT_ITERATIONS {
            break;
        }
    }
    let total_after: Real = (0..vertices.len())
        .map(|s| if second[s] { b[s].0 } else { a[s].0 })
        .sum();
    if !(total_after < SPLIT_GAIN * total_before) {
        return None;
    }
    let mut keep = Vec::new();
    let mut leave = Vec::new();
    for (s, &v) in vertices.iter().enumerate() {
        if second[s] {
            leave.push((v, b[s].1));
        } else {
            keep.push((v, a[s].1));
        }
    }
    // The larger side keeps the part (and its history).
    if leave.len() > keep.len() {
        std::mem::swap(&mut keep, &mut leave);
        std::mem::swap(&mut first_t, &mut second_t);
    }
    Some(SplitPlan {
        part,
        keep,
        leave,
        transforms: second_t,
        kept_transforms: first_t,
        gain: total_before - total_after,
    })
}

/// Each part's observation mass `Σ γ` over the window's γ-tables.
fn part_mass(gammas: &[Gamma], k: usize) -> Vec<Real> {
    let mut mass = vec![0.0; k];
    for gamma in gammas {
        for o in 0..gamma.count.len() {
            for ((_, j), g) in gamma.entries(o) {
                mass[j] += g;
            }
        }
    }
    mass
}

/// The largest of `past` and, in every window frame, [`displacement2`] of part `from`'s
/// region carried by `into`'s motion instead of its own.
fn in_window(model: &Model, window: &[WindowFrame], into: usize, from: usize, past: Real) -> Real {
    window.iter().fold(past, |d, f| {
        d.max(displacement2(
            &f.transforms[into],
            &f.transforms[from],
            &model.gauss[from],
        ))
    })
}

/// The pair `(into, from)` of active parts whose motions stayed closest over the sequence
/// so far and the window (part `from`'s region carried by `into`'s motion), if within
/// [`super::SolverParams::merge_distance`] and if the merge costs less than `plan` saves:
/// the cost is `from`'s observation mass over the window times that largest mean squared
/// displacement, what `from`'s observations would have cost under `into`'s motion in the
/// frame where the two differed most. (A part spinning about its own axis moves its
/// region little, but its many observations make merging it expensive.) The part `plan`
/// splits takes part in neither role, nor does a part `blocked` marks (one split moments
/// ago: merging it back would undo the split).
pub(crate) fn plan_merge(
    prob: &Problem,
    model: &Model,
    window: &[WindowFrame],
    gammas: &[Gamma],
    plan: &SplitPlan,
    blocked: &[bool],
) -> Option<(usize, usize)> {
    let k = prob.k;
    let exclude = plan.part;
    let limit2 = (prob.params.merge_distance * prob.diag).powi(2);
    let mass = part_mass(gammas, k);
    let mut best: Option<(Real, Real, usize, usize)> = None;
    for from in 0..k {
        if from == exclude || model.retired[from] || blocked[from] {
            continue;
        }
        for into in 0..k {
            if into == from || into == exclude || model.retired[into] || blocked[into] {
                continue;
            }
            let d = in_window(
                model,
                window,
                into,
                from,
                model.disagreement[into * k + from],
            );
            let cost = mass[from] * d;
            if d > limit2 || !(cost < plan.gain) {
                continue;
            }
            // The cheapest first.
            let key = (cost, model.log_pi[from]);
            if best.is_none_or(|b| key.0 < b.0 || (key.0 == b.0 && key.1 < b.1)) {
                best = Some((key.0, key.1, into, from));
            }
        }
    }
    best.map(|b| (b.2, b.3))
}

/// Frames a sequence must have run before parts may merge for agreeing (with `"clusters": "auto"`).
/// 10 merged the cylinder's parts across the joint before its bend showed (frames 12–19
/// then 1.4 % off); the final merge over the whole history catches what is left.
const AGREE_MIN_FRAMES: usize = 20;
/// Two parts agree when their motions stay within this many σ of each other...
const AGREE_SIGMAS: Real = 3.0;
/// ...or within this fraction of the diagonal, whichever is larger.
const AGREE_DISTANCE: Real = 0.02;
/// Agreement only counts once some pair of parts has moved this many times further apart.
const AGREE_CONTRAST: Real = 10.0;

/// With [`super::state::Stages::learn_parts`]: the pair `(into, from)` of active parts whose
/// motions agreed within the noise over the frames so far and the window (the mean over
/// the past frames, and the largest in the window, of the mean squared displacement of
/// `from`'s region within `max(3σ, 2 % of the diagonal)`²; 1 % left the dancer with 21
/// of 26 parts, 0.5 % and the running maximum instead of the mean with 24),
/// once the sequence is at least 20 frames long and some pair of parts has moved ten
/// times further apart than that (agreement is not evidence while nothing moves). The
/// cheapest by observation mass × displacement. A part that agrees now and moves apart
/// later is split off again by the split and birth moves.
pub(crate) fn plan_agreeing_merge(
    prob: &Problem,
    model: &Model,
    window: &[WindowFrame],
    gammas: &[Gamma],
    blocked: &[bool],
    frames_seen: usize,
) -> Option<(usize, usize)> {
    if frames_seen < AGREE_MIN_FRAMES {
        return None;
    }
    let k = prob.k;
    let active = |j: usize| !model.retired[j] && !blocked[j];
    let sigma2 = model.largest_sigma2();
    let limit2 = (AGREE_SIGMAS * AGREE_SIGMAS * sigma2).max((AGREE_DISTANCE * prob.diag).powi(2));
    let mut widest: Real = 0.0;
    for i in 0..k {
        for j in 0..k {
            if i != j && !model.retired[i] && !model.retired[j] {
                widest = widest.max(model.disagreement[i * k + j]);
            }
        }
    }
    if widest < AGREE_CONTRAST * AGREE_CONTRAST * limit2 {
        return None;
    }
    let mass = part_mass(gammas, k);
    let mut best: Option<(Real, usize, usize)> = None;
    for from in (0..k).filter(|j| active(*j)) {
        for into in (0..k).filter(|j| *j != from && active(*j)) {
            let past = model.disagreement[into * k + from];
            let d = in_window(model, window, into, from, past);
            let cost = mass[from] * d;
            if d <= limit2 && best.is_none_or(|b| cost < b.0) {
                best = Some((cost, into, from));
            }
        }
    }
    best.map(|b| (b.1, b.2))
}

/// Merges part `from` into part `into`: π adds up, the Gaussian is moment-matched, each
/// vertex keeps the better of the two parts' motion evidence. `from` is retired.
pub(crate) fn merge(prob: &Problem, model: &mut Model, into: usize, from: usize) {
    let k = prob.k;
    let (wa, wb) = (model.log_pi[into].exp(), model.log_pi[from].exp());
    let (ga, gb) = (&model.gauss[into], &model.gauss[from]);
    let w = wa + wb;
    let mean = (wa * ga.mean + wb * gb.mean) / w;
    let spread = |g: &SpatialGaussian| -> Mat3 {
        let d = g.mean - mean;
        g.covariance + d * d.transpose()
    };
    let cov = (wa * spread(ga) + wb * spread(gb)) / w;
    model.gauss[into] = SpatialGaussian::new(mean, cov);
    model.log_pi[into] = log_sum_exp([model.log_pi[into], model.log_pi[from]].into_iter());
    for row in model.evidence.chunks_mut(k) {
        row[into] = row[into].max(row[from]);
    }
    for x in 0..k {
        let d = &mut model.disagreement;
        d[into * k + x] = d[into * k + x].max(d[from * k + x]);
        d[x * k + into] = d[x * k + into].max(d[x * k + from]);
    }
    model.retire(from);
}

/// Divides `parent`'s region between `parent`, which keeps the vertices of `keep`, and the
/// free (retired) slot `child`, which takes those of `leave` (vertices with their weights):
/// both get the Gaussian of their vertices and a share of π by weight; the child takes the
/// parent's σ, motion evidence and disagreements. Returns `false`, changing nothing, when a
/// side has no proper Gaussian.
pub(crate) fn divide(
    prob: &Problem,
    model: &mut Model,
    parent: usize,
    child: usize,
    keep: &[(usize, Real)],
    leave: &[(usize, Real)],
) -> bool {
    let gaussian = |side: &[(usize, Real)]| {
        let points: Vec<Vec3> = side.iter().map(|(v, _)| prob.x[*v]).collect();
        let weights: Vec<Real> = side.iter().map(|(_, w)| *w).collect();
        weighted_gaussian(&points, &weights, prob.ridge2()).map(|(m, c)| SpatialGaussian::new(m, c))
    };
    let (Some(kept), Some(left)) = (gaussian(keep), gaussian(leave)) else {
        return false;
    };
    let mass = |side: &[(usize, Real)]| side.iter().map(|(_, w)| *w).sum::<Real>();
    let (mk, ml) = (mass(keep), mass(leave));
    let log_pi = model.log_pi[parent];
    model.log_pi[parent] = log_pi + (mk / (mk + ml)).ln();
    model.log_pi[child] = log_pi + (ml / (mk + ml)).ln();
    model.gauss[parent] = kept;
    model.gauss[child] = left;
    model.sigma2[child] = model.sigma2[parent];
    model.retired[child] = false;
    model.inherit(child, parent);
    true
}

/// Applies a split into the free (retired) slot `child` ([`divide`], by the vertices'
/// γ mass over the window); the child gets its own fitted transforms in the window.
/// Returns `false`, changing nothing, when a side has no proper Gaussian.
pub(crate) fn split(
    prob: &Problem,
    model: &mut Model,
    window: &mut [WindowFrame],
    plan: &SplitPlan,
    child: usize,
) -> bool {
    let parent = plan.part;
    if !divide(prob, model, parent, child, &plan.keep, &plan.leave) {
        return false;
    }
    // The two-motion fit pairs observations with vertices as the one motion did, which
    // can be far off for the side it misplaced: each side's motion is also registered on
    // the frame's points from the one motion, and the nearer fit is kept.
    let vertices =
        |side: &[(usize, Real)]| -> Vec<usize> { side.iter().map(|(v, _)| *v).collect() };
    let (kept_v, left_v) = (vertices(&plan.keep), vertices(&plan.leave));
    for (f, frame) in window.iter_mut().enumerate() {
        let points = Targets::new(&prob.frames[frame.index].points);
        let one = frame.transforms[parent];
        let (kept, left) = (plan.kept_transforms[f], plan.transforms[f]);
        let fit = |vertices: &[usize], start: RigidTransform| {
            best_fit(prob, vertices, &points, &[start, one], REFIT_ITERATIONS).unwrap_or(start)
        };
        frame.transforms[parent] = fit(&kept_v, kept);
        frame.transforms[child] = fit(&left_v, left);
    }
    true
}

/// Observations the newest frame calls outliers needed before a birth is tried.
const MIN_BIRTH_POINTS: usize = 20;
/// A vertex is missing when its moved position is further from every observation than
/// this multiple of the median vertex's distance; a vertex goes to a part born of
/// outliers only if the new motion brings it within that distance of an observation.
const BIRTH_GAP: Real = 4.0;
/// Vertices a newborn part needs.
const MIN_BIRTH_VERTICES: usize = 20;
/// Registration iterations of a birth.
const BIRTH_ITERATIONS: usize = 30;
/// A birth is accepted when the registered missing vertices (outliers) lie, in the
/// median, within this multiple of the median vertex's distance from the outliers (the
/// part's vertices).
const BIRTH_FIT: Real = 2.0;

/// Trimmed ICP of `vertices` onto `targets` from `start`: each vertex is matched to its
/// nearest target, matches beyond twice the median distance are dropped, and the rigid
/// transform of the rest is solved, `iterations` times. Returns the transform and the
/// median match distance under it; `None` when there is nothing to fit.
pub(crate) fn trimmed_icp(
    prob: &Problem,
    vertices: &[usize],
    targets: &Targets,
    start: RigidTransform,
    iterations: usize,
) -> Option<(RigidTransform, Real)> {
    let Targets {
        points: targets,
        tree,
    } = targets;
    if vertices.is_empty() || targets.is_empty() {
        return None;
    }
    let mut t = start;
    let mut median = Real::INFINITY;
    for i in 0..=iterations {
        let r = t.matrix();
        let matches: Vec<(usize, usize, Real)> = vertices
            .iter()
            .map(|&v| {
                let p = r * prob.x[v] + t.translation;
                let nn = tree.nearest_one::<SquaredEuclidean>(&as_array(&p));
                (v, nn.item as usize, nn.distance)
            })
            .collect();
        let median2 = median_of(matches.iter().map(|m| m.2).collect());
        median = median2.sqrt();
        if i == iterations {
            break;
        }
        let trim = 4.0 * median2;
        let mut m = Moments::new(Vec3::zeros(), t.translation);
        for (v, o, d2) in &matches {
            if *d2 <= trim {
                m.add(1.0, &prob.x[*v], &targets[*o]);
            }
        }
        t = m.solve(super::mstep::MIN_FIT_MASS)?;
    }
    Some((t, median))
}

/// ICP iterations of a refit of one side of a split in one frame.
const REFIT_ITERATIONS: usize = 10;

/// The best of trimmed ICP from each of `starts`: the one whose vertices end up nearest
/// to `points` in the median. A later start must be clearly nearer (by a fifth) to win:
/// on a regular surface a fit slid by one sample spacing matches as well as the right
/// one, and the starts come in order of preference.
pub(crate) fn best_fit(
    prob: &Problem,
    vertices: &[usize],
    points: &Targets,
    starts: &[RigidTransform],
    iterations: usize,
) -> Option<RigidTransform> {
    let tolerance = 1e-9 * prob.diag;
    let mut best: Option<(RigidTransform, Real)> = None;
    for (i, s) in starts.iter().enumerate() {
        // A start the same as an earlier one would end the same, and lose to it.
        if starts[..i].contains(s) {
            continue;
        }
        if let Some((t, d)) = trimmed_icp(prob, vertices, points, *s, iterations) {
            if best.is_none_or(|(_, b)| d + tolerance < 0.8 * b) {
                best = Some((t, d));
            }
        }
    }
    best.map(|(t, _)| t)
}

/// Re-estimates both sides of a split in the frames already final, newest first. Before
/// the split they were carried by one motion, a compromise; the observations of those
/// frames are still there. `sides` are `(part, its vertices, its transform in the frame
/// after the first one `history` yields)`; `history` yields `(frame index, transforms)`
/// from the frame before the window's oldest backwards, with `compromise`'s transform the
/// one motion both sides had (for `compromise` itself, as it was before the split). In
/// each frame a side starts from the compromise motion with its offset to it in the next
/// frame kept (`T_c^t (T_c^{t+1})⁻¹ T^{t+1}`), or from the compromise itself, refined by
/// trimmed ICP of its vertices onto the frame's points; the start that ends nearer to the
/// points (in the median) wins.
pub(crate) fn refit_history<'h>(
    prob: &Problem,
    compromise: (usize, RigidTransform),
    sides: [(usize, &[usize], RigidTransform); 2],
    history: impl Iterator<Item = (usize, &'h mut Vec<RigidTransform>)>,
) {
    let (owner, mut next_compromise) = compromise;
    let mut next = sides.map(|s| s.2);
    for (index, transforms) in history {
        let points = Targets::new(&prob.frames[index].points);
        let compromise_t = transforms[owner];
        for ((part, vertices, _), next_t) in sides.iter().zip(next.iter_mut()) {
            let offset = next_t.moved_with(&next_compromise, &compromise_t);
            let t = best_fit(
                prob,
                vertices,
                &points,
                &[offset, compromise_t],
                REFIT_ITERATIONS,
            )
            .unwrap_or(compromise_t);
            transforms[*part] = t;
            *next_t = t;
        }
        next_compromise = compromise_t;
    }
}

/// A k-d tree over points. Leaves of 16: its nearest-one queries (the ICP, the history
/// passes) scan half the points of the default 32, for the same answers; the dancer bench
/// ran about a fifth faster.
pub(crate) type PointTree = ImmutableKdTree<Real, u32, 3, 16>;

/// Points to register onto, with their k-d tree.
pub(crate) struct Targets<'a> {
    pub points: &'a [Vec3],
    pub tree: PointTree,
}

impl<'a> Targets<'a> {
    pub fn new(points: &'a [Vec3]) -> Self {
        Self {
            points,
            tree: point_tree(points.iter().copied()),
        }
    }

    /// The median distance between a point and its nearest other one (0 for fewer than
    /// two points): how far a vertex on the sampled surface may be from every point.
    pub fn spacing(&self) -> Real {
        let two = std::num::NonZero::new(2).expect("2 is not 0");
        let gaps: Vec<Real> = self
            .points
            .iter()
            .filter_map(|p| {
                let nn = self.tree.nearest_n::<SquaredEuclidean>(&as_array(p), two);
                nn.get(1).map(|n| n.distance.sqrt())
            })
            .collect();
        if gaps.is_empty() {
            0.0
        } else {
            median_of(gaps)
        }
    }
}

pub(crate) fn as_array(p: &Vec3) -> [Real; 3] {
    [p.x, p.y, p.z]
}

fn point_tree(points: impl Iterator<Item = Vec3>) -> PointTree {
    let arr: Vec<[Real; 3]> = points.map(|p| as_array(&p)).collect();
    PointTree::new_from_slice(&arr)
}

/// What both births read from the newest frame, computed once for the two: the
/// observations it calls outliers, each vertex's most likely part, where that part carries
/// the vertex, that position's distance to the nearest observation, and the median of
/// those distances (the vertex spacing as the frame samples it).
pub(crate) struct BirthScene<'a> {
    frame: &'a WindowFrame,
    outliers: Vec<Vec3>,
    beta_best: Vec<usize>,
    moved: Vec<Vec3>,
    gap: Vec<Real>,
    spacing: Real,
    observations: PointTree,
}

impl<'a> BirthScene<'a> {
    /// `None` when the newest frame has too few outliers for a birth.
    pub fn new(
        prob: &Problem,
        model: &Model,
        window: &'a [WindowFrame],
        gammas: &[Gamma],
    ) -> Option<Self> {
        let frame = window.last()?;
        let gamma = gammas.last()?;
        let points = &prob.frames[frame.index].points;
        let outliers: Vec<Vec3> = points
            .iter()
            .zip(&gamma.outlier)
            .filter(|(_, g)| **g > 0.5)
            .map(|(p, _)| *p)
            .collect();
        if outliers.len() < MIN_BIRTH_POINTS {
            return None;
        }
        let beta_best: Vec<usize> = Spatial::compute(prob, model)
            .beta
            .chunks(prob.k)
            .map(argmax)
            .collect();
        let rot = rotations(frame);
        let moved: Vec<Vec3> = (0..prob.x.len())
            .map(|v| rot[beta_best[v]] * prob.x[v] + frame.transforms[beta_best[v]].translation)
            .collect();
        let observations = point_tree(points.iter().copied());
        let mut scene = Self {
            frame,
            outliers,
            beta_best,
            moved,
            gap: Vec::new(),
            spacing: 0.0,
            observations,
        };
        scene.gap = scene
            .moved
            .iter()
            .map(|p| scene.nearest_observation(p))
            .collect();
        scene.spacing = median_of(scene.gap.clone()).max(prob.sigma2_floor().sqrt());
        Some(scene)
    }

    fn nearest_observation(&self, p: &Vec3) -> Real {
        self.observations
            .nearest_one::<SquaredEuclidean>(&as_array(p))
            .distance
            .sqrt()
    }

    /// The plan of a birth of `leave` from `part` with motion `t` in the newest frame.
    fn plan(
        &self,
        window: &[WindowFrame],
        part: usize,
        (keep, leave): (Vec<usize>, Vec<usize>),
        t: RigidTransform,
        gain: Real,
    ) -> SplitPlan {
        let kept: Vec<RigidTransform> = window.iter().map(|f| f.transforms[part]).collect();
        let mut transforms = kept.clone();
        *transforms.last_mut().expect("window is not empty") = t;
        let weighted = |side: Vec<usize>| side.into_iter().map(|v| (v, 1.0)).collect();
        SplitPlan {
            part,
            keep: weighted(keep),
            leave: weighted(leave),
            gain,
            transforms,
            kept_transforms: kept,
        }
    }
}

/// Birth by missing vertices: a part that sheds a region the newest frame no longer sees
/// where the part carries it, while observations it cannot explain (called outliers)
/// appear nearby: an upper arm and forearm learned as one part, once the elbow bends. The
/// missing vertices are registered rigidly onto the outlier observations (trimmed ICP from
/// the part's own motion); if that explains them, the region becomes a new part.
pub(crate) fn plan_birth_missing(
    prob: &Problem,
    model: &Model,
    window: &[WindowFrame],
    scene: &BirthScene,
) -> Option<SplitPlan> {
    let far = |v: usize| scene.gap[v] > BIRTH_GAP * scene.spacing;
    let mut missing_per_part = vec![0usize; prob.k];
    for v in (0..prob.x.len()).filter(|v| far(*v)) {
        missing_per_part[scene.beta_best[v]] += 1;
    }
    let part = (0..prob.k).filter(|j| !model.retired[*j]).max_by(|a, b| {
        missing_per_part[*a]
            .cmp(&missing_per_part[*b])
            .then(b.cmp(a))
    })?;
    let (missing, rest): (Vec<usize>, Vec<usize>) = (0..prob.x.len())
        .filter(|v| scene.beta_best[*v] == part)
        .partition(|v| far(*v));
    if missing.len() < MIN_BIRTH_VERTICES || rest.len() < MIN_SPLIT_VERTICES {
        return None;
    }
    // Trimmed ICP of the missing vertices onto the outliers, from the part's motion.
    let (t, median) = trimmed_icp(
        prob,
        &missing,
        &Targets::new(&scene.outliers),
        scene.frame.transforms[part],
        BIRTH_ITERATIONS,
    )?;
    if !(median <= BIRTH_FIT * scene.spacing) {
        return None;
    }
    let gain = missing.len() as Real * (prob.params.merge_distance * prob.diag).powi(2);
    Some(scene.plan(window, part, (rest, missing), t, gain))
}

/// Birth by outliers, when [`plan_birth_missing`] finds no missing region (on exact data a
/// compromise part can stay near enough to every observation): a part that carries a
/// region where the newest frame has observations it calls outliers nearby. The outliers
/// are registered rigidly onto the part's vertices (trimmed ICP from the part's own
/// motion, each outlier matched to its nearest vertex: the outliers see only the region
/// that moved away, so the data is matched to the model, not the other way round). If that
/// explains them, the part's vertices that the registered motion brings nearer to the
/// frame's observations than the part's own motion does become a new part.
pub(crate) fn plan_birth_outliers(
    prob: &Problem,
    model: &Model,
    window: &[WindowFrame],
    scene: &BirthScene,
) -> Option<SplitPlan> {
    let outliers = &scene.outliers;
    // The part whose vertices are nearest to most outliers.
    let vertex_tree = point_tree(scene.moved.iter().copied());
    let mut near_part = vec![0usize; prob.k];
    for o in outliers {
        let v = vertex_tree
            .nearest_one::<SquaredEuclidean>(&as_array(o))
            .item as usize;
        near_part[scene.beta_best[v]] += 1;
    }
    let part = (0..prob.k)
        .filter(|j| !model.retired[*j])
        .max_by(|a, b| near_part[*a].cmp(&near_part[*b]).then(b.cmp(a)))?;
    let region: Vec<usize> = (0..prob.x.len())
        .filter(|v| scene.beta_best[*v] == part)
        .collect();
    if near_part[part] < MIN_BIRTH_POINTS || region.len() < MIN_BIRTH_VERTICES + MIN_SPLIT_VERTICES
    {
        return None;
    }
    // Trimmed ICP of the outliers onto the part's vertices, from the part's motion; the
    // last pass only measures each outlier's distance under the final motion.
    let mut t = scene.frame.transforms[part];
    let mut distance2 = Vec::new();
    for i in 0..=BIRTH_ITERATIONS {
        let r = t.matrix();
        let region_tree = point_tree(region.iter().map(|v| r * prob.x[*v] + t.translation));
        let matches: Vec<(usize, Real)> = outliers
            .iter()
            .map(|p| {
                let nn = region_tree.nearest_one::<SquaredEuclidean>(&as_array(p));
                (region[nn.item as usize], nn.distance)
            })
            .collect();
        distance2 = matches.iter().map(|m| m.1).collect();
        if i == BIRTH_ITERATIONS {
            break;
        }
        let median2 = median_of(distance2.clone());
        let mut m = Moments::new(Vec3::zeros(), t.translation);
        for ((v, d2), o) in matches.iter().zip(outliers) {
            if *d2 <= 4.0 * median2 {
                m.add(1.0, &prob.x[*v], o);
            }
        }
        t = m.solve(super::mstep::MIN_FIT_MASS)?;
    }
    let reach = BIRTH_FIT * scene.spacing;
    if !(median_of(distance2.clone()).sqrt() <= reach) {
        return None;
    }
    // The vertices the new motion places better, and near an observation.
    let rt = t.matrix();
    let (leave, keep): (Vec<usize>, Vec<usize>) = region.iter().partition(|v| {
        let there = scene.nearest_observation(&(rt * prob.x[**v] + t.translation));
        there < scene.gap[**v] && there <= BIRTH_GAP * scene.spacing
    });
    if leave.len() < MIN_BIRTH_VERTICES || keep.len() < MIN_SPLIT_VERTICES {
        return None;
    }
    let explained = distance2.iter().filter(|d2| d2.sqrt() <= reach).count();
    let gain = explained as Real * (prob.params.merge_distance * prob.diag).powi(2);
    Some(scene.plan(window, part, (keep, leave), t, gain))
}

/// Final merge (with `"clusters": "auto"`): runs of this many consecutive frames are compared.
pub(crate) const HISTORY_SPAN: usize = 10;
/// ... and two parts are one when either's motion carries the other's vertices as close
/// to the nearest observations, within this fraction of the diagonal (RMS excess), in
/// every run...
const HISTORY_DISTANCE: Real = 0.01;
/// ... and as close to the observations matched to them, within this many times that.
/// Nearest observations alone are blind to motion along the surface: the robot arm's
/// column turning about its own axis (1.0 % near, 4.3 % matched) and the dancer's thigh
/// (0.8 % near, 2.7 % matched) passed; the fragments that should merge stay under 2 %.
const HISTORY_MATCHED: Real = 2.0;
/// Within this fraction of that limit by the nearest observations, the matched ones do not
/// count: two pieces of a part symmetric about an axis may turn about it differently, which
/// the data cannot see (the cylinder's top in two pieces: 0.0 % near, 2.4 % matched).
const HISTORY_CLEAR: Real = 0.5;
/// A part with fewer vertices than this fraction of the mesh is too small to tell from
/// its neighbour (a few vertices fit any motion nearby): it joins the part that explains
/// its vertices best.
pub(crate) const TINY_PART: Real = 0.005;

/// One final frame, as the final merge reads it.
pub(crate) struct HistoryFrame<'a> {
    pub index: usize,
    pub transforms: &'a [RigidTransform],
    /// Each observation's most likely vertex.
    pub matches: &'a [Option<u32>],
    pub outlier_probability: &'a [Real],
}

/// Per frame, squared distances of each part's vertices under every part's motion:
/// `sum[f][from · K + into]` over what `from` holds, `count[f][from]` its weight.
struct ExcessTable {
    sum: Vec<Vec<Real>>,
    count: Vec<Vec<Real>>,
}

impl ExcessTable {
    /// The largest, over every run of `span` consecutive frames, of the mean squared
    /// distance that `from`'s vertices gain when `into`'s motion carries them instead of
    /// their own.
    fn worst_excess(&self, k: usize, from: usize, into: usize, span: usize) -> Real {
        let span = span.clamp(1, self.sum.len().max(1));
        let excess = |f: usize| self.sum[f][from * k + into] - self.sum[f][from * k + from];
        let (mut worst, mut e, mut n): (Real, Real, Real) = (0.0, 0.0, 0.0);
        for f in 0..self.sum.len() {
            e += excess(f);
            n += self.count[f][from];
            if f >= span {
                e -= excess(f - span);
                n -= self.count[f - span][from];
            }
            if f + 1 >= span && n > 0.0 {
                worst = worst.max(e / n);
            }
        }
        worst.max(0.0)
    }

    fn merge(&mut self, k: usize, into: usize, from: usize) {
        for (sum, count) in self.sum.iter_mut().zip(&mut self.count) {
            for x in 0..k {
                sum[into * k + x] += sum[from * k + x];
                sum[from * k + x] = 0.0;
            }
            count[into] += count[from];
            count[from] = 0.0;
        }
    }
}

/// The final merge's distance limit: [`HISTORY_DISTANCE`] of the diagonal, or
/// [`AGREE_SIGMAS`] σ when the noise is larger.
pub(crate) fn history_limit(prob: &Problem, model: &Model) -> Real {
    (HISTORY_DISTANCE * prob.diag).max(AGREE_SIGMAS * model.largest_sigma2().sqrt())
}

/// How well each part's motion explains every part's vertices over the whole sequence,
/// for the final merge of [`super::state::Stages::learn_parts`], two ways: each vertex's
/// distance to the nearest observation of the frame (clipped), and each observation's
/// distance to the vertex it was matched to, weighted by its inlier probability. The
/// first is fair to both motions (the matches were made by the vertex's own part), the
/// second sees motion along the surface.
pub(crate) struct HistoryFit {
    k: usize,
    vertices: Vec<Real>,
    nearest: ExcessTable,
    matched: ExcessTable,
}

impl HistoryFit {
    /// `labels`: each vertex's part.
    pub(crate) fn new(
        prob: &Problem,
        model: &Model,
        labels: &[usize],
        frames: &[HistoryFrame],
        clip: Real,
    ) -> Self {
        let k = prob.k;
        let clip2 = clip * clip;
        let active: Vec<usize> = (0..k).filter(|j| !model.retired[*j]).collect();
        let tables: Vec<_> = frames
            .par_iter()
            .filter(|f| !prob.frames[f.index].points.is_empty())
            .map(|f| {
                let points = &prob.frames[f.index].points;
                let rot: Vec<Mat3> = f.transforms.iter().map(|t| t.matrix()).collect();
                let moved = |into: usize, x: &Vec3| rot[into] * x + f.transforms[into].translation;
                let mut near = (vec![0.0; k * k], vec![0.0; k]);
                let tree = point_tree(points.iter().copied());
                for (x, &from) in prob.x.iter().zip(labels) {
                    near.1[from] += 1.0;
                    for &into in &active {
                        let p = moved(into, x);
                        let d2 = tree.nearest_one::<SquaredEuclidean>(&as_array(&p)).distance;
                        near.0[from * k + into] += d2.min(clip2);
                    }
                }
                let mut matched = (vec![0.0; k * k], vec![0.0; k]);
                for ((obs, m), p_out) in points.iter().zip(f.matches).zip(f.outlier_probability) {
                    let Some(v) = m else { continue };
                    let (x, from, w) = (&prob.x[*v as usize], labels[*v as usize], 1.0 - p_out);
                    matched.1[from] += w;
                    for &into in &active {
                        matched.0[from * k + into] += w * (obs - moved(into, x)).norm_squared();
                    }
                }
                (near, matched)
            })
            .collect();
        let mut vertices = vec![0.0; k];
        labels.iter().for_each(|l| vertices[*l] += 1.0);
        let (near, matched): (Vec<_>, Vec<_>) = tables.into_iter().unzip();
        let table = |t: Vec<(Vec<Real>, Vec<Real>)>| {
            let (sum, count) = t.into_iter().unzip();
            ExcessTable { sum, count }
        };
        Self {
            k,
            vertices,
            nearest: table(near),
            matched: table(matched),
        }
    }

    /// Vertices labelled `part`.
    pub(crate) fn vertices(&self, part: usize) -> Real {
        self.vertices[part]
    }

    /// [`ExcessTable::worst_excess`] by the nearest observations, and by the matched ones.
    pub(crate) fn worst_excess(&self, from: usize, into: usize) -> (Real, Real) {
        (
            self.nearest.worst_excess(self.k, from, into, HISTORY_SPAN),
            self.matched.worst_excess(self.k, from, into, HISTORY_SPAN),
        )
    }

    /// Relabels `from`'s vertices as `into`'s.
    pub(crate) fn merge(&mut self, into: usize, from: usize) {
        self.nearest.merge(self.k, into, from);
        self.matched.merge(self.k, into, from);
        self.vertices[into] += self.vertices[from];
        self.vertices[from] = 0.0;
    }
}

/// The next final merge (with `"clusters": "auto"`) as `(into, from)`: the smallest part when it is
/// [`TINY_PART`], into the part whose motion carries its vertices nearest to the
/// observations; otherwise the pair with the smallest excess by the nearest observations
/// within [`HISTORY_CLEAR`] × `limit` (a distance), or within `limit` when its excess by
/// the matched ones is within [`HISTORY_MATCHED`] × `limit`.
pub(crate) fn plan_history_merge(
    prob: &Problem,
    model: &Model,
    fit: &HistoryFit,
    limit: Real,
) -> Option<(usize, usize)> {
    let k = prob.k;
    let active: Vec<usize> = (0..k).filter(|j| !model.retired[*j]).collect();
    // Every other part for `from`, with the two excesses of merging `from` into it.
    let intos = |from: usize| {
        active
            .iter()
            .filter(move |&&into| into != from)
            .map(move |&into| (fit.worst_excess(from, into), into, from))
    };
    let smallest = active
        .iter()
        .copied()
        .min_by(|a, b| fit.vertices(*a).total_cmp(&fit.vertices(*b)))?;
    if fit.vertices(smallest) < (TINY_PART * prob.x.len() as Real).max(1.0) {
        return intos(smallest)
            .min_by(|a, b| a.0.0.total_cmp(&b.0.0))
            .map(|(_, into, from)| (into, from));
    }
    let matched_limit = HISTORY_MATCHED * limit;
    let clear_limit = HISTORY_CLEAR * limit;
    active
        .iter()
        .flat_map(|&from| intos(from))
        .filter(|((near, matched), _, _)| {
            *near <= clear_limit * clear_limit
                || (*near <= limit * limit && *matched <= matched_limit * matched_limit)
        })
        .min_by(|a, b| a.0.0.total_cmp(&b.0.0))
        .map(|(_, into, from)| (into, from))
}

#[cfg(test)]
mod tests {
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::Frame;
    use crate::solver::SolverParams;
    use crate::solver::params::Clusters;
    use crate::solver::sequence::initial_model;
    use crate::solver::state::Stages;

    /// A bar along x whose half x > 0 is turned by 30° about y: the observations are the
    /// moved vertices, each given to part 0 with γ = 1.
    fn bent_bar() -> (Vec<Vec3>, Vec<Frame>, RigidTransform) {
        let x: Vec<Vec3> = (0..40)
            .flat_map(|i| {
                (0..3).map(move |j| Vec3::new(-1.0 + i as Real / 19.5, 0.1 * j as Real, 0.0))
            })
            .collect();
        let (frame, bend) = bent(&x, 30.0);
        (x, vec![frame], bend)
    }

    /// The bar `x` observed at its vertices with its x > 0 half turned by `degrees` about y.
    fn bent(x: &[Vec3], degrees: Real) -> (Frame, RigidTransform) {
        let bend = RigidTransform {
            rotation: UnitQuaternion::from_euler_angles(0.0, degrees.to_radians(), 0.0),
            translation: Vec3::zeros(),
        };
        let points = x
            .iter()
            .map(|v| if v.x > 0.0 { bend.apply(v) } else { *v })
            .collect();
        (Frame { time: 0.0, points }, bend)
    }

    fn params(clusters: usize) -> SolverParams {
        SolverParams {
            clusters: Clusters::Count(clusters),
            ..SolverParams::default()
        }
    }

    /// A window of the one frame, with these transforms.
    fn window_of(transforms: Vec<RigidTransform>) -> Vec<WindowFrame> {
        vec![WindowFrame {
            index: 0,
            ordinal: 0,
            transforms,
            alpha: 0.1,
        }]
    }

    fn gamma_on_part(n: usize, part: u32) -> Gamma {
        Gamma {
            stride: 1,
            count: vec![1; n],
            pair: (0..n as u32).map(|v| (v, part)).collect(),
            gamma: vec![1.0; n],
            outlier: vec![0.0; n],
            log_likelihood: 0.0,
        }
    }

    #[test]
    fn two_motions_split_a_part_at_its_hinge() {
        let (x, frames, bend) = bent_bar();
        let params = params(2);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let window = window_of(vec![RigidTransform::identity(); 2]);
        let gamma = gamma_on_part(x.len(), 0);
        let plan = two_motions(&prob, &window, &[gamma], 0).expect("two motions fit");
        assert_eq!(plan.part, 0);
        assert_eq!(plan.keep.len() + plan.leave.len(), x.len());
        // Each side is one half of the bar, and each side's motion is its half's.
        let side = |s: &[(usize, Real)]| s.iter().all(|(v, _)| x[*v].x > 0.0);
        let moved_leaves = side(&plan.leave);
        assert!(moved_leaves || side(&plan.keep));
        let (moved, still) = if moved_leaves {
            (plan.transforms[0], plan.kept_transforms[0])
        } else {
            (plan.kept_transforms[0], plan.transforms[0])
        };
        let p = Vec3::new(0.7, 0.1, 0.0);
        assert!((moved.apply(&p) - bend.apply(&p)).norm() < 1e-9);
        assert!((still.apply(&p) - p).norm() < 1e-9);
    }

    #[test]
    fn one_rigid_motion_is_not_split() {
        let (x, mut frames, bend) = bent_bar();
        frames[0].points = x.iter().map(|v| bend.apply(v)).collect();
        let params = params(2);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let window = window_of(vec![bend; 2]);
        let gamma = gamma_on_part(x.len(), 0);
        assert!(two_motions(&prob, &window, &[gamma], 0).is_none());
    }

    /// A sheet in the plane z = 0, 40 × 6 vertices 0.05 apart, with its triangles, and its
    /// vertices observed each slid within the plane by up to `slide` (as a surface sample
    /// lies beside every mixture point), the half x > 0.975 turned by `degrees` about y.
    fn slid_sheet(degrees: Real, slide: Real) -> (Vec<Vec3>, Vec<[u32; 3]>, Vec<Frame>) {
        let (nx, ny) = (40u32, 6u32);
        let x: Vec<Vec3> = (0..nx * ny)
            .map(|v| Vec3::new(0.05 * (v % nx) as Real, 0.05 * (v / nx) as Real, 0.0))
            .collect();
        let mut triangles = Vec::new();
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let v = j * nx + i;
                triangles.push([v, v + 1, v + nx]);
                triangles.push([v + 1, v + nx + 1, v + nx]);
            }
        }
        let hinge = Vec3::new(0.975, 0.0, 0.0);
        let turn = UnitQuaternion::from_euler_angles(0.0, degrees.to_radians(), 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let points = x
            .iter()
            .map(|v| {
                let p = v + slide
                    * Vec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        0.0,
                    );
                if v.x > hinge.x {
                    hinge + turn * (p - hinge)
                } else {
                    p
                }
            })
            .collect();
        (x, triangles, vec![Frame { time: 0.0, points }])
    }

    #[test]
    fn a_slide_along_the_surface_is_not_a_second_motion_but_a_bend_is() {
        let params = params(2);
        for (degrees, splits) in [(0.0, false), (20.0, true)] {
            let (x, triangles, frames) = slid_sheet(degrees, 0.025);
            let prob = Problem::new(
                &x,
                &triangles,
                &frames,
                &params,
                Stages::of(&params, x.len()),
            );
            let window = window_of(vec![RigidTransform::identity(); 2]);
            let gamma = gamma_on_part(x.len(), 0);
            let plan = two_motions(&prob, &window, &[gamma], 0);
            assert_eq!(plan.is_some(), splits, "{degrees}°");
            if let Some(plan) = plan {
                // One side is the turned half, give or take the vertices by the hinge.
                let count = |side: &[(usize, Real)], turned: bool| {
                    let far = |v: usize| if turned { x[v].x > 1.05 } else { x[v].x < 0.9 };
                    side.iter().filter(|(v, _)| far(*v)).count()
                };
                let leave_turned = count(&plan.leave, false) + count(&plan.keep, true);
                let keep_turned = count(&plan.leave, true) + count(&plan.keep, false);
                assert_eq!(leave_turned.min(keep_turned), 0, "{degrees}°: sides mixed");
                assert!(leave_turned.max(keep_turned) > 0);
            }
        }
    }

    #[test]
    fn merging_keeps_the_mixture_normalised_and_frees_the_slot() {
        let (x, frames, _) = bent_bar();
        let params = params(3);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let mut model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        model.evidence[0] = -5.0;
        model.evidence[1] = -1.0;
        merge(&prob, &mut model, 1, 0);
        assert!(model.retired[0]);
        let total: Real = model.log_pi.iter().map(|l| l.exp()).sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert_eq!(model.evidence[1], -1.0, "the better evidence is kept");
        // A part's region carried by its own motion is not displaced at all.
        let t = RigidTransform::identity();
        assert_eq!(displacement2(&t, &t, &model.gauss[1]), 0.0);
    }

    #[test]
    fn a_merge_must_cost_less_than_the_split_saves() {
        let (x, frames, _) = bent_bar();
        let params = params(3);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let mut model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        let k = 3;
        // Parts 1 and 2 moved 1 % of the diagonal apart at most; part 0 far from both.
        let d = (0.01 * prob.diag).powi(2);
        model.disagreement = vec![1.0; k * k];
        model.disagreement[k + 2] = d;
        model.disagreement[2 * k + 1] = d;
        let window = window_of(vec![RigidTransform::identity(); k]);
        // Half of the observations on part 1, half on part 2: 60 each.
        let mut gamma = gamma_on_part(x.len(), 1);
        for (o, pair) in gamma.pair.iter_mut().enumerate() {
            pair.1 = 1 + (o % 2) as u32;
        }
        let plan = |gain: Real| SplitPlan {
            part: 0,
            keep: Vec::new(),
            leave: Vec::new(),
            transforms: Vec::new(),
            kept_transforms: Vec::new(),
            gain,
        };
        let cost = 60.0 * d;
        let free = [false; 3];
        let gammas = std::slice::from_ref(&gamma);
        let merged = plan_merge(&prob, &model, &window, gammas, &plan(1.01 * cost), &free);
        assert!(matches!(merged, Some((1, 2)) | Some((2, 1))), "{merged:?}");
        let refused = plan_merge(&prob, &model, &window, gammas, &plan(0.99 * cost), &free);
        assert_eq!(refused, None);
        // A part split moments ago is not merged back.
        let blocked = [false, false, true];
        let undo = plan_merge(&prob, &model, &window, gammas, &plan(1.01 * cost), &blocked);
        assert_eq!(undo, None);
    }

    #[test]
    fn history_refit_recovers_both_sides_of_a_split() {
        // The frame before the window: the bar's x > 0 half turned by 29°; the split found
        // 30° in the next frame. The compromise (one motion) left both halves in place.
        let (x, _, bend) = bent_bar();
        let (frame, bend29) = bent(&x, 29.0);
        let frames = vec![frame];
        let params = params(2);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let moved: Vec<usize> = (0..x.len()).filter(|v| x[*v].x > 0.0).collect();
        let still: Vec<usize> = (0..x.len()).filter(|v| x[*v].x <= 0.0).collect();
        let id = RigidTransform::identity();
        let mut history = vec![id; 2];
        refit_history(
            &prob,
            (0, id),
            [(1, &moved, bend), (0, &still, id)],
            std::iter::once((0, &mut history)),
        );
        let p = Vec3::new(0.7, 0.1, 0.0);
        assert!(
            (history[1].apply(&p) - bend29.apply(&p)).norm() < 1e-9,
            "{:?} vs {:?}",
            history[1],
            bend29
        );
        assert!((history[0].apply(&p) - p).norm() < 1e-9);
    }

    #[test]
    fn the_final_merge_joins_parts_that_explain_each_other_and_only_those() {
        let (x, frames, bend) = bent_bar();
        let params = params(3);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        // The bent half in two parts with the same motion; the straight half in a third.
        let labels: Vec<usize> = x
            .iter()
            .map(|v| match v.x {
                x if x <= 0.0 => 0,
                x if x <= 0.5 => 1,
                _ => 2,
            })
            .collect();
        let transforms = [RigidTransform::identity(), bend, bend];
        // Every observation matched to the vertex it was sampled from.
        let matches: Vec<Option<u32>> = (0..x.len() as u32).map(Some).collect();
        let outlier = vec![0.0; x.len()];
        let frame = HistoryFrame {
            index: 0,
            transforms: &transforms,
            matches: &matches,
            outlier_probability: &outlier,
        };
        let limit = HISTORY_DISTANCE * prob.diag;
        let mut fit = HistoryFit::new(&prob, &model, &labels, &[frame], 2.5 * limit);
        assert_eq!(fit.worst_excess(1, 2), (0.0, 0.0));
        let (near, matched) = fit.worst_excess(0, 1);
        assert!(
            near.sqrt() > limit && matched.sqrt() > limit,
            "{near} {matched}"
        );
        let first = plan_history_merge(&prob, &model, &fit, limit);
        assert!(matches!(first, Some((1, 2)) | Some((2, 1))), "{first:?}");
        let (into, from) = first.unwrap();
        let mut merged = model.clone();
        merge(&prob, &mut merged, into, from);
        fit.merge(into, from);
        assert_eq!(fit.vertices(into), 60.0);
        // The straight half does not follow the bend: nothing more merges.
        assert_eq!(plan_history_merge(&prob, &merged, &fit, limit), None);
    }

    #[test]
    fn parts_that_always_agreed_merge_once_the_sequence_has_moved() {
        let (x, frames, _) = bent_bar();
        let params = params(3);
        let prob = Problem::new(&x, &[], &frames, &params, Stages::of(&params, x.len()));
        let mut model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        let k = 3;
        model.sigma2 = vec![prob.sigma2_floor(); k];
        let far = (0.3 * prob.diag).powi(2);
        let near = (0.001 * prob.diag).powi(2);
        // Parts 1 and 2 moved together over 20 frames; part 0 moved far from both.
        model.disagreement = vec![far; k * k];
        for (i, j) in [(1, 2), (2, 1)] {
            model.disagreement[i * k + j] = near;
        }
        let window = window_of(vec![RigidTransform::identity(); k]);
        let gamma = gamma_on_part(x.len(), 1);
        let gammas = std::slice::from_ref(&gamma);
        let free = [false; 3];
        let merged = plan_agreeing_merge(&prob, &model, &window, gammas, &free, 20);
        assert!(matches!(merged, Some((1, 2)) | Some((2, 1))), "{merged:?}");
        // Not before the sequence is 20 frames long, nor while nothing has moved.
        assert_eq!(
            plan_agreeing_merge(&prob, &model, &window, gammas, &free, 5),
            None
        );
        let mut still = model.clone();
        still.disagreement = vec![near; k * k];
        assert_eq!(
            plan_agreeing_merge(&prob, &still, &window, gammas, &free, 20),
            None
        );
    }
}
