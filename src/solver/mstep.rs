//! The M-step (paper eqs. 16–27) with the fixes of `docs/algorithm.md`:
//! π normalised by `Σ_j N_j`, reflection-safe weighted Procrustes, `σ²` divided by
//! `3 Σ γ`, a ridge on Σ_k, floors, and starving parts that follow their own region.

use rayon::prelude::*;

use super::estep::{Gamma, Spatial, rotations};
use super::procrustes::Moments;
use super::spatial::SpatialGaussian;
use super::state::{Model, Problem, WindowFrame};
use crate::geometry::{Mat3, Real, Vec3};

/// Observations per chunk of the parallel reductions. Fixed, so that the order of
/// floating-point additions does not depend on the number of threads.
const CHUNK: usize = 256;
/// Weight below which a Procrustes fit is not trusted and the part keeps its pose.
pub(crate) const MIN_FIT_MASS: Real = 2.0;
/// `N_k` below which a part counts as dead.
pub(crate) const DEAD_MASS: Real = 1.0;
/// A starving part's region fit is used only if its residual variance stays within this
/// many σ².
const REGION_FIT_RATIO: Real = 4.0;
/// Smallest and largest outlier rate α kept (log α must stay finite).
const ALPHA_RANGE: (Real, Real) = (1e-6, 1.0 - 1e-6);

/// What one frame contributes to the M-step of each part.
#[derive(Debug, Clone)]
struct PartAcc {
    /// Procrustes statistics of the part's own pairs, `γ_o(k, v)`.
    own: Moments,
    /// `Σ γ (X_v − μ_k)(X_v − μ_k)ᵀ` (own.x holds `Σ γ (X_v − μ_k)`).
    xx: Mat3,
    /// Procrustes statistics of the part's region, weights `β_v(k) Σ_j γ_o(j, v)`.
    region: Moments,
}

/// Per-frame statistics, one entry per part.
fn accumulate_frame(
    prob: &Problem,
    model: &Model,
    spatial: &Spatial,
    frame: &WindowFrame,
    gamma: &Gamma,
    starving: &[bool],
) -> Vec<PartAcc> {
    let k = prob.k;
    let points = &prob.frames[frame.index].points;
    let rot = rotations(frame);
    let fresh: Vec<PartAcc> = (0..k)
        .map(|j| {
            let mu = model.gauss[j].mean;
            let moved = rot[j] * mu + frame.transforms[j].translation;
            PartAcc {
                own: Moments::new(mu, moved),
                xx: Mat3::zeros(),
                region: Moments::new(mu, moved),
            }
        })
        .collect();
    let any_starving = starving.iter().any(|s| *s);
    let partials: Vec<Vec<PartAcc>> = (0..points.len().div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut acc = fresh.clone();
            for o in c * CHUNK..((c + 1) * CHUNK).min(points.len()) {
                let obs = &points[o];
                for ((v, j), g) in gamma.entries(o) {
                    let x = &prob.x[v];
                    let a = &mut acc[j];
                    a.own.add(g, x, obs);
                    let d = x - a.own.sx;
                    a.xx += (g * d) * d.transpose();
                    if any_starving {
                        let row = spatial.beta_row(v, k);
                        for idx in spatial.vertex_start[v]..spatial.vertex_start[v + 1] {
                            let r = spatial.indexed[idx as usize].1 as usize;
                            if starving[r] {
                                acc[r].region.add(g * row[r], x, obs);
                            }
                        }
                    }
                }
            }
            acc
        })
        .collect();
    let mut total = fresh;
    for part in &partials {
        for (t, p) in total.iter_mut().zip(part) {
            t.own.merge(&p.own);
            t.xx += p.xx;
            t.region.merge(&p.region);
        }
    }
    total
}

/// `γ` mass of each part in a frame.
fn part_masses(prob: &Problem, gamma: &Gamma) -> Vec<Real> {
    let n_obs = gamma.count.len();
    let partials: Vec<Vec<Real>> = (0..n_obs.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut m = vec![0.0; prob.k];
            for o in c * CHUNK..((c + 1) * CHUNK).min(n_obs) {
                for ((_, j), g) in gamma.entries(o) {
                    m[j] += g;
                }
            }
            m
        })
        .collect();
    let mut m = vec![0.0; prob.k];
    for part in &partials {
        for (t, p) in m.iter_mut().zip(part) {
            *t += p;
        }
    }
    m
}

/// What the M-step reports back to the driver.
#[derive(Debug, Clone, Default)]
pub(crate) struct MStepReport {
    /// `N_k` of every part.
    pub mass: Vec<Real>,
}

