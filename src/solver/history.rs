//! The refinement over the whole history ([`super::state::Stages::history`]): once
//! every frame is final, each part's motion is re-estimated in every frame from its own
//! vertices; a part whose vertices another part's motion carries within the noise of its
//! own fit gives up its slot ([`plan_absorb`]); a part whose vertices one motion carries badly away from
//! the observations in some run of frames is split in two, each side with its own motion
//! in every frame of the sequence ([`plan_history_split`]); and each vertex that another
//! part's motion carries clearly better than its own part's moves there
//! ([`relabel_vertices`]), and each vertex that no motion tells apart, cut off along the
//! surface from the vertices its part clearly carries, goes to the part that reaches it
//! ([`settle_ambiguous`]), and each piece of a part cut off along the surface from the
//! part's largest piece goes, vertex by vertex, to the touching part that carries it
//! best ([`settle_strays`]); when the count is learnt, a part whose vertices the touching
//! parts' motions carry, each vertex by its best, within the noise is dissolved into them
//! ([`plan_dissolve`]); then a last refit. The refits also
//! start from the touching parts' motions and count the observations a motion leaves
//! unexplained ([`refit_parts`]).
//!
//! The online moves (`moves.rs`) see only the window: a part that moves apart from its
//! neighbour for a while (the dancer's head nodding) may be split there and merged back
//! when the two agree again, or never be split at all because its slot went to a fragment;
//! a part's motion in the early frames was fitted while β was still wrong. With every frame
//! final the whole sequence is the evidence. A fit is judged by each vertex's distance to
//! the frame's nearest observation under a motion, along the moved normal plus the excess
//! over the sample spacing (clipped): fair to every motion, where the online matches were
//! made by one, and blind to the sampling. Nearly blind, too, to a part turning about its
//! own axis of symmetry: the dancer's pelvis, nearly round about the hip axis, is carried
//! by its thigh's motion only a quarter of the limit² off, which a split of it tells apart
//! only because the pelvis side is large enough that its fit is not the samples' noise
//! ([`HistoryScene::weak_excess`]).

use kiddo::SquaredEuclidean;
use rayon::prelude::*;

use super::moves::{HISTORY_SPAN, TINY_PART, Targets, as_array, best_fit, divide};
use super::state::{Model, Problem, weld};
use crate::geometry::{Aabb, Real, RigidTransform, Vec3};

/// The fractions of a part's vertices, nearest to its worst-fitted vertex (by the summed
/// distance over the sequence), that start the second motion, one search each. A third
/// takes in a region whose neighbour is larger than it; a tenth starts on a small
/// region alone: the dancer's head (a fifth of head and torso) from a third took the top
/// of the torso with it, and the second motion followed the torso. (A part so small that
/// both starts are its least side is searched once; of equal gains the earlier start wins.)
const SEED_FRACTIONS: [Real; 2] = [0.3, 0.1];
/// Rounds of fitting the second motion and moving each vertex to the motion that
/// explains it better.
const ROUNDS: usize = 4;
/// ICP iterations per frame and start.
const ICP_ITERATIONS: usize = 5;
/// Vertices a side's ICP uses at most (evenly strided): a rigid fit needs a few hundred.
const FIT_VERTICES: usize = 400;
/// A split is kept when one side's motion carries the other side's vertices more than
/// this many times the limit² further off (mean squared excess per vertex, in the worst
/// run of frames) …
const STRONG_EXCESS: Real = 2.0;
/// … and the other side's motion the first side's more than this many times the limit²
/// (at least; see [`HistoryScene::weak_excess`]): a side that the other motion carries as
/// well as its own needs no motion of its own. The same bound absorbs a part into another
/// ([`plan_absorb`]), so that what is split is not merged back.
///
/// Both sides past the limit itself (the rule before) missed the dancer's pelvis: nearly
/// round about the hip axis, its thigh's motion carries it 0.23 × limit² off while the
/// pelvis's motion carries the thigh 2.6 × limit² off.
const WEAK_EXCESS: Real = 0.1;
/// A side fitted to this many observations a frame reaches the limit² on the samples
/// alone: the two halves of a rigid foot (30 vertices each, ~10 observations a frame)
/// carry each other 1.0 / 1.1 × limit² off. The weak side's bound is this over its
/// observations, between [`WEAK_EXCESS`] and 1; the same bound absorbs a part of that size
/// into another ([`plan_absorb`]). Fewer observations of its own than this, and a part's
/// refit follows its touching parts ([`refit_parts`]).
const FIT_NOISE_POINTS: Real = 10.0;
/// Each side of a split needs at least this many vertices, and twice [`TINY_PART`] of the
/// mesh (a small side fits its own motion to the samples: the dancer's foot in two).
const MIN_SIDE: usize = 20;

/// The fewest vertices a side of a split may have in a mesh of `vertices`: [`MIN_SIDE`],
/// or twice [`TINY_PART`] of the mesh. A part left smaller is dissolved ([`plan_dissolve`]).
fn min_side(vertices: usize) -> usize {
    MIN_SIDE.max((2.0 * TINY_PART * vertices as Real).ceil() as usize)
}

/// Each of the `k` parts' vertices under `labels`, in order.
pub(crate) fn members(labels: &[usize], k: usize) -> Vec<Vec<usize>> {
    let mut members = vec![Vec::new(); k];
    for (v, &l) in labels.iter().enumerate() {
        members[l].push(v);
    }
    members
}

/// Every final frame's points, as the history refit reads them, their sample spacing and
/// the distance clip.
pub(crate) struct HistoryScene<'a> {
    frames: Vec<Targets<'a>>,
    /// Per frame, the median distance between an observation and its nearest other one:
    /// how far a vertex on the surface may be from the nearest observation.
    spacing: Vec<Real>,
    /// Observations per frame, on average over the frames with some.
    mean_points: Real,
    clip2: Real,
}

impl<'a> HistoryScene<'a> {
    /// `indices`: the final frames, in order; `clip`: beyond it a vertex is simply elsewhere.
    pub fn new(prob: &'a Problem, indices: &[usize], clip: Real) -> Self {
        let (frames, spacing): (Vec<Targets>, Vec<Real>) = indices
            .par_iter()
            .map(|&i| {
                let targets = Targets::new(&prob.frames[i].points);
                let spacing = targets.spacing();
                (targets, spacing)
            })
            .unzip();
        let counts: Vec<usize> = frames
            .iter()
            .map(|t| t.points.len())
            .filter(|n| *n > 0)
            .collect();
        let mean_points = counts.iter().sum::<usize>() as Real / counts.len().max(1) as Real;
        Self {
            frames,
            spacing,
            mean_points,
            clip2: clip * clip,
        }
    }

    /// Per frame, each vertex's cost under the frame's motion: from its moved position to
    /// the frame's nearest observation, the squared distance along the moved normal plus
    /// the squared excess of the distance over the frame's spacing (clipped): a vertex on
    /// the observed surface costs next to nothing wherever the samples fall, one off it
    /// pays the distance. A frame without points costs 0. The normals are the problem's
    /// (computed when the history passes run).
    fn costs(
        &self,
        prob: &Problem,
        vertices: &[usize],
        motion: &[RigidTransform],
    ) -> Vec<Vec<Real>> {
        (0..self.frames.len())
            .into_par_iter()
            .zip(motion)
            .map(|(f, t)| self.frame_costs(prob, vertices, f, t))
            .collect()
    }

    /// [`HistoryScene::costs`] in frame `f` alone, under `t`.
    fn frame_costs(
        &self,
        prob: &Problem,
        vertices: &[usize],
        f: usize,
        t: &RigidTransform,
    ) -> Vec<Real> {
        let (targets, spacing) = (&self.frames[f], self.spacing[f]);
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
    }

    /// Each of frame `f`'s observations' squared distance (clipped) to the nearest vertex
    /// of `shape` moved by `t`: its distance, moved back by `t`, to the shape's tree.
    fn observation_distances(&self, shape: &Shape, f: usize, t: &RigidTransform) -> Vec<Real> {
        let points = &self.frames[f].points;
        let Some(tree) = &shape.tree else {
            return vec![self.clip2; points.len()];
        };
        let back = t.inverse();
        points
            .iter()
            .map(|o| {
                let at = back.apply(o);
                // Beyond the clip from the box, the clip: the same as the query's.
                if shape.bounds.distance2(&at) >= self.clip2 {
                    return self.clip2;
                }
                tree.nearest_one::<SquaredEuclidean>(&as_array(&at))
                    .distance
                    .min(self.clip2)
            })
            .collect()
    }

    /// The bound, in limit², that a side of `count` of the mesh's `vertices` vertices must
    /// pass against the other side's motion: [`FIT_NOISE_POINTS`] over its observations a
    /// frame, between [`WEAK_EXCESS`] and 1 (a small side's own motion fits its samples).
    fn weak_excess(&self, count: usize, vertices: usize) -> Real {
        let observed = count as Real * self.mean_points / vertices.max(1) as Real;
        (FIT_NOISE_POINTS / observed.max(1e-9)).clamp(WEAK_EXCESS, 1.0)
    }

    /// The squared distance scale on which a history cost becomes motion evidence: the
    /// limit or the sample spacing, whichever is larger.
    fn evidence_scale2(&self, limit: Real) -> Real {
        (limit * limit).max(self.typical_spacing().powi(2))
    }

