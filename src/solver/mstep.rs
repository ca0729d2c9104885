//! The M-step (paper eqs. 16–27) with the fixes of `docs/algorithm.md`:
//! π normalised by `Σ_j N_j`, reflection-safe weighted Procrustes, `σ²` divided by
//! `3 Σ γ`, a ridge on Σ_k, floors, and starving parts that follow their own region.

use rayon::prelude::*;

use super::estep::{Gamma, Spatial, rotations};
use super::procrustes::Moments;
use super::spatial::SpatialGaussian;
use super::state::{Model, Problem, WindowFrame};
use nalgebra::{Matrix6, Rotation3, Vector6};

use crate::geometry::{Mat3, Real, RigidTransform, Vec3};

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
/// The least weight of a pair's residual in the tangent plane of its vertex, against 1
/// along the normal, in the M-step of the surface model.
const MIN_TANGENT_WEIGHT: Real = 0.05;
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
        }
    }
    if prob.params.surface_spacing > 0.0 && !prob.normals.is_empty() {
        for ((frame, gamma), (acc, starving)) in window.iter_mut().zip(gammas).zip(&accs) {
            let fitted: Vec<bool> = (0..k)
                .map(|j| !model.retired[j] && !starving[j] && acc[j].own.w > MIN_FIT_MASS)
                .collect();
            let centroids: Vec<Option<Vec3>> =
                acc.iter().map(|a| a.own.centroids().map(|c| c.0)).collect();
            let step = PlaneStep::gather(prob, frame, gamma, &centroids, fitted);
            if let Some(w) = step.tangent_weight() {
                step.apply(frame, w);
            }
        }
    }
    for (frame, (acc, _)) in window.iter().zip(&accs) {
        for j in 0..k {
            if model.retired[j] {
                continue;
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

/// One Gauss–Newton step from each `fitted` part's transform (its Procrustes fit)
/// towards the transform that minimises its pairs' residuals weighted 1 along the vertex
/// normals and `w` in the tangent planes, `w` the ratio of the frame's pair variances
/// along and across the normals. A surface sample lies anywhere within half an edge of
/// its mixture points along the surface but only its noise off it: Procrustes weighs that
/// slack like the noise, so the samples a part takes at its border (drawn to its side of
/// the border) pull it along its surface.
#[derive(Debug)]
struct PlaneStep {
    /// Each fitted part's centre: where its pairs' vertices land on average, which the
    /// step turns the part about.
    centre: Vec<Vec3>,
    fitted: Vec<bool>,
    sums: PlaneSums,
}

impl PlaneStep {
    /// One pass over a frame's pairs at its Procrustes poses. `W = w I + (1 − w) n nᵀ` is
    /// linear in `w`, so the pass gathers both halves of every part's normal equations,
    /// and the squared residuals along the normals and across them from which `w` comes.
    fn gather(
        prob: &Problem,
        frame: &WindowFrame,
        gamma: &Gamma,
        centroids: &[Option<Vec3>],
        fitted: Vec<bool>,
    ) -> Self {
        let k = prob.k;
        let points = &prob.frames[frame.index].points;
        let rot = rotations(frame);
        let moved = |x: &Vec3, j: usize| rot[j] * x + frame.transforms[j].translation;
        let centre: Vec<Vec3> = (0..k)
            .map(|j| centroids[j].map_or(Vec3::zeros(), |x| moved(&x, j)))
            .collect();
        let partials: Vec<PlaneSums> = (0..points.len().div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let mut acc = PlaneSums::new(k);
                for o in c * CHUNK..((c + 1) * CHUNK).min(points.len()) {
                    for ((v, j), g) in gamma.entries(o) {
                        if !fitted[j] {
                            continue;
                        }
                        let p = moved(&prob.x[v], j);
                        let (q, r) = (p - centre[j], points[o] - p);
                        acc.full[j].add(g, &q, &r);
                        let n = rot[j] * prob.normals[v];
                        if n.norm_squared() > 0.0 {
                            let rn = r.dot(&n);
                            acc.along += g * rn * rn;
                            acc.across += g * (r.norm_squared() - rn * rn);
                            // nᵀ J ξ = ω · (q × n) + n · δ.
                            let qn = q.cross(&n);
                            let u = Vector6::new(qn.x, qn.y, qn.z, n.x, n.y, n.z);
                            acc.normal[j].0 += (g * u) * u.transpose();
                            acc.normal[j].1 += (g * rn) * u;
                        } else {
                            // Without a normal the pair weighs 1 every way: W = I.
                            acc.bare[j].add(g, &q, &r);
                        }
                    }
                }
                acc
            })
            .collect();
        let mut sums = PlaneSums::new(k);
        for part in &partials {
            sums.merge(part);
        }
        Self {
            centre,
            fitted,
            sums,
        }
    }

    /// The ratio of the pairs' mean squared residual along the normals to that per
    /// tangent dimension, clamped to `[MIN_TANGENT_WEIGHT, 1]`; `None` without normals (a
    /// mesh with no triangles: nothing to weigh apart, and Procrustes stands).
    fn tangent_weight(&self) -> Option<Real> {
        let PlaneSums { along, across, .. } = self.sums;
        (across > 0.0).then(|| (2.0 * along / across).clamp(MIN_TANGENT_WEIGHT, 1.0))
    }

    /// Takes the step with tangent weight `w`.
    fn apply(&self, frame: &mut WindowFrame, w: Real) {
        let sums = &self.sums;
        for j in 0..self.fitted.len() {
            if !self.fitted[j] {
                continue;
            }
            // The normal equations `A ξ = b` in ξ = (ω, δ): the turn about the centre and
            // the shift of the centre.
            let (a_full, b_full) = sums.full[j].equations();
            let (a_bare, b_bare) = sums.bare[j].equations();
            let a = w * a_full + (1.0 - w) * (sums.normal[j].0 + a_bare);
            let b = w * b_full + (1.0 - w) * (sums.normal[j].1 + b_bare);
            let Some(step) = a.cholesky().map(|c| c.solve(&b)) else {
                continue;
            };
            let turn = Rotation3::new(Vec3::new(step[0], step[1], step[2])).into_inner();
            let shift = Vec3::new(step[3], step[4], step[5]);
            let (rot, centre) = (frame.transforms[j].matrix(), self.centre[j]);
            // Every point p goes to centre + shift + turn (p − centre).
            let t = centre + shift + turn * (frame.transforms[j].translation - centre);
            frame.transforms[j] = RigidTransform::from_matrix(&(turn * rot), t);
        }
    }
}

/// What [`PlaneStep::gather`] gathers from one chunk of a frame's pairs.
#[derive(Debug, Clone)]
struct PlaneSums {
    /// Every pair of each part, weighed `I`: the `w` half of the normal equations.
    full: Vec<Linearised>,
    /// Each part's `Σ γ Jᵀ n nᵀ J` and `Σ γ Jᵀ n nᵀ r`: the `1 − w` half.
    normal: Vec<(Matrix6<Real>, Vector6<Real>)>,
    /// The pairs without a normal, which weigh `I` in the `1 − w` half too.
    bare: Vec<Linearised>,
    /// `Σ γ r_n²` and `Σ γ |r_t|²` over the pairs with a normal.
    along: Real,
    across: Real,
}

impl PlaneSums {
    fn new(k: usize) -> Self {
        Self {
            full: vec![Linearised::default(); k],
            normal: vec![(Matrix6::zeros(), Vector6::zeros()); k],
            bare: vec![Linearised::default(); k],
            along: 0.0,
            across: 0.0,
        }
    }

    fn merge(&mut self, other: &PlaneSums) {
        for j in 0..self.full.len() {
            self.full[j].merge(&other.full[j]);
            self.bare[j].merge(&other.bare[j]);
            self.normal[j].0 += other.normal[j].0;
            self.normal[j].1 += other.normal[j].1;
        }
        self.along += other.along;
        self.across += other.across;
    }
}

/// The moments of a part's pairs from which `Σ γ JᵀJ` and `Σ γ Jᵀ r` follow, with
/// `J = [−[q]×, I]` the derivative of the prediction in (ω, δ) and `q` the prediction
/// less the part's centre.
#[derive(Debug, Clone, Default)]
struct Linearised {
    /// `Σ γ`, `Σ γ q`, `Σ γ q qᵀ`.
    w: Real,
    q: Vec3,
    qq: Mat3,
    /// `Σ γ q × r` and `Σ γ r`.
    qr: Vec3,
    r: Vec3,
}

impl Linearised {
    #[inline]
    fn add(&mut self, g: Real, q: &Vec3, r: &Vec3) {
        self.w += g;
        self.q += g * q;
        self.qq += (g * q) * q.transpose();
        self.qr += g * q.cross(r);
        self.r += g * r;
    }

    fn merge(&mut self, other: &Linearised) {
        self.w += other.w;
        self.q += other.q;
        self.qq += other.qq;
        self.qr += other.qr;
        self.r += other.r;
    }

    /// `(Σ γ JᵀJ, Σ γ Jᵀ r)`: `JᵀJ = [[|q|² I − q qᵀ, [q]×], [[q]×ᵀ, I]]` and
    /// `Jᵀ r = (q × r, r)`.
    fn equations(&self) -> (Matrix6<Real>, Vector6<Real>) {
        let mut a = Matrix6::zeros();
        let cross = self.q.cross_matrix();
        a.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Mat3::identity() * self.qq.trace() - self.qq));
        a.fixed_view_mut::<3, 3>(0, 3).copy_from(&cross);
        a.fixed_view_mut::<3, 3>(3, 0).copy_from(&cross.transpose());
        a.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Mat3::identity() * self.w));
        let mut b = Vector6::zeros();
        b.fixed_rows_mut::<3>(0).copy_from(&self.qr);
        b.fixed_rows_mut::<3>(3).copy_from(&self.r);
        (a, b)
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Frame;
    use crate::solver::SolverParams;
    use crate::solver::params::Clusters;
    use crate::solver::state::Stages;

    /// A cap of the unit sphere (a triangulated grid over x, y ∈ [−0.5, 0.5] lifted onto
    /// it), and its vertices slid along the surface towards the cap's top, the grid shrunk
    /// by `shrink`: samples that lie on the surface but not at the vertices they are
    /// matched to, each drawn towards the part's middle as at a border.
    fn shrunk_cap(shrink: Real) -> (Vec<Vec3>, Vec<[u32; 3]>, Vec<Frame>) {
        let n = 9;
        let lift = |x: Real, y: Real| Vec3::new(x, y, (1.0 - x * x - y * y).sqrt());
        let x: Vec<Vec3> = (0..n * n)
            .map(|i| {
                let (a, b) = ((i % n) as Real, (i / n) as Real);
                lift(a / (n - 1) as Real - 0.5, b / (n - 1) as Real - 0.5)
            })
            .collect();
        let mut triangles = Vec::new();
        for b in 0..n - 1 {
            for a in 0..n - 1 {
                let i = (b * n + a) as u32;
                let n = n as u32;
                triangles.push([i, i + 1, i + n + 1]);
                triangles.push([i, i + n + 1, i + n]);
            }
        }
        let points = x.iter().map(|p| lift(shrink * p.x, shrink * p.y)).collect();
        (x, triangles, vec![Frame { time: 0.0, points }])
    }

    /// How far a transform carries the vertices, on average.
    fn moved_by(x: &[Vec3], t: &RigidTransform) -> Real {
        x.iter().map(|p| (t.apply(p) - p).norm()).sum::<Real>() / x.len() as Real
    }

    #[test]
    fn samples_drawn_along_the_surface_move_the_part_less_than_procrustes_does() {
        let (x, triangles, frames) = shrunk_cap(0.85);
        let params = SolverParams {
            clusters: Clusters::Count(1),
            ..SolverParams::default()
        };
        let prob = Problem::new(
            &x,
            &triangles,
            &frames,
            &params,
            Stages::of(&params, x.len()),
        );
        let gamma = Gamma {
            stride: 1,
            count: vec![1; x.len()],
            pair: (0..x.len() as u32).map(|v| (v, 0)).collect(),
            gamma: vec![1.0; x.len()],
            outlier: vec![0.0; x.len()],
            log_likelihood: 0.0,
        };
        let mut moments = Moments::new(Vec3::zeros(), Vec3::zeros());
        for (v, o) in x.iter().zip(&frames[0].points) {
            moments.add(1.0, v, o);
        }
        let procrustes = moments.solve(MIN_FIT_MASS).expect("fitted");
        let mut frame = WindowFrame {
            index: 0,
            ordinal: 0,
            transforms: vec![procrustes],
            alpha: 0.1,
        };
        let centroid = moments.centroids().map(|c| c.0);
        let step = PlaneStep::gather(&prob, &frame, &gamma, &[centroid], vec![true]);
        let w = step.tangent_weight().expect("the cap has normals");
        step.apply(&mut frame, w);
        let (before, after) = (
            moved_by(&x, &procrustes),
            moved_by(&x, &frame.transforms[0]),
        );
        assert!(
            after < 0.7 * before,
            "Procrustes moves the cap by {before}, the step leaves it moved by {after}"
        );
    }
}
