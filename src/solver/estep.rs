//! The E-step (paper eqs. 12–14), in log space, with sparse γ-tables (§5.1).
//!
//! - [`Spatial::compute`] evaluates `a_v(k) = log π_k + log N(X_v; μ_k, Σ_k) + E_v(k)`
//!   (`E_v(k)`: the motion evidence, see [`super::SolverParams::motion_evidence`]) for every
//!   vertex and part, the β-tables (eq. 12) and the list of *indexed* pairs `(v, k)`
//!   whose `β_v(k)` is not negligible.
//! - [`e_step_frame`] fills one frame's γ-tables (eqs. 13–14): for every observation
//!   the best pairs `(k, v)` by the full score
//!   `s = a_v(k) + log((1 − α) p_v) + log N(O; R_k X_v + t_k, σ_k² I)` (`p_v`: the vertex
//!   prior, `1/|V|` or v's share of the surface area), plus the
//!   outlier class `s(∅) = log α − log Vol_ref − log Vol_obs^t`, normalised by log-sum-exp.

use std::num::NonZero;
use std::sync::OnceLock;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use rayon::prelude::*;

use super::params::CandidateSearch;
use super::spatial::{log_isotropic, log_sum_exp};
use super::state::{Model, Problem, WindowFrame};
use crate::geometry::{Mat3, Real, RigidTransform, Vec3};

/// Search radius of the k-d tree queries, in σ.
const SEARCH_RADIUS: Real = 8.0;

/// [`Spatial::candidate_index`] of a pair that is not a candidate.
pub(crate) const NOT_A_CANDIDATE: u32 = u32::MAX;

/// Spatial terms shared by every frame of one iteration.
#[derive(Debug, Clone)]
pub(crate) struct Spatial {
    /// `a_v(k)`, row-major `V × K`.
    pub a: Vec<Real>,
    /// `β_v(k)`, row-major `V × K`; rows sum to 1.
    pub beta: Vec<Real>,
    /// `Σ_v logsumexp_k a_v(k)`: the reference term of the log-likelihood.
    pub log_likelihood: Real,
    /// Pairs `(v, k)` with `β_v(k) ≥ threshold` (and each vertex's best part), sorted
    /// by vertex then part.
    pub indexed: Vec<(u32, u32)>,
    /// `indexed[vertex_start[v]..vertex_start[v + 1]]` are vertex v's pairs.
    pub vertex_start: Vec<u32>,
    /// The pairs the γ-tables choose from: `indexed` for the k-d tree search, every
    /// active pair for the dense search.
    pub candidates: Vec<(u32, u32)>,
    /// Position of pair `(v, k)` in `candidates` at `v * K + k` ([`NOT_A_CANDIDATE`]
    /// when absent).
    pub candidate_index: Vec<u32>,
}

impl Spatial {
    /// Evaluates the spatial model on the reference vertices.
    pub fn compute(prob: &Problem, model: &Model) -> Self {
        let k = prob.k;
        let v_count = prob.x.len();
        let mut a = vec![0.0; v_count * k];
        let mut beta = vec![0.0; v_count * k];
        let lse: Vec<Real> = a
            .par_chunks_mut(k)
            .zip(beta.par_chunks_mut(k))
            .zip(prob.x.par_iter())
            .zip(model.evidence.par_chunks(k))
            .with_min_len(256)
            .map(|(((a_row, b_row), x), e_row)| {
                for j in 0..k {
                    a_row[j] = if model.retired[j] {
                        Real::NEG_INFINITY
                    } else {
                        model.log_pi[j] + model.gauss[j].log_density(x) + e_row[j]
                    };
                }
                let l = log_sum_exp(a_row.iter().copied());
                for j in 0..k {
                    b_row[j] = (a_row[j] - l).exp();
                }
                l
            })
            .collect();
        let log_likelihood = lse.iter().sum();

        let threshold = prob.params.beta_threshold;
        let mut indexed = Vec::with_capacity(v_count * 2);
        let mut vertex_start = Vec::with_capacity(v_count + 1);
        for v in 0..v_count {
            vertex_start.push(indexed.len() as u32);
            let row = &beta[v * k..(v + 1) * k];
            let best = argmax(row);
            for (j, b) in row.iter().enumerate() {
                if (j == best || *b >= threshold) && !model.retired[j] {
                    indexed.push((v as u32, j as u32));
                }
            }
        }
        vertex_start.push(indexed.len() as u32);
        let candidates = match prob.params.search {
            CandidateSearch::KdTree => indexed.clone(),
            CandidateSearch::Dense => (0..v_count as u32)
                .flat_map(|v| (0..k as u32).map(move |j| (v, j)))
                .filter(|(_, j)| !model.retired[*j as usize])
                .collect(),
        };
        let mut candidate_index = vec![NOT_A_CANDIDATE; v_count * k];
        for (i, (v, j)) in candidates.iter().enumerate() {
            candidate_index[*v as usize * k + *j as usize] = i as u32;
        }
        Self {
            candidate_index,
            a,
            beta,
            log_likelihood,
            indexed,
            vertex_start,
            candidates,
        }
    }