    /// The median over the frames with points of their sample spacing (0 when none has).
    fn typical_spacing(&self) -> Real {
        let mut s: Vec<Real> = self
            .frames
            .iter()
            .zip(&self.spacing)
            .filter(|(t, _)| !t.points.is_empty())
            .map(|(_, s)| *s)
            .collect();
        if s.is_empty() {
            return 0.0;
        }
        s.sort_by(Real::total_cmp);
        s[s.len() / 2]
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
        let sample = fit_sample(vertices);
        let mut out = Vec::with_capacity(parent.len());
        let mut before: Option<(RigidTransform, RigidTransform)> = None;
        for (targets, tp) in self.frames.iter().zip(parent) {
            let offset = match before {
                Some((pp, sp)) => sp.moved_with(&pp, tp),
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
/// (`labels`), frame by frame as [`HistoryScene::fit`] does. Per frame the candidates are
/// the motion the part had, the refits, and the motion chosen in the frame before, refined
/// by ICP. In the first frame the cheapest candidate is kept; later, of those that cost
/// within [`TIED_EXCESS`] of the least (all of them in a frame without points), the one
/// nearest to the motion chosen in the frame before (mean squared distance of the
/// vertices). The data cannot tell them apart, the motion before can: a part symmetric
/// about its axis turns about it where no observation sees it, and the true motions have
/// no such spin. (Nearest to the motion before carried on at its speed, a spin that a
/// window of frames gave the part was carried on too: on the suite's surface capture,
/// `auto`, seeds 1–3, the synthetic family failed in 4 solves of 9, none now.) In a
/// frame where no candidate puts the part on [`FIT_NOISE_POINTS`] observations of its
/// own (within reach of its vertices and out of reach of every part settled before it:
/// those not refitted, and those refitted earlier in this pass), the data cannot place
/// it, and it follows the touching part whose motion since the frame before moves it
/// least (in the first frame, the touching part's motion that costs least): a region no
/// sensor sees moves with the parts it joins, not with a fit laid on another part's
/// observations. The part is also refitted from the motion of
/// each part that touches it along the surface, and a frame's candidate motions (the
/// old one among them) are judged by the vertices' cost plus the observations left
/// unexplained: each observation's squared distance (clipped) to the nearest vertex of
/// any part, this one moved by the candidate and the others as they were. The vertices'
/// cost alone is satisfied wherever the part lands on observed surface, another part's
/// included. The parts are refitted in turn, the largest first, each against the
/// others as refitted so far, and then the parts that jump out and back in a frame are
/// settled halfway between the frames on both sides where that costs about the same
/// ([`settle_jumps`]). `only`: the parts to refit (where `Some`), the others keep
/// their motion.
pub(crate) fn refit_parts(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &mut [&mut Vec<RigidTransform>],
    limit: Real,
    only: Option<&[bool]>,
) {
    let parts: Vec<usize> = (0..prob.k).filter(|j| !model.retired[*j]).collect();
    let scale2 = scene.evidence_scale2(limit);
    let adjacent = match Surface::of(prob) {
        Some(graph) => touching_parts(&graph, labels, &model.retired),
        None => vec![Vec::new(); prob.k],
    };
    let members = members(labels, prob.k);
    let shapes = Shape::of_parts(prob, &members);
    let frozen: Vec<Vec<RigidTransform>> = motion.iter().map(|m| m.to_vec()).collect();
    let refit_one = |part: usize,
                     frozen: &[Vec<RigidTransform>],
                     reach: &[Vec<Reach>]|
     -> Option<Vec<RigidTransform>> {
        let vertices = &members[part];
        if vertices.len() < MIN_SIDE {
            return None;
        }
        let of = |q: usize| -> Vec<RigidTransform> { frozen.iter().map(|m| m[q]).collect() };
        let old = of(part);
        // Frame f's cost under `t`, and the part's support there: the observations
        // within reach of its vertices (the evidence scale, or the clip where that is
        // nearer) that no part settled before it reaches.
        let judge = |f: usize, t: &RigidTransform| -> (Real, usize) {
            let c: Real = scene.frame_costs(prob, vertices, f, t).iter().sum();
            let targets = &scene.frames[f];
            if targets.points.is_empty() {
                return (c, 0);
            }
            let reach2 = scale2.min(scene.clip2);
            let mut support = 0;
            let uncovered: Real = scene
                .observation_distances(&shapes[part], f, t)
                .into_iter()
                .zip(&reach[f])
                .map(|(d, r)| {
                    if d < reach2 && r.settled >= reach2 {
                        support += 1;
                    }
                    d.min(if r.part == part { r.second } else { r.nearest })
                })
                .sum();
            (c + uncovered, support)
        };
        let total_at = |f: usize, t: &RigidTransform| judge(f, t).0;
        let total = |m: &[RigidTransform]| -> Vec<(Real, usize)> {
            (0..m.len())
                .into_par_iter()
                .map(|f| judge(f, &m[f]))
                .collect()
        };
        // Per frame, every candidate motion with its cost: the old one first.
        // And the most support any of them has.
        let (mut candidates, mut seen): (Vec<Vec<(Real, RigidTransform)>>, Vec<usize>) =
            total(&old)
                .into_iter()
                .zip(&old)
                .map(|((c, n), t)| (vec![(c, *t)], n))
                .unzip();
        for parent in std::iter::once(part).chain(adjacent[part].iter().copied()) {
            let new = scene.fit(prob, vertices, &of(parent));
            for (((frame, s), t), (c, n)) in candidates
                .iter_mut()
                .zip(&mut seen)
                .zip(&new)
                .zip(total(&new))
            {
                frame.push((c, *t));
                *s = (*s).max(n);
            }
        }
        let sample = fit_sample(vertices);
        let margin = TIED_EXCESS * scale2 * vertices.len() as Real;
        let mut chosen: Vec<RigidTransform> = Vec::with_capacity(candidates.len());
        for (f, frame) in candidates.iter_mut().enumerate() {
            let before = chosen.last().copied();
            let targets = &scene.frames[f];
            if !targets.points.is_empty()
                && (seen[f] as Real) < FIT_NOISE_POINTS
                && !adjacent[part].is_empty()
            {
                // No motion tried puts the part on observations of its own: the data
                // cannot place it, its touching parts carry it.
                // `before` is the motion chosen in frame f - 1 (none in the first frame).
                let pick = adjacent[part]
                    .iter()
                    .map(|&q| match &before {
                        Some(p) => {
                            let t = p.moved_with(&frozen[f - 1][q], &frozen[f][q]);
                            (displacement(prob, &sample, p, &t), t)
                        }
                        None => (total_at(f, &frozen[f][q]), frozen[f][q]),
                    })
                    .filter(|(score, _)| !score.is_nan())
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, t)| t);
                if let Some(t) = pick {
                    chosen.push(t);
                    continue;
                }
            }
            // The motion chosen in the frame before, refined by ICP: the motion that a
            // part symmetric about an axis keeps where the data cannot see it turn.
            // Only where the cost sees what the part leaves uncovered: the vertices'
            // cost alone is blind to a part sliding along the observed surface.
            if let Some(t) = before
                .filter(|_| !targets.points.is_empty())
                .and_then(|p| best_fit(prob, &sample, targets, &[p], ICP_ITERATIONS))
            {
                frame.push((total_at(f, &t), t));
            }
            let least = frame.iter().map(|c| c.0).fold(Real::INFINITY, Real::min);
            let pick = match before.as_ref() {
                // Of the candidates the data cannot tell apart, the one nearest to the
                // motion before.
                Some(before) => frame
                    .iter()
                    .filter(|c| c.0 <= least + margin)
                    .map(|c| (displacement(prob, &sample, before, &c.1), c))
                    .filter(|(d, _)| !d.is_nan())
                    .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.0.total_cmp(&b.1.0)))
                    .map(|(_, c)| c.1),
                None => frame.iter().find(|c| c.0 == least).map(|c| c.1),
            };
            // Where nothing qualifies (a cost or a motion that is not a number), the
            // motion the part had stays.
            chosen.push(pick.unwrap_or(frame[0].1));
        }
        Some(chosen)
    };
    // In turn, the largest part first, each against the others as refitted so far: in
    // parallel, against the others as they were, two wrong neighbours kept each other
    // wrong, each rewarded for covering the observations the other left (the dancer
    // with `auto`, seed 2: the left upper arm and forearm 11–15 % off in frames
    // 119–123 after one more refit).
    // Per frame, each observation's squared distance (clipped) to part q's vertices
    // under `m`.
    let column = |q: usize, m: &[Vec<RigidTransform>]| -> Vec<Vec<Real>> {
        (0..scene.frames.len())
            .into_par_iter()
            .map(|f| scene.observation_distances(&shapes[q], f, &m[f][q]))
            .collect()
    };
    let mut current = frozen;
    let mut columns: Vec<Column> = (0..prob.k)
        .map(|q| (parts.contains(&q) && !members[q].is_empty()).then(|| column(q, &current)))
        .collect();
    let mut order: Vec<usize> = parts
        .iter()
        .copied()
        .filter(|&p| only.is_none_or(|o| o[p]))
        .collect();
    order.sort_by_key(|&p| (std::cmp::Reverse(members[p].len()), p));
    // The parts whose motion is settled: those not refitted, then each part refitted.
    let mut settled: Vec<bool> = (0..prob.k).map(|p| !order.contains(&p)).collect();
    for part in order {
        // Per frame and observation, as the parts are now.
        let reach: Vec<Vec<Reach>> = (0..scene.frames.len())
            .into_par_iter()
            .map(|f| {
                let far = Reach {
                    nearest: scene.clip2,
                    part: usize::MAX,
                    second: scene.clip2,
                    settled: scene.clip2,
                };
                let mut best = vec![far; scene.frames[f].points.len()];
                for &q in &parts {
                    let Some(c) = &columns[q] else { continue };
                    for (b, &d) in best.iter_mut().zip(&c[f]) {
                        if d < b.nearest {
                            (b.second, b.nearest, b.part) = (b.nearest, d, q);
                        } else if d < b.second {
                            b.second = d;
                        }
                        if settled[q] {
                            b.settled = b.settled.min(d);
                        }
                    }
                }
                best
            })
            .collect();
        if let Some(chosen) = refit_one(part, &current, &reach) {
            for (frame, t) in current.iter_mut().zip(chosen) {
                frame[part] = t;
            }
            // A part refitted has vertices, so it has a column.
            columns[part] = Some(column(part, &current));
        }
        settled[part] = true;
    }
    settle_jumps(
        prob,
        scene,
        (&members, &shapes),
        &parts,
        (&mut current, &mut columns),
        scale2,
    );
    for (frame, c) in motion.iter_mut().zip(current) {
        **frame = c;
    }
}

/// A set of vertices at their reference positions, in a k-d tree: a part's shape, which a
/// rigid motion moves whole, so the tree serves every motion the part is tried under.
pub(crate) struct Shape {
    /// `None` for no vertices.
    tree: Option<super::moves::PointTree>,
    /// The vertices' bounding box: a point farther from it than the clip needs no query.
    bounds: Aabb,
}

impl Shape {
    pub fn new(prob: &Problem, vertices: &[usize]) -> Self {
        let tree = (!vertices.is_empty()).then(|| {
            let at: Vec<[Real; 3]> = vertices.iter().map(|&v| as_array(&prob.x[v])).collect();
            super::moves::PointTree::new_from_slice(&at)
        });
        let bounds = vertices
            .iter()
            .fold(Aabb::empty(), |b, &v| b.including(&prob.x[v]));
        Self { tree, bounds }
    }

    /// The shapes of every part's `members`.
    pub fn of_parts(prob: &Problem, members: &[Vec<usize>]) -> Vec<Self> {
        members.par_iter().map(|m| Self::new(prob, m)).collect()
    }
}

/// A part's [`HistoryScene::observation_distances`] in every frame under its motion
/// (`None` for a part without vertices).
type Column = Option<Vec<Vec<Real>>>;

/// An observation's squared distances (clipped) to the parts' vertices, in
/// [`refit_parts`].
#[derive(Clone, Copy)]
struct Reach {
    /// To the nearest part's, and that part.
    nearest: Real,
    part: usize,
    /// To the second nearest part's.
    second: Real,
    /// To the nearest settled part's: one not refitted, or refitted earlier in the pass.
    settled: Real,
}

/// How many times farther than the frames on both sides are apart a part's motion in a
/// frame must be from halfway between them (mean squared displacement of its vertices)
/// for [`refit_parts`] to take it for a jump out and back ([`spike_at`]), and how much
/// nearer to halfway a replacement must be.
const SPIKE_RATIO: Real = 4.0;

/// The least displacement from halfway, in units of the evidence scale²
/// ([`HistoryScene::evidence_scale2`]), that counts as a jump (ten times the scale, root
/// mean square): below it the small parts' motions jitter (the dancer's, 30 to 60 scale²
/// out and back). At 25 the dancer with `auto` at seed 3 ended with 14 parts instead of
/// 13 (worst frame 1.17 % against 0.99 %) and Fox *Run* at seed 2 rose from 7.84 to
/// 8.13 %.
const SPIKE_FLOOR: Real = 100.0;

/// How much more than the jumps the parts settled halfway may cost their frame, per
/// vertex and in units of the evidence scale²: where the frames on both sides agree, a
/// motion out and back in one frame is the less likely even where it costs a little
/// less. Tried part by part inside the refit's choice, 0.1 ([`AMBIGUOUS_EXCESS`]) sent
/// the dancer with `auto` at seed 2 from 0.56 to 0.90 %.
const SPIKE_EXCESS: Real = 0.05;

/// Whether `chosen[f]` jumps out and back: its displacement (mean squared, over
/// `sample`) from halfway between `chosen[f - 1]` and `chosen[f + 1]` is more than
/// [`SPIKE_RATIO`] times theirs from each other and at least [`SPIKE_FLOOR`] × `scale2`.
/// The halfway motion (about the sample's centre) and the displacement, where it does.
fn spike_at(
    prob: &Problem,
    sample: &[usize],
    chosen: &[RigidTransform],
    f: usize,
    scale2: Real,
) -> Option<(RigidTransform, Real)> {
    let (before, after) = (chosen.get(f.checked_sub(1)?)?, chosen.get(f + 1)?);
    let centre = sample.iter().map(|&v| prob.x[v]).sum::<Vec3>() / sample.len().max(1) as Real;
    let halfway = before.halfway(after, &centre);
    let spike = displacement(prob, sample, &halfway, &chosen[f]);
    let apart = displacement(prob, sample, before, after);
    (spike > (SPIKE_RATIO * apart).max(SPIKE_FLOOR * scale2)).then_some((halfway, spike))
}

/// After [`refit_parts`] in turn, the parts that jump out and back in a frame
/// ([`spike_at`]) moved together to halfway between the frames on both sides, refined by
/// ICP where that stays far nearer to halfway than the jump, where the frame then costs
/// them within [`SPIKE_EXCESS`] of what it cost ([`joint_frame_cost`]). Together: two
/// touching parts that jump in the same frame cover each other's observations, so that
/// neither costs less halfway alone (the dancer's right upper arm and forearm through
/// files at seed 3, 15–17 % off in frame 152). Frame by frame, from the second to the one
/// before the last; `current` holds every frame's motions, `columns` each part's
/// [`HistoryScene::observation_distances`] per frame, both updated.
fn settle_jumps(
    prob: &Problem,
    scene: &HistoryScene,
    (members, shapes): (&[Vec<usize>], &[Shape]),
    parts: &[usize],
    (current, columns): (&mut [Vec<RigidTransform>], &mut [Column]),
    scale2: Real,
) {
    let eligible: Vec<usize> = parts
        .iter()
        .copied()
        .filter(|&q| members[q].len() >= MIN_SIDE)
        .collect();
    let samples: Vec<Vec<usize>> = members.iter().map(|m| fit_sample(m)).collect();
    for f in 1..current.len().saturating_sub(1) {
        let targets = &scene.frames[f];
        if targets.points.is_empty() {
            continue;
        }
        // Each part that jumps, with its motion halfway.
        let jumps: Vec<(usize, RigidTransform, Real)> = eligible
            .iter()
            .filter_map(|&q| {
                let around: Vec<RigidTransform> =
                    current[f - 1..=f + 1].iter().map(|m| m[q]).collect();
                spike_at(prob, &samples[q], &around, 1, scale2).map(|(h, d)| (q, h, d))
            })
            .collect();
        if jumps.is_empty() {
            continue;
        }
        let settled: Vec<(usize, RigidTransform)> = jumps
            .iter()
            .map(|&(q, halfway, jump)| {
                let refined = best_fit(prob, &samples[q], targets, &[halfway], ICP_ITERATIONS)
                    .filter(|t| displacement(prob, &samples[q], &halfway, t) * SPIKE_RATIO < jump);
                (q, refined.unwrap_or(halfway))
            })
            .collect();
        let now: Vec<(usize, RigidTransform)> =
            jumps.iter().map(|&(q, ..)| (q, current[f][q])).collect();
        let vertices: usize = jumps.iter().map(|&(q, ..)| members[q].len()).sum();
        let allowed = SPIKE_EXCESS * scale2 * vertices as Real;
        let cost = |changed: &[(usize, RigidTransform)]| {
            joint_frame_cost(prob, scene, (members, shapes), (parts, columns), f, changed)
        };
        if cost(&settled) <= cost(&now) + allowed {
            for (q, t) in settled {
                current[f][q] = t;
                if let Some(c) = columns[q].as_mut() {
                    c[f] = scene.observation_distances(&shapes[q], f, &t);
                }
            }
        }
    }
}

