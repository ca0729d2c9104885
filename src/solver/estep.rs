//! The E-step (paper eqs. 12–14), in log space, with sparse γ-tables (§5.1).
//!
//! - [`Spatial::compute`] evaluates `a_v(k) = log π_k + log N(X_v; μ_k, Σ_k)` for every
//!   vertex and part, the β-tables (eq. 12) and the list of *indexed* pairs `(v, k)`
//!   whose `β_v(k)` is not negligible.
//! - [`e_step_frame`] fills one frame's γ-tables (eqs. 13–14): for every observation
//!   the best pairs `(k, v)` by the full score
//!   `s = a_v(k) + log((1 − α)/|V|) + log N(O; R_k X_v + t_k, σ_k² I)`, plus the
//!   outlier class `s(∅) = log α − 2 log Vol`, normalised by log-sum-exp.

use std::num::NonZero;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use rayon::prelude::*;

use super::params::CandidateSearch;
use super::spatial::{log_isotropic, log_sum_exp};
use super::state::{Model, Problem, WindowFrame};
use crate::geometry::{Mat3, Real, Vec3};

/// Search radius of the k-d tree queries, in σ.
const SEARCH_RADIUS: Real = 8.0;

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
            .with_min_len(256)
            .map(|((a_row, b_row), x)| {
                for j in 0..k {
                    a_row[j] = if model.retired[j] {
                        Real::NEG_INFINITY
                    } else {
                        model.log_pi[j] + model.gauss[j].log_density(x)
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
        Self {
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
    /// Index into [`Spatial::candidates`] per slot.
    pub pair: Vec<u32>,
    /// γ per slot.
    pub gamma: Vec<Real>,
    /// `γ_o(∅)` per observation.
    pub outlier: Vec<Real>,
    /// `Σ_o logsumexp s_o(·)`: this frame's term of the log-likelihood.
    pub log_likelihood: Real,
}

impl Gamma {
    /// Slots `(pair, γ)` of observation `o`.
    #[inline]
    pub fn entries(&self, o: usize) -> impl Iterator<Item = (usize, Real)> + '_ {
        let start = o * self.stride;
        let n = self.count[o] as usize;
        self.pair[start..start + n]
            .iter()
            .zip(&self.gamma[start..start + n])
            .map(|(p, g)| (*p as usize, *g))
    }
}

/// Rotation matrices of a frame's transforms, cached for the inner loops.
pub(crate) fn rotations(frame: &WindowFrame) -> Vec<Mat3> {
    frame.transforms.iter().map(|t| t.matrix()).collect()
}

/// Moved positions `R_k X_v + t_k` of the candidate pairs at this frame.
fn moved_candidates(prob: &Problem, spatial: &Spatial, frame: &WindowFrame) -> Vec<[Real; 3]> {
    let rot = rotations(frame);
    spatial
        .candidates
        .par_iter()
        .with_min_len(1024)
        .map(|(v, k)| {
            let k = *k as usize;
            let p = rot[k] * prob.x[*v as usize] + frame.transforms[k].translation;
            [p.x, p.y, p.z]
        })
        .collect()
}

/// Fills the γ-tables of one frame of the window.
pub(crate) fn e_step_frame(
    prob: &Problem,
    model: &Model,
    spatial: &Spatial,
    frame: &WindowFrame,
) -> Gamma {
    let k = prob.k;
    let points = &prob.frames[frame.index].points;
    let moved = moved_candidates(prob, spatial, frame);
    let n_cand = moved.len();
    let dense = prob.params.search == CandidateSearch::Dense;
    let stride = if dense {
        n_cand
    } else {
        prob.params.neighbors.min(n_cand)
    };
    let fetch = prob.params.fetch.min(n_cand).max(stride);
    let base = (1.0 - frame.alpha).ln() - prob.log_v;
    let outlier_score = frame.alpha.ln() - prob.log_vol2;
    // NOTE: a pair farther than SEARCH_RADIUS σ carries a relative weight below
    // exp(−SEARCH_RADIUS²/2) ≈ 1e-14 against one at distance 0: bounding the search there
    // changes no γ that matters and lets the tree prune (and skip sorting: the kept
    // pairs are selected by score below).
    let sigma2_max = model.sigma2.iter().copied().fold(0.0, Real::max);
    let radius2 = SEARCH_RADIUS * SEARCH_RADIUS * sigma2_max;
    let tree = (!dense).then(|| ImmutableKdTree::<Real, u32, 3, 32>::new_from_slice(&moved));

    let n_obs = points.len();
    let mut count = vec![0u32; n_obs];
    let mut pair = vec![0u32; n_obs * stride];
    let mut gamma = vec![0.0; n_obs * stride];
    let mut outlier = vec![0.0; n_obs];
    let mut ll = vec![0.0; n_obs];

    let score = |idx: usize, d2: Real| {
        let (v, j) = spatial.candidates[idx];
        spatial.a[v as usize * k + j as usize] + base + log_isotropic(d2, model.sigma2[j as usize])
    };

    pair.par_chunks_mut(stride)
        .zip(gamma.par_chunks_mut(stride))
        .zip(count.par_iter_mut())
        .zip(outlier.par_iter_mut())
        .zip(ll.par_iter_mut())
        .zip(points.par_iter())
        .with_min_len(32)
        .for_each(|(((((pair, gamma), count), outlier), ll), o)| {
            let mut scored: Vec<(Real, u32)> = if let Some(tree) = &tree {
                tree.nearest_n_within::<SquaredEuclidean>(
                    &[o.x, o.y, o.z],
                    radius2,
                    NonZero::new(fetch).expect("fetch ≥ 1"),
                    false,
                )
                .into_iter()
                .map(|nn| (score(nn.item as usize, nn.distance), nn.item))
                .collect()
            } else {
                moved
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        let d2 = (o - Vec3::new(p[0], p[1], p[2])).norm_squared();
                        (score(i, d2), i as u32)
                    })
                    .collect()
            };
            if scored.len() > stride {
                // Best `stride` by score; ties broken by pair index so that the choice
                // is a total order (deterministic whatever the thread count).
                scored.select_nth_unstable_by(stride - 1, |a, b| {
                    b.0.total_cmp(&a.0).then(a.1.cmp(&b.1))
                });
                scored.truncate(stride);
            }
            let l = log_sum_exp(
                scored
                    .iter()
                    .map(|s| s.0)
                    .chain(std::iter::once(outlier_score)),
            );
            *count = scored.len() as u32;
            for (slot, (s, i)) in scored.iter().enumerate() {
                pair[slot] = *i;
                gamma[slot] = (s - l).exp();
            }
            *outlier = (outlier_score - l).exp();
            *ll = l;
        });

    Gamma {
        stride,
        count,
        pair,
        gamma,
        outlier,
        log_likelihood: ll.iter().sum(),
    }
}