    /// β row of vertex `v`.
    pub fn beta_row(&self, v: usize, k: usize) -> &[Real] {
        &self.beta[v * k..(v + 1) * k]
    }
}

/// Index of the largest value (the first on ties).
pub(crate) fn argmax(values: &[Real]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v > values[best] {
            best = i;
        }
    }
    best
}

/// One frame's γ-tables, fixed stride per observation.
#[derive(Debug, Clone)]
pub(crate) struct Gamma {
    /// Slots per observation.
    pub stride: usize,
    /// Pairs kept per observation (≤ stride).
    pub count: Vec<u32>,
    /// The pair `(v, k)` of every slot.
    pub pair: Vec<(u32, u32)>,
    /// γ per slot.
    pub gamma: Vec<Real>,
    /// `γ_o(∅)` per observation.
    pub outlier: Vec<Real>,
    /// `Σ_o logsumexp s_o(·)`: this frame's term of the log-likelihood.
    pub log_likelihood: Real,
}

impl Gamma {
    /// Slots `((v, k), γ)` of observation `o`.
    #[inline]
    pub fn entries(&self, o: usize) -> impl Iterator<Item = ((usize, usize), Real)> + '_ {
        let start = o * self.stride;
        let n = self.count[o] as usize;
        self.pair[start..start + n]
            .iter()
            .zip(&self.gamma[start..start + n])
            .map(|((v, k), g)| ((*v as usize, *k as usize), *g))
    }
}

impl Gamma {
    /// γ of observation `o` summed over the parts that propose the same vertex — the
    /// probability that the observation is that vertex — into `out`, vertices in the
    /// order they first appear.
    pub fn vertex_posteriors(&self, o: usize, out: &mut Vec<(usize, Real)>) {
        out.clear();
        for ((v, _), g) in self.entries(o) {
            match out.iter_mut().find(|(w, _)| *w == v) {
                Some(e) => e.1 += g,
                None => out.push((v, g)),
            }
        }
    }

    /// The expected model position of observation `o`,
    /// `Σ γ(k, v)(R_k X_v + t_k) / Σ γ(k, v)`, or `None` without candidate mass.
    pub fn expected_position(
        &self,
        o: usize,
        x: &[Vec3],
        rot: &[Mat3],
        transforms: &[RigidTransform],
    ) -> Option<Vec3> {
        let mut expected = Vec3::zeros();
        let mut mass = 0.0;
        for ((v, j), g) in self.entries(o) {
            expected += g * (rot[j] * x[v] + transforms[j].translation);
            mass += g;
        }
        (mass > 0.0).then(|| expected / mass)
    }
}

/// Rotation matrices of a frame's transforms, cached for the inner loops.
pub(crate) fn rotations(frame: &WindowFrame) -> Vec<Mat3> {
    frame.transforms.iter().map(|t| t.matrix()).collect()
}