/// Frame `f`'s cost of the parts in `changed` under their motions: their vertices' cost
/// ([`HistoryScene::frame_costs`]) plus each observation's squared distance (clipped) to
/// the nearest part, those in `changed` moved by their motions, the other `parts` as
/// their `columns` have them.
fn joint_frame_cost(
    prob: &Problem,
    scene: &HistoryScene,
    (members, shapes): (&[Vec<usize>], &[Shape]),
    (parts, columns): (&[usize], &[Column]),
    f: usize,
    changed: &[(usize, RigidTransform)],
) -> Real {
    let vertices: Real = changed
        .iter()
        .map(|(q, t)| {
            scene
                .frame_costs(prob, &members[*q], f, t)
                .iter()
                .sum::<Real>()
        })
        .sum();
    let distances: Vec<Vec<Real>> = changed
        .iter()
        .map(|(q, t)| scene.observation_distances(&shapes[*q], f, t))
        .collect();
    let all: Vec<&Vec<Real>> = parts
        .iter()
        .filter(|q| !changed.iter().any(|c| c.0 == **q))
        .filter_map(|&q| columns[q].as_ref().map(|c| &c[f]))
        .chain(&distances)
        .collect();
    let uncovered: Real = (0..scene.frames[f].points.len())
        .map(|o| all.iter().map(|d| d[o]).fold(scene.clip2, Real::min))
        .sum();
    vertices + uncovered
}

/// At most about [`FIT_VERTICES`] of `vertices`, evenly strided: what a fit registers.
fn fit_sample(vertices: &[usize]) -> Vec<usize> {
    let stride = vertices.len().div_ceil(FIT_VERTICES).max(1);
    vertices.iter().step_by(stride).copied().collect()
}

/// The mean squared distance between `vertices` moved by `a` and by `b`.
pub(crate) fn displacement(
    prob: &Problem,
    vertices: &[usize],
    a: &RigidTransform,
    b: &RigidTransform,
) -> Real {
    let sum: Real = vertices
        .iter()
        .map(|&v| (a.apply(&prob.x[v]) - b.apply(&prob.x[v])).norm_squared())
        .sum();
    sum / vertices.len().max(1) as Real
}

/// For each of the `retired.len()` parts, the other active parts that its vertices touch
/// along the surface, in order.
fn touching_parts(graph: &Surface, labels: &[usize], retired: &[bool]) -> Vec<Vec<usize>> {
    let mut touching: Vec<Vec<usize>> = vec![Vec::new(); retired.len()];
    for (v, &a) in labels.iter().enumerate() {
        for b in graph.around(v).map(|u| labels[u]) {
            if a != b && !retired[b] {
                touching[a].push(b);
            }
        }
    }
    for t in &mut touching {
        t.sort_unstable();
        t.dedup();
    }
    touching
}

/// A split over the whole history.
#[derive(Clone)]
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
/// part's vertices split into two sides by the rule of [`split_part`]: one side's motion
/// carries the other's vertices more than [`STRONG_EXCESS`] × `limit²` further from the
/// observations than their own, the other way round more than
/// [`HistoryScene::weak_excess`] × `limit²`. `labels`: each vertex's part; `motion[f][k]`:
/// part k's transform in final frame f.
pub(crate) fn plan_history_split(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    cache: &mut SplitCache,
) -> Option<HistorySplit> {
    let min_side = min_side(prob.x.len());
    let candidates: Vec<usize> = (0..prob.k).filter(|j| !model.retired[*j]).collect();
    let members = members(labels, prob.k);
    cache.0.resize_with(prob.k, || None);
    let known = &cache.0;
    // Each part's search is independent (and chained over frames inside): in parallel.
    let searched: Vec<Searched> = candidates
        .par_iter()
        .map(|&part| {
            let vertices = members[part].clone();
            let parent: Vec<RigidTransform> = motion.iter().map(|m| m[part]).collect();
            if let Some(seen) = &known[part] {
                if seen.vertices == vertices && seen.parent == parent {
                    return seen.clone();
                }
            }
            let plan = if vertices.len() < 2 * min_side {
                None
            } else {
                split_part(prob, scene, part, &vertices, &parent, min_side, limit)
            };
            Searched {
                part,
                vertices,
                parent,
                plan,
            }
        })
        .collect();
    let best = searched
        .iter()
        .filter_map(|s| s.plan.as_ref())
        .max_by(|a, b| a.gain.total_cmp(&b.gain).then(b.part.cmp(&a.part)))
        .cloned();
    for s in searched {
        let part = s.part;
        cache.0[part] = Some(s);
    }
    best
}

/// One part's split search: its vertices and motion, and what the search found.
#[derive(Clone)]
struct Searched {
    part: usize,
    vertices: Vec<usize>,
    parent: Vec<RigidTransform>,
    plan: Option<HistorySplit>,
}

/// The split searches already made in one history refit, by part: a search depends only
/// on the part's vertices and motion (the scene and the limit stay), so a part whose
/// vertices and motion are as they were is not searched again after another part's split.
#[derive(Default)]
pub(crate) struct SplitCache(Vec<Option<Searched>>);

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
/// motion in every frame), if both sides keep `min_side` vertices and one side's motion
/// carries the other side's vertices more than [`STRONG_EXCESS`] × `limit²` further from
/// the observations than their own, the other way round more than
/// [`HistoryScene::weak_excess`] × `limit²` (mean per vertex, in the worst run of
/// [`HISTORY_SPAN`] frames): of the starts [`SEED_FRACTIONS`], the split that gains most.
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
    // carries, and the two ends make another compromise: the dancer's pelvis and thigh),
    // of each size in [`SEED_FRACTIONS`]; the start whose split gains most wins.
    let worst = (0..n).max_by(|a, b| one_total[*a].total_cmp(&one_total[*b]).then(b.cmp(a)))?;
    let centre = prob.x[vertices[worst]];
    let gap = |s: usize| (prob.x[vertices[s]] - centre).norm_squared();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|a, b| gap(*a).total_cmp(&gap(*b)).then(a.cmp(b)));
    let start = Start {
        part,
        vertices,
        parent,
        min_side,
        limit,
        before,
    };
    let mut best: Option<HistorySplit> = None;
    let mut sizes: Vec<usize> = Vec::new();
    for fraction in SEED_FRACTIONS {
        let size = ((n as Real * fraction) as usize).max(min_side).min(n);
        if sizes.contains(&size) {
            continue;
        }
        sizes.push(size);
        let mut second = vec![false; n];
        for &s in &order[..size] {
            second[s] = true;
        }
        if let Some(plan) = start.split(prob, scene, second) {
            if best.as_ref().is_none_or(|b| plan.gain > b.gain) {
                best = Some(plan);
            }
        }
    }
    best
}

/// What [`split_part`] splits: the part, its vertices and motion, the least side, the
/// limit and the part's summed cost under its motion.
struct Start<'a> {
    part: usize,
    vertices: &'a [usize],
    parent: &'a [RigidTransform],
    min_side: usize,
    limit: Real,
    before: Real,
}

impl Start<'_> {
    /// [`split_part`] from one start: `second` marks the vertices that start the second
    /// motion.
    fn split(
        &self,
        prob: &Problem,
        scene: &HistoryScene,
        mut second: Vec<bool>,
    ) -> Option<HistorySplit> {
        let (vertices, parent, min_side) = (self.vertices, self.parent, self.min_side);
        let n = vertices.len();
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
        let limit2 = self.limit * self.limit;
        let (moved, kept) = (excess(true), excess(false));
        let second_count = second.iter().filter(|s| **s).count();
        let weak_count = if moved < kept {
            second_count
        } else {
            n - second_count
        };
        if moved.max(kept) <= STRONG_EXCESS * limit2
            || moved.min(kept) <= scene.weak_excess(weak_count, prob.x.len()) * limit2
        {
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
            part: self.part,
            keep,
            leave,
            kept_motion: first_motion,
            left_motion: second_motion,
            gain: self.before - after,
        })
    }
}