/// One M-step over the window: updates `model` and every frame's transforms and α.
pub(crate) fn m_step(
    prob: &Problem,
    model: &mut Model,
    spatial: &Spatial,
    window: &mut [WindowFrame],
    gammas: &[Gamma],
    sigma2_min: Real,
) -> MStepReport {
    let k = prob.k;
    let v_count = prob.x.len();

    // β share of each part, for the starving-part rule.
    let beta_mass = column_sums(&spatial.beta, k);
    let beta_share: Vec<Real> = beta_mass.iter().map(|b| b / v_count as Real).collect();

    // Frames in parallel (each one in parallel inside), collected in window order.
    let accs: Vec<(Vec<PartAcc>, Vec<bool>)> = window
        .par_iter()
        .zip(gammas.par_iter())
        .map(|(frame, gamma)| {
            let mass = part_masses(prob, gamma);
            let total: Real = mass.iter().sum();
            let ratio = prob.params.starving_ratio;
            let starving: Vec<bool> = (0..k)
                .map(|j| {
                    ratio > 0.0
                        && !model.retired[j]
                        && (total <= 0.0 || mass[j] / total < ratio * beta_share[j])
                })
                .collect();
            (
                accumulate_frame(prob, model, spatial, frame, gamma, &starving),
                starving,
            )
        })
        .collect();

    // Spatial Gaussians (eqs. 17, 19, 20) from β and the γ mass on each vertex.
    let (beta_x, beta_xx) = beta_moments(prob, model, spatial);
    let mut mass = beta_mass.clone();
    let mut sum_x = beta_x;
    let mut sum_xx = beta_xx;
    for (acc, _) in &accs {
        for j in 0..k {
            mass[j] += acc[j].own.w;
            sum_x[j] += acc[j].own.x;
            sum_xx[j] += acc[j].xx;
        }
    }
    let total_mass: Real = mass.iter().sum();
    for j in 0..k {
        if model.retired[j] {
            continue;
        }
        if mass[j] > DEAD_MASS {
            let shift = sum_x[j] / mass[j];
            let mean = model.gauss[j].mean + shift;
            let cov =
                sum_xx[j] / mass[j] - shift * shift.transpose() + Mat3::identity() * prob.ridge2();
            model.gauss[j] = SpatialGaussian::new(mean, cov);
            // π normalised by Σ_j N_j, not by |V| + Σ|O| (eq. 18 counts outlier mass).
            model.log_pi[j] = (mass[j] / total_mass).ln();
        }
    }

    // Outlier rates (eq. 21).
    for (frame, gamma) in window.iter_mut().zip(gammas) {
        let n = gamma.outlier.len().max(1) as Real;
        let a = gamma.outlier.iter().sum::<Real>() / n;
        frame.alpha = a.clamp(ALPHA_RANGE.0, ALPHA_RANGE.1);
    }

    // Transforms (eqs. 22–26) then σ (eq. 27 with the factor 3).
    let mut residual = vec![0.0; k];
    let mut weight = vec![0.0; k];
    for (frame, (acc, starving)) in window.iter_mut().zip(&accs) {
        for j in 0..k {
            if model.retired[j] {
                continue;
            }
            // A starving part follows its region only where the region moves as one: a
            // region fit that explains its own pairs badly mixes motions (pairs taken
            // through another part's pose) and would drag the part off its vertices.
            let region = starving[j]
                .then(|| acc[j].region.solve(MIN_FIT_MASS))
                .flatten()
                .filter(|t| {
                    let r = &acc[j].region;
                    r.residual(t) <= REGION_FIT_RATIO * 3.0 * r.w * model.sigma2[j]
                });
            let own = || acc[j].own.solve(MIN_FIT_MASS);
            if let Some(t) = region.or_else(own) {
                frame.transforms[j] = t;
            }
            residual[j] += acc[j].own.residual(&frame.transforms[j]);
            weight[j] += acc[j].own.w;
        }
    }
    let floor = prob.sigma2_floor().max(sigma2_min);
    if prob.params.shared_variance {
        let w: Real = weight.iter().sum();
        if w > 0.0 {
            let s2 = (residual.iter().sum::<Real>() / (3.0 * w)).max(floor);
            model.sigma2.iter_mut().for_each(|s| *s = s2);
        }
    } else {
        for j in 0..k {
            if weight[j] > 0.0 {
                model.sigma2[j] = (residual[j] / (3.0 * weight[j])).max(floor);
            }
        }
    }
    MStepReport { mass }
}

/// Column sums of a row-major `rows × k` matrix, added in row order.
pub(crate) fn column_sums(m: &[Real], k: usize) -> Vec<Real> {
    let mut s = vec![0.0; k];
    for row in m.chunks(k) {
        for (t, x) in s.iter_mut().zip(row) {
            *t += x;
        }
    }
    s
}

/// `Σ_v β_v(k) (X_v − μ_k)` and `Σ_v β_v(k) (X_v − μ_k)(X_v − μ_k)ᵀ` per part.
fn beta_moments(prob: &Problem, model: &Model, spatial: &Spatial) -> (Vec<Vec3>, Vec<Mat3>) {
    let k = prob.k;
    let v_count = prob.x.len();
    let partials: Vec<(Vec<Vec3>, Vec<Mat3>)> = (0..v_count.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut sx = vec![Vec3::zeros(); k];
            let mut sxx = vec![Mat3::zeros(); k];
            for v in c * CHUNK..((c + 1) * CHUNK).min(v_count) {
                let row = spatial.beta_row(v, k);
                for j in 0..k {
                    let b = row[j];
                    if b > 0.0 {
                        let d = prob.x[v] - model.gauss[j].mean;
                        sx[j] += b * d;
                        sxx[j] += (b * d) * d.transpose();
                    }
                }
            }
            (sx, sxx)
        })
        .collect();
    let mut sx = vec![Vec3::zeros(); k];
    let mut sxx = vec![Mat3::zeros(); k];
    for (px, pxx) in &partials {
        for j in 0..k {
            sx[j] += px[j];
            sxx[j] += pxx[j];
        }
    }
    (sx, sxx)
}