/// Moved positions `R_k X_v + t_k` of the candidate pairs at this frame.
fn moved_candidates(
    prob: &Problem,
    spatial: &Spatial,
    rot: &[Mat3],
    frame: &WindowFrame,
) -> Vec<Vec3> {
    spatial
        .candidates
        .par_iter()
        .with_min_len(1024)
        .map(|(v, k)| {
            let k = *k as usize;
            rot[k] * prob.x[*v as usize] + frame.transforms[k].translation
        })
        .collect()
}

/// Search results of earlier iterations, reused while the transforms barely move.
///
/// The k-d tree queries dominate the cost of an iteration, and late in a frame's EM the
/// transforms move far less than the distance between an observation's fetched pairs
/// and the next ones. For every observation the cache keeps the pairs its last query
/// fetched, the transforms of that query (an *epoch*) and `bound`, the distance within
/// which the query saw every pair (it fetches more pairs than a query keeps). If all
/// pairs have since moved by at most `δ`, every pair outside the cached list is still at
/// least `bound − δ` away; when the `fetch` nearest cached pairs are all nearer than that,
/// they are what a fresh query would return (up to the f32 rounding of the tree's
/// distances on near ties), and the tree is not consulted.
#[derive(Debug, Clone, Default)]
pub(crate) struct SearchCache {
    fetch: usize,
    epochs: Vec<Vec<RigidTransform>>,
    epoch_of: Vec<u32>,
    fetched: Vec<(u32, u32)>,
    fetched_count: Vec<u32>,
    bound: Vec<Real>,
    /// Per observation: the distance of the `fetch`-th nearest pair at query time and of
    /// the next one (the first `fetch` slots hold the nearest, in any order).
    split: Vec<(Real, Real)>,
}

/// Epochs kept before the cache is cleared.
const MAX_EPOCHS: usize = 64;
/// Pairs kept in the cache per hundred pairs a query needs.
const CACHE_SLACK_PERCENT: usize = 150;
const NO_EPOCH: u32 = u32::MAX;

impl SearchCache {
    fn reset(&mut self, n_obs: usize, fetch: usize) {
        self.fetch = fetch;
        self.epochs.clear();
        self.epoch_of = vec![NO_EPOCH; n_obs];
        self.fetched = vec![(0, 0); n_obs * fetch];
        self.fetched_count = vec![0; n_obs];
        self.bound = vec![0.0; n_obs];
        self.split = vec![(0.0, 0.0); n_obs];
    }
}

/// Largest displacement of any candidate pair between `then` and the current transforms.
fn max_displacement(
    prob: &Problem,
    spatial: &Spatial,
    rot: &[Mat3],
    now: &[RigidTransform],
    then: &[RigidTransform],
) -> Real {
    let then_rot: Vec<Mat3> = then.iter().map(|t| t.matrix()).collect();
    spatial
        .candidates
        .iter()
        .map(|(v, k)| {
            let (x, k) = (&prob.x[*v as usize], *k as usize);
            let d = (rot[k] - then_rot[k]) * x + (now[k].translation - then[k].translation);
            d.norm_squared()
        })
        .fold(0.0, Real::max)
        .sqrt()
}

/// One observation's slice of a [`Gamma`] under construction.
struct ObsOut<'a> {
    pair: &'a mut [(u32, u32)],
    gamma: &'a mut [Real],
    count: &'a mut u32,
    outlier: &'a mut Real,
    ll: &'a mut Real,
}