/// Applies a history split into the free slot `child`: [`divide`] by vertex count, and then
/// each side's vertices evidence against the other side's motion (the summed clipped
/// distances, on [`HistoryScene::evidence_scale2`]) so that β follows the split; every
/// final frame gets both sides' motions. Returns `false`, changing nothing, when a side
/// has no proper Gaussian. (On the online evidence's scale, 5 % of the diagonal, the
/// Gaussians of two overlapping sides undid much of a split: in a trial on the dancer,
/// the kept side of a pelvis–thigh split was left with 31 of its ~300 vertices.)
pub(crate) fn apply_history_split(
    prob: &Problem,
    model: &mut Model,
    plan: &HistorySplit,
    child: usize,
    motion: &mut [&mut Vec<RigidTransform>],
    scene: &HistoryScene,
    limit: Real,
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
    let s2 = scene.evidence_scale2(limit);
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

/// Every active part's motion applied to every vertex, over the whole history: what
/// [`relabel_vertices`] and [`plan_absorb`] read.
pub(crate) struct CrossCosts {
    /// The active parts.
    parts: Vec<usize>,
    /// `totals[p][v]`: vertex v's summed cost over the frames under `parts[p]`'s motion.
    totals: Vec<Vec<Real>>,
    /// `by_label[f][a · P + b]`: the summed cost, in frame f, of the vertices labelled
    /// `parts[a]` under `parts[b]`'s motion (`P` active parts).
    by_label: Vec<Vec<Real>>,
    /// Vertices labelled `parts[a]`.
    count: Vec<usize>,
}

impl CrossCosts {
    /// `labels`: each vertex's part; `motion[f][k]`: part k's transform in final frame f.
    pub fn new(
        prob: &Problem,
        model: &Model,
        labels: &[usize],
        scene: &HistoryScene,
        motion: &[Vec<RigidTransform>],
    ) -> Self {
        let parts: Vec<usize> = (0..prob.k).filter(|j| !model.retired[*j]).collect();
        let np = parts.len();
        let index = |part: usize| parts.iter().position(|p| *p == part);
        let label_index: Vec<Option<usize>> = labels.iter().map(|l| index(*l)).collect();
        let all: Vec<usize> = (0..prob.x.len()).collect();
        // Per part b: each vertex's totals, and per frame the sums by label.
        let per_part: Vec<(Vec<Real>, Vec<Vec<Real>>)> = parts
            .par_iter()
            .map(|&b| {
                let m: Vec<RigidTransform> = motion.iter().map(|f| f[b]).collect();
                let costs = scene.costs(prob, &all, &m);
                let sums = costs
                    .iter()
                    .map(|frame| {
                        let mut s = vec![0.0; np];
                        for (c, l) in frame.iter().zip(&label_index) {
                            if let Some(a) = l {
                                s[*a] += c;
                            }
                        }
                        s
                    })
                    .collect();
                (totals(&costs, all.len()), sums)
            })
            .collect();
        let frames = motion.len();
        let by_label = (0..frames)
            .map(|f| {
                let mut table = vec![0.0; np * np];
                for (b, (_, sums)) in per_part.iter().enumerate() {
                    for a in 0..np {
                        table[a * np + b] = sums[f][a];
                    }
                }
                table
            })
            .collect();
        let mut count = vec![0; np];
        for a in label_index.into_iter().flatten() {
            count[a] += 1;
        }
        Self {
            parts,
            totals: per_part.into_iter().map(|(t, _)| t).collect(),
            by_label,
            count,
        }
    }

    /// How much further than their own motion part `b`'s carries part `a`'s vertices
    /// (indices into the active parts): the worst run's mean squared excess per vertex.
    fn excess(&self, a: usize, b: usize) -> Real {
        let np = self.parts.len();
        let per_frame: Vec<Real> = self
            .by_label
            .iter()
            .map(|t| t[a * np + b] - t[a * np + a])
            .collect();
        worst_run(&per_frame, self.count[a])
    }

    /// Relabels part `parts[a]`'s vertices as `parts[b]`'s and drops `a`.
    fn absorb(&mut self, a: usize, b: usize) {
        let np = self.parts.len();
        for t in &mut self.by_label {
            for x in 0..np {
                t[b * np + x] += t[a * np + x];
            }
            let kept: Vec<Real> = (0..np * np)
                .filter(|i| i / np != a && i % np != a)
                .map(|i| t[i])
                .collect();
            *t = kept;
        }
        self.count[b] += self.count[a];
        self.count.remove(a);
        self.totals.remove(a);
        self.parts.remove(a);
    }
}

/// The parts that another part's motion carries within the noise of their own fit, as
/// `(into, from)` merges in order: each time, of the parts whose excess under another
/// part's motion is within the bound a split's weak side must pass
/// ([`HistoryScene::weak_excess`] × `limit²`: what is merged would not be split again),
/// the one with the smallest excess relative to its bound goes into that part, which takes
/// its vertices (a part with none goes into the part of its Gaussian's nearest vertex). Fragments the online moves left (the dancer's
/// thigh in three, an arm in five) free their slots for the splits the history shows.
/// (With the bound at [`WEAK_EXCESS`] for every size, it never merged a fragment of the
/// dancer: a fragment of 40 vertices fits its ~13 samples a frame.)
pub(crate) fn plan_absorb(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    mut cross: CrossCosts,
    scene: &HistoryScene,
    limit: Real,
) -> Vec<(usize, usize)> {
    let bound = |count: usize| scene.weak_excess(count, prob.x.len()) * limit * limit;
    let mut merges = Vec::new();
    while cross.parts.len() > 1 {
        let np = cross.parts.len();
        let best = (0..np)
            .flat_map(|a| (0..np).filter(move |b| *b != a).map(move |b| (a, b)))
            .filter(|(a, _)| cross.count[*a] > 0)
            .map(|(a, b)| (cross.excess(a, b), bound(cross.count[a]), a, b))
            .filter(|(e, within, _, _)| e <= within)
            .map(|(e, within, a, b)| (e / within, a, b))
            .min_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
        let (a, b) = match best {
            Some((_, a, b)) => (a, b),
            None => {
                let Some(a) = (0..np).find(|a| cross.count[*a] == 0) else {
                    break;
                };
                let mean = model.gauss[cross.parts[a]].mean;
                let nearest = (0..prob.x.len())
                    .filter(|v| labels[*v] != cross.parts[a])
                    .min_by(|u, v| {
                        (prob.x[*u] - mean)
                            .norm_squared()
                            .total_cmp(&(prob.x[*v] - mean).norm_squared())
                    });
                let Some(b) =
                    nearest.and_then(|v| cross.parts.iter().position(|p| *p == labels[v]))
                else {
                    break;
                };
                (a, b)
            }
        };
        merges.push((cross.parts[b], cross.parts[a]));
        cross.absorb(a, b);
    }
    merges
}

/// The pair of parts touching along the surface that one motion carries as well as their
/// two, as `(into, from)`: for every such pair, their vertices together are refitted
/// over the history ([`HistoryScene::fit`], from either part's motion, per frame the
/// cheaper), and the pair whose joint fit costs the least more than their own motions
/// (the worst run's mean squared excess per vertex) goes, if within the bound of
/// [`plan_absorb`] for the pair's size, into the larger. Two pieces of a part symmetric
/// about an axis that turned about it differently carry each other's vertices off the
/// surface, and no motion of one carries the other; one motion carries both (the dancer's
/// thigh and forearm each in two halves along their length, turned about their axes from
/// each other: through `synth` files at seed 1, 15 parts for 13).
pub(crate) fn plan_union(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    cache: &mut UnionCache,
) -> Option<(usize, usize)> {
    let graph = Surface::of(prob)?;
    let touching = touching_parts(&graph, labels, &model.retired);
    let members = members(labels, prob.k);
    let of = |q: usize| -> Vec<RigidTransform> { motion.iter().map(|f| f[q]).collect() };
    let pairs: Vec<Joint> = (0..prob.k)
        .filter(|a| !model.retired[*a])
        .flat_map(|a| {
            touching[a]
                .iter()
                .filter(move |b| **b > a)
                .map(move |b| (a, *b))
        })
        .filter(|(a, b)| !members[*a].is_empty() && !members[*b].is_empty())
        .map(|(a, b)| Joint {
            parts: (a, b),
            vertices: (members[a].clone(), members[b].clone()),
            motion: (of(a), of(b)),
            excess: None,
        })
        .collect();
    let summed = |vertices: &[usize], m: &[RigidTransform]| -> Vec<Real> {
        let costs = scene.costs(prob, vertices, m);
        costs.iter().map(|c| c.iter().sum()).collect()
    };
    let known = std::mem::take(&mut cache.0);
    let searched: Vec<Joint> = pairs
        .into_par_iter()
        .map(|mut joint| {
            if let Some(seen) = known.iter().find(|s| s.same(&joint)) {
                joint.excess = seen.excess;
                return joint;
            }
            let (va, vb) = &joint.vertices;
            let (ma, mb) = &joint.motion;
            let union: Vec<usize> = va.iter().chain(vb).copied().collect();
            let (a, b) = (summed(va, ma), summed(vb, mb));
            let (from_a, from_b) = (
                summed(&union, &scene.fit(prob, &union, ma)),
                summed(&union, &scene.fit(prob, &union, mb)),
            );
            let excess: Vec<Real> = (0..motion.len())
                .map(|f| from_a[f].min(from_b[f]) - a[f] - b[f])
                .collect();
            joint.excess = Some(worst_run(&excess, union.len()));
            joint
        })
        .collect();
    let bound = |count: usize| UNION_SHARE * scene.weak_excess(count, prob.x.len()) * limit * limit;
    let best = searched
        .iter()
        .filter_map(|j| {
            let n = j.vertices.0.len() + j.vertices.1.len();
            let (e, within) = (j.excess?, bound(n));
            (e <= within).then_some((e / within, j.parts))
        })
        .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    cache.0 = searched;
    let (_, (a, b)) = best?;
    Some(if members[a].len() >= members[b].len() {
        (a, b)
    } else {
        (b, a)
    })
}

/// The share of [`plan_absorb`]'s bound that a pair's joint fit must keep within for
/// [`plan_union`]. One motion fits two parts that move apart a little about as well as
/// their own (through `synth` files, seed 3, the dancer's pelvis and thigh at 0.66 of the
/// bound, split again at once; its shin and foot at 0.74); the halves of a thigh and of a
/// forearm came within 0.3–0.5.
const UNION_SHARE: Real = 0.5;

/// One pair's joint fit for [`plan_union`]: the two parts, their vertices and motions, and
/// the excess found.
struct Joint {
    parts: (usize, usize),
    vertices: (Vec<usize>, Vec<usize>),
    motion: (Vec<RigidTransform>, Vec<RigidTransform>),
    excess: Option<Real>,
}

impl Joint {
    /// The same parts, vertices and motions: the same excess.
    fn same(&self, other: &Joint) -> bool {
        self.parts == other.parts && self.vertices == other.vertices && self.motion == other.motion
    }
}

/// The joint fits [`plan_union`] already made in one history refit: a pair whose
/// vertices and motions are as they were is not fitted again after another pair merged.
#[derive(Default)]
pub(crate) struct UnionCache(Vec<Joint>);

/// How many standard errors a vertex's per-frame cost under its part's motion must lie
/// above its cost under the best motion for [`relabel_vertices`] to move it: near a hinge
/// both motions carry a vertex about equally, and the sampling decides each frame.
const RELABEL_Z: Real = 3.0;
/// The frames that the second test of [`relabel_vertices`] leaves out, those where the
/// vertex's own part costs the most more: a frame or two where a part's motion slipped
/// must not relabel its vertices.
const RELABEL_TRIM: usize = 2;

/// Moves vertices to the active part whose motion carries them best over the whole
/// history. A vertex moves when its own part's motion costs more, frame by frame, than
/// the best one's, by [`RELABEL_Z`] standard errors of the mean difference, or when
/// the best motion carries it within the bound that makes a part one of its candidates
/// in [`settle_ambiguous`] ([`AMBIGUOUS_EXCESS`] × the evidence scale² × the frames)
/// and its own part costs more than that bound beyond the best, without the
/// [`RELABEL_TRIM`] frames where it costs the most more. The second test is for a
/// motion that parts from the best only late in the sequence: it differs in too few
/// frames for the standard error, however far. On the noisy cylinder with `auto` at
/// seed 2, a strip of the top and of the bottom along the hinges' axis (where the
/// point-to-plane cost barely sees the bend) went to the middle with a part merged into
/// it; the top bends from frame 11 on, and its strip cost the middle's motion up to
/// 3 × the bound more, in the last frames alone. A moving vertex gets its summed cost
/// under every active part's motion into its motion evidence, as the excess over its
/// best on the scale of the limit or the sample spacing, whichever is larger, so that β
/// follows. A split looks only at the part it splits: the dancer's pelvis, split from its
/// left thigh, still had a third of its vertices with the torso and the right thigh.
/// Without the guard on the best motion's cost the second test moved vertices that no
/// motion carries (RobotExpressive *Running* at seed 2: the right arm's part took
/// vertices of the body and its error rose from 1.6 % to 3.6 %).
pub(crate) fn relabel_vertices(
    prob: &Problem,
    model: &mut Model,
    labels: &[usize],
    scene: &HistoryScene,
    cross: &CrossCosts,
    motion: &[Vec<RigidTransform>],
    limit: Real,
) {
    let k = prob.k;
    let s2 = scene.evidence_scale2(limit);
    // Each vertex's best part and its summed cost there.
    let best_of = |v: usize| {
        (0..cross.parts.len())
            .map(|p| (cross.totals[p][v], p))
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
            .map(|(total, p)| (cross.parts[p], total))
    };
    let movers: Vec<(usize, Real)> = (0..prob.x.len())
        .filter_map(|v| {
            best_of(v)
                .filter(|(b, _)| *b != labels[v])
                .map(|(b, total)| (v, b, total))
        })
        .filter(|&(v, best, best_total)| {
            let under = |part: usize| -> Vec<Real> {
                let m: Vec<RigidTransform> = motion.iter().map(|f| f[part]).collect();
                scene
                    .costs(prob, &[v], &m)
                    .into_iter()
                    .map(|c| c[0])
                    .collect()
            };
            let diff: Vec<Real> = under(labels[v])
                .iter()
                .zip(under(best))
                .map(|(own, b)| own - b)
                .collect();
            let bound = AMBIGUOUS_EXCESS * s2 * diff.len() as Real;
            moves_vertex(diff, best_total, bound)
        })
        .map(|(v, _, total)| (v, total))
        .collect();
    let lambda = prob.params.motion_evidence.max(1.0);
    for (v, best) in movers {
        let row = &mut model.evidence[v * k..(v + 1) * k];
        for (t, &part) in cross.totals.iter().zip(&cross.parts) {
            row[part] -= lambda * (t[v] - best) / (2.0 * s2);
        }
    }
}

/// Whether [`relabel_vertices`] moves a vertex, given per frame its cost under its own
/// part's motion less that under the best (`diff`), its summed cost under the best
/// (`best_total`) and the settling's ambiguity bound over the frames (`bound`).
fn moves_vertex(diff: Vec<Real>, best_total: Real, bound: Real) -> bool {
    let n = diff.len() as Real;
    let mean = diff.iter().sum::<Real>() / n;
    let var = diff.iter().map(|d| (d - mean).powi(2)).sum::<Real>() / (n - 1.0).max(1.0);
    let steady = mean > 0.0 && mean * mean * n > RELABEL_Z * RELABEL_Z * var;
    steady || (best_total <= bound && trimmed_sum(diff, RELABEL_TRIM) > bound)
}

/// The sum of `values` without its `trim` largest.
fn trimmed_sum(mut values: Vec<Real>, trim: usize) -> Real {
    values.sort_by(|a, b| b.total_cmp(a));
    values.iter().skip(trim).sum()
}

/// How much more than the least a candidate motion of a part may cost in a frame, per
/// vertex and in units of the evidence scale² ([`HistoryScene::evidence_scale2`]), for
/// [`refit_parts`] to count it as tied with the least: of tied candidates the one nearest
/// to the frame before's motion wins. At 0.1 ([`AMBIGUOUS_EXCESS`]) it took
/// candidates that the data tells apart for ties: the arm's mean soft error with `auto`
/// rose from 0.22 to 0.41 % (seed 1).
const TIED_EXCESS: Real = 0.025;

/// How far a part's motion may carry a vertex beyond the best motion, on average per
/// frame and in units of the evidence scale² ([`HistoryScene::evidence_scale2`]), for
/// the part to remain one of the vertex's candidates in [`settle_ambiguous`]. A tenth:
/// at a third (or more) nearly every vertex of the dancer had two candidates and few
/// anchors were left; at 0.03 the sampling's noise alone made many single candidates.
const AMBIGUOUS_EXCESS: Real = 0.1;

/// Where the motion cannot tell the parts apart, the surface does. Each vertex's
/// candidates are the active parts whose motion carries it within [`AMBIGUOUS_EXCESS`]
/// of the best over the history; a vertex with one candidate, already its label,
/// anchors that part. A vertex with several candidates that no anchor of its own part
/// reaches along the surface (through vertices of which the part is a candidate too)
/// goes to the candidate whose anchors are nearest ([`nearest_anchor`]). The dancer's
/// pelvis front, moved along its own surface by the thigh's motion (which the
/// point-to-plane cost does not see), is carried within the noise by both, was labelled
/// with the thigh, and is cut off from the thigh's anchors: it goes to the pelvis, whose
/// anchors it touches. Where the part's own anchors do reach the vertex (both sides of a
/// hinge on one connected surface) its label stays: the nearest anchor would put the
/// boundary halfway between the parts' anchors, not where the motions part (the
/// L-junction arm lost 0.1 of ARI that way), and a piece of the mesh that no anchor
/// reaches keeps its labels. Needs the surface graph; returns `(vertex, part)` for each
/// vertex whose label changes.
pub(crate) fn settle_ambiguous(
    prob: &Problem,
    labels: &[usize],
    scene: &HistoryScene,
    cross: &CrossCosts,
    limit: Real,
) -> Vec<(usize, usize)> {
    let Some(graph) = Surface::of(prob) else {
        return Vec::new();
    };
    let n = prob.x.len();
    let frames = cross.by_label.len() as Real;
    let bound = AMBIGUOUS_EXCESS * scene.evidence_scale2(limit) * frames;
    let candidates: Vec<Vec<usize>> = (0..n)
        .map(|v| {
            let total = |p: usize| cross.totals[p][v];
            let best = (0..cross.parts.len())
                .map(total)
                .fold(Real::INFINITY, Real::min);
            (0..cross.parts.len())
                .filter(|p| total(*p) - best <= bound)
                .map(|p| cross.parts[p])
                .collect()
        })
        .collect();
    nearest_anchor(&graph, labels, &candidates, prob.k)
}

/// Vertices cut off along the surface from the rest of their part: for each active part,
/// every connected piece of its vertices (along the surface, through vertices of the
/// part) but its largest goes, vertex by vertex, to whichever of its part and the parts
/// that the piece touches carries it best over the history. A piece that touches no
/// other part keeps its label (a part may hold several pieces of a mesh that is not one
/// surface). On the Fox *Run* clip (290 welded vertices) a part of 38 vertices scattered
/// over six pieces of the shoulder, back and hind leg, fitted to all of them and right
/// for none, and pieces of the thigh left with the hip's part were 5 % to 20 % of the
/// diagonal off. Needs the surface graph; returns `(vertex, part)` for each vertex whose
/// label changes.
pub(crate) fn settle_strays(
    prob: &Problem,
    labels: &[usize],
    cross: &CrossCosts,
) -> Vec<(usize, usize)> {
    let Some(graph) = Surface::of(prob) else {
        return Vec::new();
    };
    let index: Vec<Option<usize>> = (0..prob.k)
        .map(|part| cross.parts.iter().position(|p| *p == part))
        .collect();
    let mut moves = Vec::new();
    for (piece, touching) in stray_pieces(&graph, labels, prob.k) {
        let own = labels[piece[0]];
        let options: Vec<usize> = std::iter::once(own)
            .chain(touching)
            .filter(|p| index[*p].is_some())
            .collect();
        for &v in &piece {
            let best = options
                .iter()
                .copied()
                .min_by(|a, b| {
                    let cost = |p: usize| cross.totals[index[p].expect("an active part")][v];
                    cost(*a).total_cmp(&cost(*b)).then(a.cmp(b))
                })
                .unwrap_or(own);
            if best != own {
                moves.push((v, best));
            }
        }
    }
    moves
}

/// How far, over the history, per frame with points and in units of the evidence scale²,
/// the best candidate of a blended vertex must cost less than every other for
/// [`plan_boundaries`] to give the vertex to it: the refit's tie margin.
const BOUNDARY_EXCESS: Real = TIED_EXCESS;
/// A vertex whose largest β is below this is blended between parts for
/// [`plan_boundaries`] …
const BLENDED: Real = 0.99;
/// … and the parts with at least this much of its β are its candidates.
const BLEND_FLOOR: Real = 1e-3;

/// Per vertex, where its largest β (`beta`, row-major V × `k`) is under [`BLENDED`], the
/// parts with at least [`BLEND_FLOOR`] of it; nothing for the others.
pub(crate) fn blended_parts(beta: &[Real], k: usize) -> Vec<Vec<usize>> {
    beta.chunks(k)
        .map(|row| {
            if row.iter().copied().fold(0.0, Real::max) < BLENDED {
                (0..k).filter(|j| row[*j] >= BLEND_FLOOR).collect()
            } else {
                Vec::new()
            }
        })
        .collect()
}

/// The part that carries each vertex blended between parts best when the cost sees what
/// the vertex leaves uncovered, where that is clear. A blended vertex (`blend[v]`: the
/// parts with at least [`BLEND_FLOOR`] of its β where its largest is under [`BLENDED`])
/// has those parts as candidates, with its own and those of its neighbours along the
/// surface; the vertices at its reference position go with it. Per frame, a candidate
/// costs the vertices' own cost under its motion ([`HistoryScene::frame_costs`]) plus,
/// for every observation within the clip of where any candidate puts them, the squared
/// distance (clipped) to the nearest other vertex of the mesh deformed by `labels`, or
/// to them where the candidate puts them. Returns `(vertex, part)` for each blended
/// vertex whose best candidate costs [`BOUNDARY_EXCESS`] less than every other over the
/// history (its own part may be the best: β then follows it sharply). With `every`, each
/// vertex on a boundary between parts (one whose neighbours along the surface are of
/// another part), blended or not, is settled the same way.
///
/// The vertices' own cost cannot place a vertex on the ring of a hinge: the two motions
/// put it on observed surface either way (on the ring of one part or of the other), and
/// only the observations that its true place leaves uncovered tell them apart. On the
/// noisy cylinder with `auto`, seeds 1–3, the end's vertices near the joints were
/// blended with the middle up to half and half, up to 15 % of the diagonal off in the
/// last frames (worst soft error 0.20 / 0.39 / 0.42 %, the hard error 0.15 / 0.28 /
/// 0.32 %). The vertices at one position go together because each copy left behind
/// covers the place the others leave (the Fox: 1728 vertices at 290 positions). Without
/// `every`, vertices that are not blended stay: given to the best candidate too, labelled
/// vertices moved the CesiumMan's legs where they cross, and at seed 3 a leg went 27 %
/// off in frame 23 (5.3 % now, the part that lost 5 vertices refitted 38 % off in that
/// frame); `every` is for the end, when no motion is refitted any more.
#[allow(clippy::too_many_arguments)]
pub(crate) fn plan_boundaries(
    prob: &Problem,
    labels: &[usize],
    blend: &[Vec<usize>],
    retired: &[bool],
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    every: bool,
) -> Vec<(usize, usize)> {
    let Some(graph) = Surface::of(prob) else {
        return Vec::new();
    };
    let n = prob.x.len();
    // The vertices at one position (a glTF seam, a flat-shaded corner), welded as the
    // surface graph welds them, move together: each copy left behind would cover the
    // place the others leave.
    let groups = weld(prob.x)
        .1
        .into_iter()
        .map(|g| g.into_iter().map(|v| v as usize).collect::<Vec<usize>>());
    // Each group to settle with its candidates: every part its vertices, their
    // neighbours or their blends have.
    let settling: Vec<(Vec<usize>, Vec<usize>)> = groups
        .filter_map(|group| {
            let mut candidates: Vec<usize> = group
                .iter()
                .flat_map(|&v| {
                    graph
                        .around(v)
                        .map(|u| labels[u])
                        .chain(blend[v].iter().copied())
                        .chain(std::iter::once(labels[v]))
                })
                .filter(|p| !retired[*p])
                .collect();
            candidates.sort_unstable();
            candidates.dedup();
            let blended = every || group.iter().any(|v| !blend[*v].is_empty());
            (blended && candidates.len() > 1).then_some((group, candidates))
        })
        .collect();
    if settling.is_empty() {
        return Vec::new();
    }
    let clip2 = scene.clip2;
    let per_frame = (0..scene.frames.len())
        .into_par_iter()
        .filter(|f| !scene.frames[*f].points.is_empty())
        .map(|f| {
            let targets = &scene.frames[f];
            let deformed: Vec<Vec3> = (0..n)
                .map(|v| motion[f][labels[v]].apply(&prob.x[v]))
                .collect();
            let mesh = Targets::new(&deformed);
            settling
                .iter()
                .map(|(group, candidates)| {
                    let x = prob.x[group[0]];
                    let at: Vec<Vec3> =
                        candidates.iter().map(|c| motion[f][*c].apply(&x)).collect();
                    let mut near: Vec<usize> = at
                        .iter()
                        .flat_map(|p| {
                            targets
                                .tree
                                .within_unsorted::<SquaredEuclidean>(&as_array(p), clip2)
                                .into_iter()
                                .map(|m| m.item as usize)
                        })
                        .collect();
                    near.sort_unstable();
                    near.dedup();
                    // Each nearby observation with its squared distance (clipped) to the
                    // nearest vertex outside the group.
                    let beyond = std::num::NonZero::new(group.len() + 1).expect("not 0");
                    let others: Vec<(Vec3, Real)> = near
                        .iter()
                        .map(|&o| {
                            let q = targets.points[o];
                            let d = mesh
                                .tree
                                .nearest_n::<SquaredEuclidean>(&as_array(&q), beyond)
                                .into_iter()
                                .find(|m| !group.contains(&(m.item as usize)))
                                .map_or(clip2, |m| m.distance);
                            (q, d.min(clip2))
                        })
                        .collect();
                    candidates
                        .iter()
                        .zip(&at)
                        .map(|(c, p)| {
                            let own: Real = scene
                                .frame_costs(prob, group, f, &motion[f][*c])
                                .iter()
                                .sum();
                            let uncovered: Real = others
                                .iter()
                                .map(|(q, d)| d.min((q - p).norm_squared()))
                                .sum();
                            own + uncovered
                        })
                        .collect::<Vec<Real>>()
                })
                .collect::<Vec<_>>()
        })
        .collect::<Vec<_>>();
    // Summed in frame order, so that the result does not depend on the thread count.
    let mut totals: Vec<Vec<Real>> = settling.iter().map(|(_, c)| vec![0.0; c.len()]).collect();
    for frame in per_frame {
        for (sum, costs) in totals.iter_mut().zip(frame) {
            for (s, c) in sum.iter_mut().zip(costs) {
                *s += c;
            }
        }
    }
    let observed = scene.frames.iter().filter(|t| !t.points.is_empty()).count();
    let margin = BOUNDARY_EXCESS * scene.evidence_scale2(limit) * observed as Real;
    let mut moves = Vec::new();
    for ((group, candidates), cost) in settling.iter().zip(totals) {
        let Some((best, least)) = cost
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1).then(a.0.cmp(&b.0)))
            .map(|(i, c)| (i, *c))
        else {
            continue;
        };
        let next = cost
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != best)
            .map(|(_, c)| *c)
            .fold(Real::INFINITY, Real::min);
        if next - least <= margin {
            continue;
        }
        for &v in group.iter().filter(|v| every || !blend[**v].is_empty()) {
            moves.push((v, candidates[best]));
        }
    }
    moves.sort_unstable();
    moves
}

/// A part to dissolve ([`plan_dissolve`]).
pub(crate) struct Dissolve {
    /// The part that goes.
    pub part: usize,
    /// Each of its vertices with the touching part that takes it.
    pub moves: Vec<(usize, usize)>,
    /// The part that takes most of them (of equal counts the lower).
    pub into: usize,
}

/// The part whose vertices the parts touching it along the surface carry, each vertex by
/// whichever of them carries it best over the history, within the bound a split's weak
/// side must pass ([`HistoryScene::weak_excess`] × `limit²`, over the worst run of frames),
/// or that has fewer vertices than a split's side may have: of those, the one with the
/// least excess relative to its bound, with the touching part that takes each of its
/// vertices ([`taker`]: the motions decide where they differ, the surface where they do
/// not). [`plan_absorb`] asks the same of one part's motion for all of a part's vertices,
/// before the splits; after them and the relabel, a part may be left straddling a joint
/// with each side carried by its own neighbour (the dancer at seed 2: 28 and 42 vertices
/// across the elbows, 0.15 and 0.23 of the bound), or hold a piece of a part that the
/// rest of it carries (a foot in two halves, 0.70 of the bound, seed 1). A part that
/// touches no other part stays. With `small_only`, only the parts smaller than a split's
/// side are considered (to free a slot for a split at a fixed K). `labels`: each vertex's
/// part; `motion[f][k]`: part k's transform in final frame f. Needs the surface graph.
pub(crate) fn plan_dissolve(
    prob: &Problem,
    model: &Model,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    small_only: bool,
) -> Option<Dissolve> {
    let graph = Surface::of(prob)?;
    let touching = touching_parts(&graph, labels, &model.retired);
    let members = members(labels, prob.k);
    let of = |q: usize| -> Vec<RigidTransform> { motion.iter().map(|m| m[q]).collect() };
    let min_side = min_side(prob.x.len());
    let ambiguous = AMBIGUOUS_EXCESS * scene.evidence_scale2(limit) * motion.len() as Real;
    let candidates: Vec<usize> = (0..prob.k)
        .filter(|j| !model.retired[*j] && !members[*j].is_empty() && !touching[*j].is_empty())
        .filter(|j| !small_only || members[*j].len() < min_side)
        .collect();
    let plans: Vec<(Real, Dissolve)> = candidates
        .par_iter()
        .filter_map(|&part| {
            let vertices = &members[part];
            let own = scene.costs(prob, vertices, &of(part));
            let others: Vec<Vec<Vec<Real>>> = touching[part]
                .iter()
                .map(|&q| scene.costs(prob, vertices, &of(q)))
                .collect();
            // `totals[i][q]`: vertex i's summed cost under the q-th touching part's motion.
            let totals: Vec<Vec<Real>> = (0..vertices.len())
                .map(|i| {
                    others
                        .iter()
                        .map(|c| c.iter().map(|f| f[i]).sum())
                        .collect()
                })
                .collect();
            // Whether the part's motion is needed: each vertex under the touching part whose
            // motion carries it best.
            let best: Vec<usize> = totals
                .iter()
                .map(|t| {
                    (0..t.len())
                        .min_by(|a, b| t[*a].total_cmp(&t[*b]).then(a.cmp(b)))
                        .expect("a touching part")
                })
                .collect();
            let excess: Vec<Real> = (0..own.len())
                .map(|f| {
                    best.iter()
                        .enumerate()
                        .map(|(i, &q)| others[q][f][i] - own[f][i])
                        .sum()
                })
                .collect();
            let bound = scene.weak_excess(vertices.len(), prob.x.len()) * limit * limit;
            let ratio = worst_run(&excess, vertices.len()) / bound;
            if ratio > 1.0 && vertices.len() >= min_side {
                return None;
            }
            let inside: Vec<bool> = labels.iter().map(|l| *l == part).collect();
            let pick = takers(
                prob,
                &graph,
                labels,
                &members,
                (vertices, &inside),
                &touching[part],
                &totals,
                ambiguous,
            );
            let mut taken = vec![0usize; others.len()];
            for &q in &pick {
                taken[q] += 1;
            }
            let most = (0..taken.len())
                .max_by(|a, b| taken[*a].cmp(&taken[*b]).then(b.cmp(a)))
                .expect("a touching part");
            let moves = vertices
                .iter()
                .zip(&pick)
                .map(|(&v, &q)| (v, touching[part][q]))
                .collect();
            Some((
                ratio,
                Dissolve {
                    part,
                    moves,
                    into: touching[part][most],
                },
            ))
        })
        .collect();
    plans
        .into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.part.cmp(&b.1.part)))
        .map(|(_, plan)| plan)
}