impl ObsOut<'_> {
    /// Keeps the best `pair.len()` of `scored` and writes the observation's γ-table.
    #[inline]
    fn finish(self, scored: &mut Vec<(Real, (u32, u32))>, outlier_score: Real) {
        let stride = self.pair.len();
        scored.retain(|s| s.0 > Real::NEG_INFINITY);
        if scored.len() > stride {
            // Best `stride` by score; ties broken by pair so that the choice is a total
            // order (deterministic whatever the thread count).
            scored
                .select_nth_unstable_by(stride - 1, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            scored.truncate(stride);
        }
        // log-sum-exp with the exponentials kept: γ = e^(s − max) / Σ e^(s − max).
        let max = scored.iter().map(|s| s.0).fold(outlier_score, Real::max);
        let e_out = (outlier_score - max).exp();
        let mut sum = e_out;
        for (slot, (s, p)) in scored.iter().enumerate() {
            let e = (s - max).exp();
            self.pair[slot] = *p;
            self.gamma[slot] = e;
            sum += e;
        }
        let inv = 1.0 / sum;
        for g in &mut self.gamma[..scored.len()] {
            *g *= inv;
        }
        *self.count = scored.len() as u32;
        *self.outlier = e_out * inv;
        *self.ll = max + sum.ln();
    }
}

/// A frame's empty γ-table and a parallel iterator over its observations' slices.
struct GammaBuilder {
    stride: usize,
    count: Vec<u32>,
    pair: Vec<(u32, u32)>,
    gamma: Vec<Real>,
    outlier: Vec<Real>,
    ll: Vec<Real>,
}

impl GammaBuilder {
    fn new(n_obs: usize, stride: usize) -> Self {
        Self {
            stride,
            count: vec![0; n_obs],
            pair: vec![(0, 0); n_obs * stride],
            gamma: vec![0.0; n_obs * stride],
            outlier: vec![0.0; n_obs],
            ll: vec![0.0; n_obs],
        }
    }

    fn slots(&mut self) -> impl IndexedParallelIterator<Item = ObsOut<'_>> {
        self.pair
            .par_chunks_mut(self.stride)
            .zip(self.gamma.par_chunks_mut(self.stride))
            .zip(self.count.par_iter_mut())
            .zip(self.outlier.par_iter_mut().zip(self.ll.par_iter_mut()))
            .map(|(((pair, gamma), count), (outlier, ll))| ObsOut {
                pair,
                gamma,
                count,
                outlier,
                ll,
            })
    }

    fn build(self) -> Gamma {
        Gamma {
            stride: self.stride,
            count: self.count,
            pair: self.pair,
            gamma: self.gamma,
            outlier: self.outlier,
            log_likelihood: self.ll.iter().sum(),
        }
    }
}