/// Where the vertices of `set`, a part merged whole into another, go: each to the part
/// ([`taker`]) that takes it among those touching the set along the surface (the one it
/// was merged into among them), by their motions where they differ and by the surface,
/// through the set, where they do not, as [`plan_dissolve`] gives a dissolved part's
/// vertices; but a vertex that the motion of the part it is in now carries within
/// [`AMBIGUOUS_EXCESS`] of the best moves only where the surface within the set takes it
/// to another part ([`nearer_in_set`]), and where more than half of the set would move
/// by the motions, none does. `labels`: each vertex's part now; returns `(vertex, part)`
/// for each vertex whose label changes. Needs the surface graph.
pub(crate) fn plan_redistribute(
    prob: &Problem,
    labels: &[usize],
    scene: &HistoryScene,
    motion: &[Vec<RigidTransform>],
    limit: Real,
    set: &[usize],
) -> Vec<(usize, usize)> {
    let Some(graph) = Surface::of(prob) else {
        return Vec::new();
    };
    let mut inside = vec![false; prob.x.len()];
    for &v in set {
        inside[v] = true;
    }
    let mut touching: Vec<usize> = set
        .iter()
        .flat_map(|&v| graph.around(v))
        .filter(|u| !inside[*u])
        .map(|u| labels[u])
        .collect();
    touching.sort_unstable();
    touching.dedup();
    if touching.len() < 2 {
        return Vec::new();
    }
    // `cost[i][q]`: vertex i's summed cost under the q-th touching part's motion.
    let by_part: Vec<Vec<Real>> = touching
        .iter()
        .map(|&q| {
            let m: Vec<RigidTransform> = motion.iter().map(|f| f[q]).collect();
            totals(&scene.costs(prob, set, &m), set.len())
        })
        .collect();
    let cost: Vec<Vec<Real>> = (0..set.len())
        .map(|i| by_part.iter().map(|t| t[i]).collect())
        .collect();
    let ambiguous = AMBIGUOUS_EXCESS * scene.evidence_scale2(limit) * motion.len() as Real;
    let pick = takers(
        prob,
        &graph,
        labels,
        &members(labels, prob.k),
        (set, &inside),
        &touching,
        &cost,
        ambiguous,
    );
    // Each vertex's candidates: the touching parts that carry it within the ambiguity of
    // the best.
    let candidates: Vec<Vec<usize>> = cost
        .iter()
        .map(|c| {
            let best = c.iter().copied().fold(Real::INFINITY, Real::min);
            (0..touching.len())
                .filter(|q| c[*q] - best <= ambiguous)
                .collect()
        })
        .collect();
    let own: Vec<Option<usize>> = set
        .iter()
        .map(|&v| touching.iter().position(|p| *p == labels[v]))
        .collect();
    let by_surface = nearer_in_set(&graph, set, &candidates, &own, touching.len());
    // `(vertex, part, by motion)`.
    let moves: Vec<(usize, usize, bool)> = set
        .iter()
        .enumerate()
        .filter_map(
            |(i, &v)| match own[i].filter(|o| candidates[i].contains(o)) {
                // The part it is in carries it within the ambiguity of the best: there the
                // motions cannot decide, and the surface outside the set would put the
                // boundary where the parts' other vertices are, not where the motions part
                // (the arm with `auto`, seed 3: the whole beam of the boom, merged into the
                // boom, gave its 133 vertices over the column to the column, ARI 0.999 →
                // 0.896). The surface within the set may move it ([`nearer_in_set`]).
                Some(_) => by_surface[i].map(|r| (v, touching[r], false)),
                None => (touching[pick[i]] != labels[v]).then_some((v, touching[pick[i]], true)),
            },
        )
        .collect();
    // A merged part that its neighbours' motions would mostly take is no sliver of them:
    // the merge stands (RobotExpressive *Running*, seed 1: the body's part, merged into
    // the head's, went nearly all to the arms and legs, worst soft error 2.07 → 3.09 %).
    // What the surface within the set moves does not count: the cylinder's strip is more
    // than half the top's and the bottom's.
    let by_motion = moves.iter().filter(|m| m.2).count();
    if 2 * by_motion > set.len() {
        return Vec::new();
    }
    moves.into_iter().map(|(v, q, _)| (v, q)).collect()
}

/// For each vertex of `set` that its part (`own`, an index into the parts) carries within
/// the ambiguity of the best (`candidates`, per vertex, the parts that do), the other
/// candidate, if any, whose anchors in the set are nearer along the surface than its own
/// part's: the anchors of a part are the set's vertices of which it is the only candidate,
/// and a path from them goes only through the set's vertices of which it is a candidate;
/// of equal distances the lower part wins. The noisy cylinder's strip along the hinges'
/// axis, merged whole into the middle, reaches from the bottom to the top, and near the
/// joints both sides' motions carry it: its vertices there go to the side whose anchors in
/// the strip are nearer (`auto`, seed 2: worst soft error 0.87 → 0.57 %, ARI 0.962 →
/// 0.991), where a part that has no anchor in the set (the column under the arm's beam)
/// takes nothing.
fn nearer_in_set(
    graph: &Surface,
    set: &[usize],
    candidates: &[Vec<usize>],
    own: &[Option<usize>],
    parts: usize,
) -> Vec<Option<usize>> {
    let mut position = vec![usize::MAX; graph.x.len()];
    for (i, &v) in set.iter().enumerate() {
        position[v] = i;
    }
    let of = |v: usize| candidates.get(position[v]);
    let anchored: Vec<Vec<Real>> = (0..parts)
        .map(|q| {
            graph.distances(
                |v| of(v).is_some_and(|c| c == &[q]),
                |u| of(u).is_some_and(|c| c.contains(&q)),
            )
        })
        .collect();
    set.iter()
        .zip(candidates)
        .zip(own)
        .map(|((&v, c), own)| {
            let o = own.filter(|o| c.contains(o))?;
            c.iter()
                .copied()
                .min_by(|a, b| anchored[*a][v].total_cmp(&anchored[*b][v]).then(a.cmp(b)))
                .filter(|r| anchored[*r][v] < anchored[o][v])
        })
        .collect()
}

/// For each of `vertices` (the vertices `inside` marks), the part of `touching` that takes
/// it ([`taker`], an index into `touching`): by its summed history cost under each
/// (`cost[i][q]`), its distance to each along the surface through `inside`, and where none
/// reaches it, its distance to each part's nearest vertex outside. What [`plan_dissolve`]
/// and [`plan_redistribute`] share.
#[allow(clippy::too_many_arguments)]
fn takers(
    prob: &Problem,
    graph: &Surface,
    labels: &[usize],
    members: &[Vec<usize>],
    (vertices, inside): (&[usize], &[bool]),
    touching: &[usize],
    cost: &[Vec<Real>],
    ambiguous: Real,
) -> Vec<usize> {
    let reach: Vec<Vec<Real>> = touching
        .iter()
        .map(|&q| graph.distances(|v| labels[v] == q && !inside[v], |u| inside[u]))
        .collect();
    vertices
        .iter()
        .zip(cost)
        .map(|(&v, cost)| {
            let reach: Vec<Real> = reach.iter().map(|d| d[v]).collect();
            taker(&reach, cost, ambiguous, |q| {
                members[touching[q]]
                    .iter()
                    .filter(|&&u| !inside[u])
                    .map(|&u| (prob.x[u] - prob.x[v]).norm())
                    .fold(Real::INFINITY, Real::min)
            })
        })
        .collect()
}

/// Which of the parts touching a dissolved part takes one of its vertices (an index into
/// them), given each one's distance to it along the surface through the dissolved part
/// (`reach`, infinite where that does not reach it) and its summed history cost under each
/// one's motion (`totals`): of those that reach it (all of them where none does: a piece
/// of the mesh of its own), those that carry it within `ambiguous` of the best of them,
/// and of those the nearest, along the surface or, where none reaches it, by `apart` (the
/// distance to the part's nearest vertex); of equal distances the first. Near a joint both
/// motions carry a vertex about equally and the sampling decides the cost; and the cost is
/// blind to where on the observed surface a motion puts a vertex: by cost alone, twelve
/// vertices of the RobotExpressive's right leg and foot went to the body, whose motion
/// carried six of them 2–3 % less far than the leg's, across a piece of the dissolved part
/// that the body does not reach (*Running*, seed 1: mean soft error 2.00 % against 1.58 %).
fn taker(reach: &[Real], totals: &[Real], ambiguous: Real, apart: impl Fn(usize) -> Real) -> usize {
    let reached = reach.iter().any(|d| d.is_finite());
    let options = || (0..totals.len()).filter(|q| !reached || reach[*q].is_finite());
    let best = options().map(|q| totals[q]).fold(Real::INFINITY, Real::min);
    let distance = |q: usize| if reached { reach[q] } else { apart(q) };
    options()
        .filter(|q| totals[*q] - best <= ambiguous)
        .map(|q| (distance(q), q))
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
        .expect("the best option is within its own margin")
        .1
}

/// Each part's connected pieces along the surface (through vertices of the part) but its
/// largest (of equal sizes, the one with the lowest vertex), each with the other parts
/// that it touches, in order; pieces that touch no other part are left out.
fn stray_pieces(graph: &Surface, labels: &[usize], k: usize) -> Vec<(Vec<usize>, Vec<usize>)> {
    let n = labels.len();
    let mut piece_of = vec![usize::MAX; n];
    let mut pieces: Vec<Vec<usize>> = Vec::new();
    for start in 0..n {
        if piece_of[start] != usize::MAX {
            continue;
        }
        let id = pieces.len();
        piece_of[start] = id;
        let mut piece = vec![start];
        let mut next = 0;
        while next < piece.len() {
            let v = piece[next];
            next += 1;
            for u in graph.around(v) {
                if labels[u] == labels[start] && piece_of[u] == usize::MAX {
                    piece_of[u] = id;
                    piece.push(u);
                }
            }
        }
        piece.sort_unstable();
        pieces.push(piece);
    }
    // Pieces are found in order of their lowest vertex: the first of the largest wins.
    let mut largest: Vec<Option<usize>> = vec![None; k];
    for (id, piece) in pieces.iter().enumerate() {
        let slot = &mut largest[labels[piece[0]]];
        if slot.is_none_or(|l| pieces[l].len() < piece.len()) {
            *slot = Some(id);
        }
    }
    pieces
        .into_iter()
        .enumerate()
        .filter(|(id, piece)| largest[labels[piece[0]]] != Some(*id))
        .filter_map(|(_, piece)| {
            let own = labels[piece[0]];
            let mut touching: Vec<usize> = piece
                .iter()
                .flat_map(|&v| graph.around(v).map(|u| labels[u]))
                .filter(|l| *l != own)
                .collect();
            touching.sort_unstable();
            touching.dedup();
            (!touching.is_empty()).then_some((piece, touching))
        })
        .collect()
}

/// The welded surface graph (`neighbours[offsets[v]..offsets[v + 1]]`) over the
/// reference positions.
pub(crate) struct Surface<'a> {
    x: &'a [Vec3],
    offsets: &'a [u32],
    neighbours: &'a [u32],
}

impl<'a> Surface<'a> {
    /// The problem's graph, if it was built (the history passes run).
    pub(crate) fn of(prob: &'a Problem) -> Option<Self> {
        (prob.offsets.len() == prob.x.len() + 1).then_some(Self {
            x: prob.x,
            offsets: &prob.offsets,
            neighbours: &prob.neighbours,
        })
    }

    /// The vertices next to `v`.
    pub(crate) fn around(&self, v: usize) -> impl Iterator<Item = usize> + '_ {
        self.neighbours[self.offsets[v] as usize..self.offsets[v + 1] as usize]
            .iter()
            .map(|u| *u as usize)
    }

    /// Each vertex's distance along the surface (edge lengths summed) from the nearest
    /// `source` vertex, by paths that enter only vertices that may be passed `through`;
    /// infinite where none reaches.
    fn distances(
        &self,
        source: impl Fn(usize) -> bool,
        through: impl Fn(usize) -> bool,
    ) -> Vec<Real> {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let n = self.x.len();
        let mut d = vec![Real::INFINITY; n];
        let mut heap = BinaryHeap::new();
        for v in (0..n).filter(|v| source(*v)) {
            d[v] = 0.0;
            heap.push(Reverse((0u64, v)));
        }
        // Distances are non-negative, so their bit patterns order as they do.
        while let Some(Reverse((bits, v))) = heap.pop() {
            let dv = Real::from_bits(bits);
            if dv > d[v] {
                continue;
            }
            for u in self.around(v) {
                let du = dv + (self.x[u] - self.x[v]).norm();
                if du < d[u] && through(u) {
                    d[u] = du;
                    heap.push(Reverse((du.to_bits(), u)));
                }
            }
        }
        d
    }
}

/// For every vertex with several `candidates` (parts) that no anchor of its label
/// reaches, the candidate whose nearest anchor is nearest along the surface (edge
/// lengths summed; a path from part k's anchor goes only through vertices that have k as
/// a candidate); a vertex that no candidate's anchor reaches keeps its label. Anchors of
/// part k: the vertices labelled k whose only candidate is k. Of equal distances the
/// lower part wins. Returns `(vertex, part)`.
fn nearest_anchor(
    graph: &Surface,
    labels: &[usize],
    candidates: &[Vec<usize>],
    k: usize,
) -> Vec<(usize, usize)> {
    let n = labels.len();
    let dist: Vec<Vec<Real>> = (0..k)
        .into_par_iter()
        .map(|part| {
            graph.distances(
                |v| labels[v] == part && candidates[v] == [part],
                |u| candidates[u].contains(&part),
            )
        })
        .collect();
    (0..n)
        .filter(|v| candidates[*v].len() > 1)
        .filter_map(|v| {
            candidates[v]
                .iter()
                .copied()
                .filter(|part| dist[*part][v].is_finite())
                .min_by(|a, b| dist[*a][v].total_cmp(&dist[*b][v]).then(a.cmp(b)))
                .filter(|part| *part != labels[v] && !dist[labels[v]][v].is_finite())
                .map(|part| (v, part))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use nalgebra::{Unit, UnitQuaternion};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::Frame;
    use crate::solver::sequence::initial_model;
    use crate::solver::state::Stages;
    use crate::solver::{Clusters, SolverParams};

    /// One frame per motion, observed at the vertices `x` moved by it, a time unit apart.
    fn observed_at_vertices(x: &[Vec3], motions: &[RigidTransform]) -> Vec<Frame> {
        motions
            .iter()
            .enumerate()
            .map(|(i, t)| Frame {
                time: i as Real,
                points: x.iter().map(|p| t.apply(p)).collect(),
            })
            .collect()
    }

    /// The problem of a solve with `params` (its stages as `solve` resolves them).
    fn problem<'a>(
        x: &'a [Vec3],
        triangles: &[[u32; 3]],
        frames: &'a [Frame],
        params: &'a SolverParams,
    ) -> Problem<'a> {
        Problem::new(x, triangles, frames, params, Stages::of(params, x.len()))
    }

    /// One part (every solve's stages refit it over the history, with the coverage).
    fn one_part_covered() -> SolverParams {
        SolverParams {
            clusters: Clusters::Count(1),
            ..SolverParams::default()
        }
    }

    /// An open tube about z: six rings of 18 vertices (20° apart), 0.35 apart, radius 1.
    fn tube() -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let (rings, around) = (6u32, 18u32);
        let x = (0..rings)
            .flat_map(|r| {
                (0..around).map(move |a| {
                    let angle = (a as Real * 20.0).to_radians();
                    Vec3::new(angle.cos(), angle.sin(), 0.35 * r as Real)
                })
            })
            .collect();
        let at = |r: u32, a: u32| r * around + a % around;
        let triangles = (0..rings - 1)
            .flat_map(|r| {
                (0..around).flat_map(move |a| {
                    [
                        [at(r, a), at(r, a + 1), at(r + 1, a + 1)],
                        [at(r, a), at(r + 1, a + 1), at(r + 1, a)],
                    ]
                })
            })
            .collect();
        (x, triangles)
    }

    /// The tube's upper three rings (part 1) bent about the x axis at the hinge between
    /// rings 2 and 3, 10° more each frame, the lower three (part 0) standing still, over
    /// `frames` frames: each vertex's part, each frame's two motions, and the frames, each
    /// vertex observed where its part's motion puts it.
    fn bent_tube(x: &[Vec3], frames: usize) -> (Vec<usize>, Vec<Vec<RigidTransform>>, Vec<Frame>) {
        let hinge = Vec3::new(0.0, 0.0, 0.875);
        let bend = |f: usize| {
            let rotation = UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vec3::x()),
                Real::to_radians(10.0 * f as Real),
            );
            RigidTransform {
                rotation,
                translation: hinge - rotation * hinge,
            }
        };
        let rings: Vec<usize> = (0..x.len()).map(|v| usize::from(v >= 54)).collect();
        let motion: Vec<Vec<RigidTransform>> = (0..frames)
            .map(|f| vec![RigidTransform::identity(), bend(f)])
            .collect();
        let observed = motion
            .iter()
            .enumerate()
            .map(|(f, m)| Frame {
                time: f as Real,
                points: x.iter().zip(&rings).map(|(p, j)| m[*j].apply(p)).collect(),
            })
            .collect();
        (rings, motion, observed)
    }

    #[test]
    fn observation_distances_are_the_clipped_distances_to_the_moved_shape() {
        // The tube's lower rings as a shape, moved; the observations are the whole tube
        // moved otherwise, so that some lie within the clip of the shape's box and some
        // far beyond it (where no query is made).
        let (x, triangles) = tube();
        let moved = RigidTransform {
            rotation: UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vec3::new(1.0, 2.0, 0.5)),
                0.7,
            ),
            translation: Vec3::new(0.3, -0.2, 0.4),
        };
        let seen = RigidTransform {
            rotation: UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vec3::y()), 0.4),
            translation: Vec3::new(0.1, 0.0, 0.2),
        };
        let frames = observed_at_vertices(&x, &[seen]);
        let params = one_part_covered();
        let prob = problem(&x, &triangles, &frames, &params);
        let clip = 0.4;
        let scene = HistoryScene::new(&prob, &[0], clip);
        let lower: Vec<usize> = (0..54).collect();
        let shape = Shape::new(&prob, &lower);
        let got = scene.observation_distances(&shape, 0, &moved);
        let mut clipped = 0;
        for (o, d) in frames[0].points.iter().zip(&got) {
            let want = lower
                .iter()
                .map(|&v| (moved.apply(&x[v]) - o).norm_squared())
                .fold(Real::INFINITY, Real::min)
                .min(clip * clip);
            assert!((d - want).abs() < 1e-12, "{o:?}: {d} against {want}");
            clipped += usize::from(want == clip * clip);
        }
        assert!(clipped > 0 && clipped < got.len(), "{clipped} clipped");
        let none = Shape::new(&prob, &[]);
        assert!(
            scene
                .observation_distances(&none, 0, &moved)
                .iter()
                .all(|d| *d == clip * clip)
        );
    }

    #[test]
    fn a_refit_the_data_cannot_tell_from_a_spin_follows_the_frames_before() {
        // The tube stands still, then moves by 0.5 along x in the last frame, observed at
        // its vertices. Its motion as found had it turned by 20° about its own axis in frame
        // 2: every vertex on another's observation, so the data cost the same.
        let (x, triangles) = tube();
        let shift = RigidTransform {
            rotation: UnitQuaternion::identity(),
            translation: Vec3::new(0.5, 0.0, 0.0),
        };
        let truth = [RigidTransform::identity(); 3]
            .into_iter()
            .chain([shift])
            .collect::<Vec<_>>();
        let frames = observed_at_vertices(&x, &truth);
        let params = one_part_covered();
        let prob = problem(&x, &triangles, &frames, &params);
        let model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        let limit = 0.01 * prob.diag;
        let scene = HistoryScene::new(&prob, &[0, 1, 2, 3], 2.5 * limit);
        let spin = RigidTransform {
            rotation: UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vec3::z()),
                Real::to_radians(20.0),
            ),
            translation: Vec3::zeros(),
        };
        let mut found = truth.clone();
        found[2] = spin;
        let all: Vec<usize> = (0..x.len()).collect();
        let costs =
            |m: &RigidTransform| -> Real { scene.frame_costs(&prob, &all, 2, m).iter().sum() };
        assert!(
            costs(&spin) < 1e-12,
            "the spin is invisible: {}",
            costs(&spin)
        );
        let mut motion: Vec<Vec<RigidTransform>> = found.iter().map(|t| vec![*t]).collect();
        refit_parts(
            &prob,
            &model,
            &vec![0; x.len()],
            &scene,
            &mut motion.iter_mut().collect::<Vec<_>>(),
            limit,
            None,
        );
        let p = Vec3::new(1.0, 0.0, 0.7);
        for (f, t) in truth.iter().enumerate() {
            let error = (motion[f][0].apply(&p) - t.apply(&p)).norm();
            assert!(error < 1e-6, "frame {f}: {error}");
        }
    }

    #[test]
    fn a_part_no_observation_sees_follows_the_part_it_touches() {
        // The bent tube, its upper rings (part 1) seen in frames 0 and 1 only: in frames 2
        // and 3 only the lower rings are observed. The motion found had the upper rings
        // laid onto the lower rings' observations in those frames, where they cost
        // nothing; no observation is the upper rings' own, so they keep their place on
        // the lower rings as in frame 1.
        let (x, triangles) = tube();
        let (rings, motion, mut frames) = bent_tube(&x, 4);
        for frame in &mut frames[2..] {
            frame.points = frame.points[..54].to_vec();
        }
        let params = SolverParams {
            clusters: Clusters::Count(2),
            ..SolverParams::default()
        };
        let prob = problem(&x, &triangles, &frames, &params);
        let model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        let limit = 0.01 * prob.diag;
        let scene = HistoryScene::new(&prob, &[0, 1, 2, 3], 2.5 * limit);
        let down = RigidTransform {
            rotation: UnitQuaternion::identity(),
            translation: Vec3::new(0.0, 0.0, -1.05),
        };
        let mut found = motion.clone();
        for m in &mut found[2..] {
            m[1] = down;
        }
        let upper: Vec<usize> = (54..x.len()).collect();
        assert!(
            scene
                .frame_costs(&prob, &upper, 2, &down)
                .iter()
                .sum::<Real>()
                < 1e-12,
            "laid on the lower rings, the upper ones cost nothing"
        );
        refit_parts(
            &prob,
            &model,
            &rings,
            &scene,
            &mut found.iter_mut().collect::<Vec<_>>(),
            limit,
            None,
        );
        let p = Vec3::new(1.0, 0.0, 1.4);
        for f in 0..4 {
            let want = motion[f.min(1)][1].apply(&p);
            let error = (found[f][1].apply(&p) - want).norm();
            assert!(error < 1e-6, "frame {f}: {error}");
        }
    }

    #[test]
    fn a_motion_out_and_back_in_one_frame_is_a_spike_a_fast_or_small_one_is_not() {
        let (x, triangles) = tube();
        let frames = vec![
            Frame {
                time: 0.0,
                points: x.clone(),
            };
            2
        ];
        let params = SolverParams::default();
        let prob = problem(&x, &triangles, &frames, &params);
        let sample: Vec<usize> = (0..x.len()).collect();
        let along = |step: Real, jump: Vec3| -> Vec<RigidTransform> {
            (0..5)
                .map(|f| RigidTransform {
                    rotation: UnitQuaternion::identity(),
                    translation: Vec3::new(step * f as Real, 0.0, 0.0)
                        + if f == 2 { jump } else { Vec3::zeros() },
                })
                .collect()
        };
        let scale2 = 1e-4;
        let jumped = along(0.1, Vec3::new(0.0, 1.0, 0.0));
        let (halfway, spike) = spike_at(&prob, &sample, &jumped, 2, scale2).expect("a spike");
        assert!((halfway.translation - Vec3::new(0.2, 0.0, 0.0)).norm() < 1e-12);
        assert!((spike - 1.0).abs() < 1e-9, "{spike}");
        for f in [0, 1, 3, 4] {
            assert!(
                spike_at(&prob, &sample, &jumped, f, scale2).is_none(),
                "frame {f}"
            );
        }
        // Fast but steady: every frame halfway between the frames beside it.
        let fast = along(1.0, Vec3::zeros());
        assert!((0..5).all(|f| spike_at(&prob, &sample, &fast, f, scale2).is_none()));
        // Out and back by 5 × the scale: 25 scale², under SPIKE_FLOOR; at a scale a third
        // as large, 225.
        let jitter = along(0.0, Vec3::new(0.0, 0.05, 0.0));
        assert!(spike_at(&prob, &sample, &jitter, 2, scale2).is_none());
        assert!(spike_at(&prob, &sample, &jitter, 2, scale2 / 9.0).is_some());
    }

    #[test]
    fn a_jump_out_and_back_settles_halfway_unless_the_frame_shows_it() {
        // The tube moves by 0.1 along x a frame; its motion as found jumps by 5 along y in
        // frame 2 (25 against SPIKE_FLOOR × the evidence scale², 12). Observed at its
        // vertices where it is (the jump goes back) or, the second time, where the jump
        // put it (the jump stays).
        let (x, triangles) = tube();
        let at = |f: usize| RigidTransform {
            rotation: UnitQuaternion::identity(),
            translation: Vec3::new(0.1 * f as Real, if f == 2 { 5.0 } else { 0.0 }, 0.0),
        };
        let truth: Vec<RigidTransform> = (0..5)
            .map(|f| RigidTransform {
                translation: Vec3::new(0.1 * f as Real, 0.0, 0.0),
                ..at(f)
            })
            .collect();
        let params = one_part_covered();
        let all: Vec<usize> = (0..x.len()).collect();
        let jumped: Vec<RigidTransform> = (0..5).map(at).collect();
        for (observed, expected) in [(&truth, truth[2]), (&jumped, at(2))] {
            let frames = observed_at_vertices(&x, observed);
            let prob = problem(&x, &triangles, &frames, &params);
            let limit = 0.01 * prob.diag;
            let scene = HistoryScene::new(&prob, &[0, 1, 2, 3, 4], 2.5 * limit);
            let mut current: Vec<Vec<RigidTransform>> = (0..5).map(|f| vec![at(f)]).collect();
            let shapes = vec![Shape::new(&prob, &all)];
            let mut columns = vec![Some(
                (0..5)
                    .map(|f| scene.observation_distances(&shapes[0], f, &current[f][0]))
                    .collect::<Vec<_>>(),
            )];
            let members = vec![all.clone()];
            let scale2 = scene.evidence_scale2(limit);
            settle_jumps(
                &prob,
                &scene,
                (&members, &shapes),
                &[0],
                (&mut current, &mut columns),
                scale2,
            );
            for f in 0..5 {
                let want = if f == 2 { expected } else { at(f) };
                let error = (current[f][0].translation - want.translation).norm();
                assert!(error < 1e-6, "frame {f}: {error}");
            }
            let column = &columns[0].as_ref().unwrap()[2];
            assert!(column.iter().all(|d| *d < 1e-9), "frame 2's column follows");
        }
    }

    /// A path of ten vertices a unit apart, and a separate edge (vertices 10, 11).
    struct PathAndEdge {
        x: Vec<Vec3>,
        offsets: Vec<u32>,
        neighbours: Vec<u32>,
    }

    impl PathAndEdge {
        fn new() -> Self {
            let x: Vec<Vec3> = (0..12).map(|i| Vec3::new(i as Real, 0.0, 0.0)).collect();
            let mut offsets = vec![0];
            let mut neighbours = Vec::new();
            for v in 0..12u32 {
                let around: &[u32] = match v {
                    0 => &[1],
                    9 => &[8],
                    10 => &[11],
                    11 => &[10],
                    _ => &[v - 1, v + 1],
                };
                neighbours.extend_from_slice(around);
                offsets.push(neighbours.len() as u32);
            }
            Self {
                x,
                offsets,
                neighbours,
            }
        }

        fn graph(&self) -> Surface<'_> {
            Surface {
                x: &self.x,
                offsets: &self.offsets,
                neighbours: &self.neighbours,
            }
        }
    }

    #[test]
    fn a_vertex_moves_where_its_part_parts_from_the_best_late_but_far() {
        let bound = 1.0;
        let frames = |late: &[Real]| -> Vec<Real> {
            let mut d = [0.01, -0.01].repeat(9);
            d.extend_from_slice(late);
            d
        };
        // A small excess in every frame: the standard error sees it.
        assert!(moves_vertex(vec![0.1; 22], 5.0, bound));
        // A large one in the last four frames alone: too few frames for the standard
        // error, past the bound without the two largest.
        let late = frames(&[0.5, 0.7, 1.0, 1.2]);
        assert!(moves_vertex(late.clone(), 0.5, bound));
        // … but not where the best motion does not carry the vertex either,
        assert!(!moves_vertex(late, 1.5, bound));
        // nor for a frame or two where the part's motion slipped,
        assert!(!moves_vertex(frames(&[0.0, 0.1, 8.0, 9.0]), 0.5, bound));
        // nor for noise about nothing.
        assert!(!moves_vertex(
            frames(&[0.02, -0.02, 0.01, -0.01]),
            0.5,
            bound
        ));
    }

    #[test]
    fn surface_distances_pass_only_where_allowed() {
        let fixture = PathAndEdge::new();
        let graph = fixture.graph();
        let d = graph.distances(|v| v == 0, |u| u != 5);
        assert_eq!(&d[..5], &[0.0, 1.0, 2.0, 3.0, 4.0]);
        assert!(d[5..].iter().all(|d| d.is_infinite()), "{d:?}");
        let d = graph.distances(|v| v == 0 || v == 9, |_| true);
        assert_eq!(d[4], 4.0);
        assert_eq!(d[6], 3.0);
        assert!(d[10].is_infinite() && d[11].is_infinite());
    }

    #[test]
    fn a_dissolved_vertex_goes_to_the_nearest_part_that_carries_it_about_as_well() {
        const FAR: Real = Real::INFINITY;
        let unused = |_: usize| -> Real { panic!("the surface reaches the vertex") };
        // Only a part that reaches it along the surface may take it, however well another
        // part's motion carries it.
        assert_eq!(taker(&[FAR, 2.0], &[0.0, 5.0], 1.0, unused), 1);
        // Of the parts about as good, the nearest; a clearly better one wins.
        assert_eq!(taker(&[3.0, 1.0], &[0.0, 0.5], 1.0, unused), 1);
        assert_eq!(taker(&[3.0, 1.0], &[0.0, 2.0], 1.0, unused), 0);
        assert_eq!(taker(&[1.0, 1.0], &[0.5, 0.0], 1.0, unused), 0);
        // Where none reaches it, every part is an option and nearness is by `apart`.
        let apart = |q: usize| [4.0, 1.0, 0.5][q];
        assert_eq!(taker(&[FAR, FAR, FAR], &[0.0, 0.5, 3.0], 1.0, apart), 1);
    }

    #[test]
    fn ambiguous_vertices_cut_off_from_their_part_go_to_the_part_that_reaches_them() {
        let fixture = PathAndEdge::new();
        let graph = fixture.graph();
        // Only part 0 carries 0–2 and 5, only part 1 carries 7–9; either carries 3, 4, 6
        // and the edge.
        let candidates: Vec<Vec<usize>> = (0..12)
            .map(|v| match v {
                0..=2 | 5 => vec![0],
                7..=9 => vec![1],
                _ => vec![0, 1],
            })
            .collect();
        let labels = vec![0, 0, 0, 1, 1, 0, 0, 1, 1, 1, 1, 1];
        // 3 and 4 are cut off from part 1's anchors by 5; 6 is next to both parts' anchors
        // and keeps its label; the edge has no anchor and keeps its labels.
        assert_eq!(
            nearest_anchor(&graph, &labels, &candidates, 2),
            vec![(3, 0), (4, 0)]
        );
        let mut six = labels.clone();
        six[6] = 1;
        assert_eq!(
            nearest_anchor(&graph, &six, &candidates, 2),
            vec![(3, 0), (4, 0)]
        );
    }

    #[test]
    fn an_ambiguous_vertex_of_a_merged_set_goes_to_the_nearer_anchor_in_the_set() {
        let fixture = PathAndEdge::new();
        let graph = fixture.graph();
        // The set is 1–8, in part 1. Only part 0 carries 1 and 2, only part 1 carries 6;
        // either carries 3–5 and 7; part 2 carries 8 alone or with part 1.
        let set: Vec<usize> = (1..9).collect();
        let candidates: Vec<Vec<usize>> = vec![
            vec![0],
            vec![0],
            vec![0, 1],
            vec![0, 1],
            vec![0, 1],
            vec![1],
            vec![1, 2],
            vec![2],
        ];
        let own = vec![Some(1); 8];
        // 3 is nearer to part 0's anchors (2) than to part 1's (6); 4 is halfway and stays,
        // 5 is nearer to its own part's; 7 is next to both 6 and 8 and stays. Vertices
        // whose part is no candidate (1, 2 and 8) are not this rule's.
        assert_eq!(
            nearer_in_set(&graph, &set, &candidates, &own, 3),
            vec![None, None, Some(0), None, None, None, None, None]
        );
        // Where part 1 carries 6 no better than part 2, its anchor is gone: part 0's anchors
        // reach 3–5 first, part 2's 6 and 7.
        let mut shared = candidates.clone();
        shared[5] = vec![1, 2];
        assert_eq!(
            nearer_in_set(&graph, &set, &shared, &own, 3),
            vec![
                None,
                None,
                Some(0),
                Some(0),
                Some(0),
                Some(2),
                Some(2),
                None
            ]
        );
        // A part with no anchor in the set takes nothing, however near it is outside.
        let candidates: Vec<Vec<usize>> = vec![vec![1], vec![1], vec![0, 1], vec![0, 1]];
        assert_eq!(
            nearer_in_set(&graph, &[0, 1, 2, 3], &candidates, &[Some(1); 4], 2),
            vec![None; 4]
        );
    }

    #[test]
    fn pieces_cut_off_from_their_part_are_strays_unless_they_touch_no_other_part() {
        let fixture = PathAndEdge::new();
        let graph = fixture.graph();
        // Part 0: 0–2 (its largest piece) and 4–5; part 1: 3, 6–9 (its largest) and the
        // edge, which touches no other part.
        let labels = vec![0, 0, 0, 1, 0, 0, 1, 1, 1, 1, 1, 1];
        assert_eq!(
            stray_pieces(&graph, &labels, 2),
            vec![(vec![3], vec![0]), (vec![4, 5], vec![1])]
        );
        // Of two largest pieces of equal size, the one with the lower vertex stays.
        let labels = vec![0, 0, 1, 1, 1, 1, 1, 0, 0, 1, 1, 1];
        assert_eq!(
            stray_pieces(&graph, &labels, 2),
            vec![(vec![7, 8], vec![1]), (vec![9], vec![0])]
        );
    }

    #[test]
    fn a_blended_vertex_on_a_hinge_goes_to_the_part_whose_motion_covers_its_place() {
        // The tube's upper three rings (part 1) bend about the x axis at the hinge between
        // rings 2 and 3, 10° more each frame; the lower three (part 0) stand still. Each
        // vertex is observed where its part's motion puts it. Vertex 58 (ring 3, at 80°
        // round, far from the axis) is blended between the two parts: part 0 keeps it on
        // observed surface too, but leaves the observation at its place uncovered.
        let (x, triangles) = tube();
        let (truth, motion, frames) = bent_tube(&x, 8);
        let params = SolverParams {
            clusters: Clusters::Count(2),
            ..one_part_covered()
        };
        let prob = problem(&x, &triangles, &frames, &params);
        let limit = 0.01 * prob.diag;
        let scene = HistoryScene::new(&prob, &(0..8).collect::<Vec<_>>(), 2.5 * limit);
        let mut labels = truth.clone();
        labels[58] = 0;
        let none = vec![Vec::new(); x.len()];
        let mut blend = none.clone();
        blend[58] = vec![0, 1];
        let retired = [false, false];
        let plan_every = |labels: &[usize],
                          blend: &[Vec<usize>],
                          motion: &[Vec<RigidTransform>],
                          every: bool| {
            plan_boundaries(&prob, labels, blend, &retired, &scene, motion, limit, every)
        };
        let plan = |labels: &[usize], blend: &[Vec<usize>], motion: &[Vec<RigidTransform>]| {
            plan_every(labels, blend, motion, false)
        };
        // Blended, it goes to part 1 whether labelled 0 or 1; not blended, it stays.
        assert_eq!(plan(&labels, &blend, &motion), vec![(58, 1)]);
        assert_eq!(plan(&truth, &blend, &motion), vec![(58, 1)]);
        assert_eq!(plan(&labels, &none, &motion), Vec::new());
        // With `every`, it goes to part 1 blended or not, and every other vertex of the
        // boundary settled stays with its part.
        let every = plan_every(&labels, &none, &motion, true);
        assert!(every.contains(&(58, 1)), "{every:?}");
        assert!(every.iter().all(|&(v, p)| p == truth[v]), "{every:?}");
        // Without a bend the two motions are one: nothing is clear.
        let still: Vec<Vec<RigidTransform>> = vec![vec![RigidTransform::identity(); 2]; 8];
        assert_eq!(plan(&labels, &blend, &still), Vec::new());
    }

    #[test]
    fn halves_turned_about_their_axis_are_one_part_a_hinge_is_two() {
        // The tube moves along x, observed at its vertices. Its two halves along its length
        // (part 0: 0° to 160° round, part 1: 180° to 340°) were found turned about its axis
        // by different multiples of 20° each frame: each half on observed surface, in
        // another's place. One motion carries the whole tube.
        let (x, triangles) = tube();
        let turned = |f: usize, degrees: Real| RigidTransform {
            rotation: UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vec3::z()),
                degrees.to_radians(),
            ),
            translation: Vec3::new(0.1 * f as Real, 0.0, 0.0),
        };
        let frames_n = 12;
        let truth: Vec<RigidTransform> = (0..frames_n).map(|f| turned(f, 0.0)).collect();
        let frames = observed_at_vertices(&x, &truth);
        let params = SolverParams {
            clusters: Clusters::Count(2),
            ..one_part_covered()
        };
        let prob = problem(&x, &triangles, &frames, &params);
        let model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(1));
        let limit = 0.01 * prob.diag;
        let indices: Vec<usize> = (0..frames_n).collect();
        let scene = HistoryScene::new(&prob, &indices, 2.5 * limit);
        let halves: Vec<usize> = (0..x.len()).map(|v| usize::from(v % 18 >= 9)).collect();
        let spun: Vec<Vec<RigidTransform>> = (0..frames_n)
            .map(|f| {
                vec![
                    turned(f, 20.0 * (f % 3) as Real),
                    turned(f, -40.0 * (f % 2) as Real),
                ]
            })
            .collect();
        let plan = |labels: &[usize], motion: &[Vec<RigidTransform>]| {
            let mut cache = UnionCache::default();
            plan_union(&prob, &model, labels, &scene, motion, limit, &mut cache)
        };
        assert_eq!(plan(&halves, &spun), Some((0, 1)));
        // The upper three rings bent about the x axis at the hinge, 10° more each frame,
        // the lower three standing still: no one motion carries both.
        let (rings, motion, frames) = bent_tube(&x, frames_n);
        let prob = problem(&x, &triangles, &frames, &params);
        let scene = HistoryScene::new(&prob, &indices, 2.5 * limit);
        let mut cache = UnionCache::default();
        assert_eq!(
            plan_union(&prob, &model, &rings, &scene, &motion, limit, &mut cache),
            None
        );
        // Fitted once, the pair is not fitted again while its parts are as they were.
        assert_eq!(cache.0.len(), 1);
        let excess = cache.0[0].excess;
        assert!(excess.is_some_and(|e| e > limit * limit), "{excess:?}");
    }
}