/// Fills the γ-tables of one frame of the window. With a `cache`, search results of
/// earlier iterations are reused where that provably changes nothing that matters (see
/// [`SearchCache`]).
pub(crate) fn e_step_frame(
    prob: &Problem,
    model: &Model,
    spatial: &Spatial,
    frame: &WindowFrame,
    cache: Option<&mut SearchCache>,
) -> Gamma {
    let k = prob.k;
    let points = &prob.frames[frame.index].points;
    let rot = rotations(frame);
    let moved = moved_candidates(prob, spatial, &rot, frame);
    let n_cand = moved.len();
    let n_obs = points.len();
    let dense = prob.params.search == CandidateSearch::Dense;
    let stride = if dense {
        n_cand
    } else {
        prob.params.neighbors.min(n_cand)
    };
    let fetch = prob.params.fetch.min(n_cand).max(stride);
    let base = (1.0 - frame.alpha).ln();
    let vertex_prior = &prob.log_vertex_prior;
    let outlier_score = frame.alpha.ln() - prob.log_vol_ref - prob.log_vol_obs[frame.index];
    // log N(O; p, σ_k² I) = norm_k − d² · half_precision_k, with the logarithms hoisted.
    let norm: Vec<Real> = model
        .sigma2
        .iter()
        .map(|s2| log_isotropic(0.0, *s2) + base)
        .collect();
    let half_precision: Vec<Real> = model.sigma2.iter().map(|s2| 0.5 / s2).collect();
    let score = |(v, j): (u32, u32), d2: Real| {
        let j = j as usize;
        spatial.a[v as usize * k + j] + vertex_prior[v as usize] + norm[j] - d2 * half_precision[j]
    };

    let mut out = GammaBuilder::new(n_obs, stride);
    if dense {
        out.slots()
            .zip(points.par_iter())
            .with_min_len(8)
            .for_each(|(slot, o)| {
                let mut scored = moved
                    .iter()
                    .zip(&spatial.candidates)
                    .map(|(p, c)| (score(*c, (o - p).norm_squared()), *c))
                    .collect();
                slot.finish(&mut scored, outlier_score);
            });
        return out.build();
    }

    let mut local = SearchCache::default();
    let cache = cache.unwrap_or(&mut local);
    // The cache keeps CACHE_SLACK_PERCENT % of the pairs a query needs, so that small
    // motions leave the nearest `fetch` inside what it saw.
    let wide = (fetch * CACHE_SLACK_PERCENT).div_ceil(100).min(n_cand);
    if cache.fetch != wide || cache.epoch_of.len() != n_obs || cache.epochs.len() >= MAX_EPOCHS {
        cache.reset(n_obs, wide);
    }
    // Displacement since every epoch still in use (NaN for unused ones).
    let mut in_use = vec![false; cache.epochs.len()];
    for e in &cache.epoch_of {
        if *e != NO_EPOCH {
            in_use[*e as usize] = true;
        }
    }
    let deltas: Vec<Real> = cache
        .epochs
        .iter()
        .zip(&in_use)
        .map(|(then, used)| {
            if *used {
                max_displacement(prob, spatial, &rot, &frame.transforms, then)
            } else {
                Real::NAN
            }
        })
        .collect();
    let sigma2_max = model.sigma2.iter().copied().fold(0.0, Real::max);
    // NOTE: a pair farther than SEARCH_RADIUS σ carries a relative weight below
    // exp(−SEARCH_RADIUS²/2) ≈ 1e-14 against one at distance 0: bounding the search
    // there changes no γ that matters and lets the tree prune.
    let radius = SEARCH_RADIUS * sigma2_max.sqrt();

    // NOTE: the tree holds f32 copies: it only has to find the candidates, and f32 halves
    // the memory traffic of its leaf scans. Kept pairs are rescored in f64. It is built
    // by the first observation that needs it, if any does.
    let tree: OnceLock<ImmutableKdTree<f32, u32, 3, 64>> = OnceLock::new();
    let build_tree = || {
        let moved32: Vec<[f32; 3]> = moved
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        ImmutableKdTree::<f32, u32, 3, 64>::new_from_slice(&moved32)
    };
    let radius2_32 = ((radius * radius) as f32).min(f32::MAX);
    // A query made now belongs to a new epoch; it is dropped again if nobody queries.
    let epoch = cache.epochs.len() as u32;
    let deltas = &deltas;
    let candidate_index = &spatial.candidate_index;
    // The moved position of a cached pair: from `moved` while it is a candidate.
    let moved_of = |v: u32, j: u32| match candidate_index[v as usize * k + j as usize] {
        NOT_A_CANDIDATE => {
            rot[j as usize] * prob.x[v as usize] + frame.transforms[j as usize].translation
        }
        idx => moved[idx as usize],
    };
    let queried: Vec<bool> = out
        .slots()
        .zip(points.par_iter())
        .zip(
            cache
                .fetched
                .par_chunks_mut(wide)
                .zip(cache.fetched_count.par_iter_mut())
                .zip(
                    cache
                        .bound
                        .par_iter_mut()
                        .zip(cache.epoch_of.par_iter_mut())
                        .zip(cache.split.par_iter_mut()),
                ),
        )
        .with_min_len(32)
        .map_init(
            || Vec::with_capacity(wide),
            |near: &mut Vec<(Real, (u32, u32))>,
             ((slot, o), ((slots, n_fetched), ((bound, epoch_of), split)))| {
                // Reuse the cached list where a fresh query would return the same pairs.
                // Every pair outside the cached list is at least `unseen` away now; when
                // the pairs moved more than that, the list cannot be reused.
                let unseen = if *epoch_of == NO_EPOCH {
                    Real::NEG_INFINITY
                } else {
                    *bound - deltas[*epoch_of as usize]
                };
                if unseen > 0.0 && (*n_fetched as usize) > fetch {
                    // Fast path: the pairs moved less than half the gap between the
                    // fetch-th and the next one, so the first `fetch` slots are still the
                    // nearest: no selection needed.
                    let delta = deltas[*epoch_of as usize];
                    let (d_f, d_next) = *split;
                    if d_f + delta < d_next - delta
                        && d_f + delta <= unseen
                        && d_f + delta <= radius
                    {
                        near.clear();
                        near.extend(slots[..fetch].iter().map(|&(v, j)| {
                            (score((v, j), (o - moved_of(v, j)).norm_squared()), (v, j))
                        }));
                        slot.finish(near, outlier_score);
                        return false;
                    }
                }
                if unseen > 0.0 {
                    let fetched = &slots[..*n_fetched as usize];
                    near.clear();
                    near.extend(fetched.iter().filter_map(|&(v, j)| {
                        let d2 = (o - moved_of(v, j)).norm_squared();
                        (d2 <= radius * radius).then_some((d2, (v, j)))
                    }));
                    // A fresh query returns the `fetch` nearest within the radius: the same
                    // pairs as long as no unseen pair can be nearer.
                    let reach = if near.len() > fetch {
                        near.select_nth_unstable_by(fetch - 1, |a, b| {
                            a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
                        });
                        near.truncate(fetch);
                        near.iter().map(|n| n.0).fold(0.0, Real::max).sqrt()
                    } else {
                        radius
                    };
                    if reach <= unseen {
                        for e in near.iter_mut() {
                            e.0 = score(e.1, e.0);
                        }
                        slot.finish(near, outlier_score);
                        return false;
                    }
                }
                let tree = tree.get_or_init(build_tree);
                let mut found: Vec<(f32, u32)> = tree
                    .nearest_n_within::<SquaredEuclidean>(
                        &[o.x as f32, o.y as f32, o.z as f32],
                        radius2_32,
                        NonZero::new(wide).expect("wide ≥ 1"),
                        false,
                    )
                    .into_iter()
                    .map(|nn| (nn.distance, nn.item))
                    .collect();
                // The nearest `fetch` first, so that a later reuse can take them as they are.
                if found.len() > fetch {
                    found.select_nth_unstable_by(fetch - 1, |a, b| {
                        a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
                    });
                    let d_f = found[..fetch].iter().map(|f| f.0).fold(0.0f32, f32::max);
                    let d_next = found[fetch..]
                        .iter()
                        .map(|f| f.0)
                        .fold(f32::INFINITY, f32::min);
                    // NOTE: a hair of slack for the f32 distances of the tree.
                    *split = (
                        (d_f as Real).sqrt() * (1.0 + 1e-5),
                        (d_next as Real).sqrt() * (1.0 - 1e-5),
                    );
                }
                for (slot, (_, item)) in slots.iter_mut().zip(&found) {
                    *slot = spatial.candidates[*item as usize];
                }
                *n_fetched = found.len() as u32;
                // Every pair nearer than `bound` was seen: the farthest found when the list
                // is full, the search radius otherwise (less a hair for f32).
                let far = found.iter().map(|f| f.0).fold(0.0f32, f32::max);
                *bound = if found.len() == wide {
                    (far as Real).sqrt()
                } else {
                    radius
                } * (1.0 - 1e-5);
                *epoch_of = epoch;
                found.truncate(fetch);
                near.clear();
                near.extend(found.iter().map(|(_, item)| {
                    let c = spatial.candidates[*item as usize];
                    (score(c, (o - moved[*item as usize]).norm_squared()), c)
                }));
                slot.finish(near, outlier_score);
                true
            },
        )
        .collect();
    if queried.iter().all(|q| *q) {
        // Every list is new: only the current epoch is in use.
        cache.epochs.clear();
        cache.epochs.push(frame.transforms.clone());
        cache.epoch_of.iter_mut().for_each(|e| *e = 0);
    } else if queried.iter().any(|q| *q) {
        cache.epochs.push(frame.transforms.clone());
    }

    out.build()
}
