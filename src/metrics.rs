//! How results are judged against ground truth (see `docs/algorithm.md`, "How we judge an
//! implementation").
//!
//! Where to start, by question:
//!
//! - segmentation: [`adjusted_rand_index`] between the estimated and true vertex labels,
//!   and [`part_purity`] per estimated part;
//! - tracking: [`rms_distance`] between estimated and true vertex positions, and
//!   [`SurfaceDistance`] (exact point-to-mesh distance, built once per posed mesh) for
//!   errors that do not depend on vertex correspondence;
//! - outliers: [`precision_recall`] of the flagged observations against the injected ones.
//!
//! Lengths come back in the units of the inputs; divide by the reference bounding-box
//! diagonal ([`crate::geometry::Aabb::diagonal`]) to report fractions.

use std::collections::{BTreeMap, HashMap};

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use rayon::prelude::*;
use serde::Serialize;

use crate::geometry::{Real, Vec3};

/// Hubert & Arabie's adjusted Rand index between two labelings of the same items.
///
/// 1 for identical partitions (whatever the label values), about 0 for independent ones,
/// negative for worse than chance. When the index is undefined — both partitions are the
/// same single cluster, or both put every item alone, or there are fewer than two items —
/// the partitions are identical and the result is 1.
///
/// # Panics
///
/// If the lengths differ.
pub fn adjusted_rand_index(a: &[usize], b: &[usize]) -> f64 {
    assert_eq!(a.len(), b.len(), "labelings of different lengths");
    let n = a.len() as u64;
    let pairs = |c: u64| c * c.saturating_sub(1) / 2;
    let mut joint: HashMap<(usize, usize), u64> = HashMap::new();
    let mut rows: HashMap<usize, u64> = HashMap::new();
    let mut cols: HashMap<usize, u64> = HashMap::new();
    for (&x, &y) in a.iter().zip(b) {
        *joint.entry((x, y)).or_default() += 1;
        *rows.entry(x).or_default() += 1;
        *cols.entry(y).or_default() += 1;
    }
    let index: u64 = joint.values().map(|&c| pairs(c)).sum();
    let sum_a: u64 = rows.values().map(|&c| pairs(c)).sum();
    let sum_b: u64 = cols.values().map(|&c| pairs(c)).sum();
    let total = pairs(n);
    if total == 0 {
        return 1.0;
    }
    let expected = sum_a as f64 * sum_b as f64 / total as f64;
    let max = 0.5 * (sum_a + sum_b) as f64;
    if max == expected {
        // NOTE: only when both partitions are all-in-one or all-singletons: identical.
        return 1.0;
    }
    (index as f64 - expected) / (max - expected)
}

/// Root-mean-square distance `sqrt(mean ||e - t||²)` between corresponding points; 0 for
/// empty inputs.
///
/// # Panics
///
/// If the lengths differ.
pub fn rms_distance(estimate: &[Vec3], truth: &[Vec3]) -> Real {
    assert_eq!(
        estimate.len(),
        truth.len(),
        "point sets of different lengths"
    );
    if estimate.is_empty() {
        return 0.0;
    }
    let sum: Real = estimate
        .iter()
        .zip(truth)
        .map(|(e, t)| (e - t).norm_squared())
        .sum();
    (sum / estimate.len() as Real).sqrt()
}

/// The point of segment `ab` closest to `p`.
fn closest_on_segment(p: &Vec3, a: &Vec3, b: &Vec3) -> Vec3 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        return *a;
    }
    a + ab * ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
}

/// The point of triangle `abc` closest to `p`: Ericson, *Real-Time Collision Detection*
/// §5.1.5, by Voronoi region; degenerate triangles fall back to their edges.
fn closest_on_triangle(p: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3) -> Vec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return closest_on_segment(p, a, b);
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return closest_on_segment(p, a, c);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return closest_on_segment(p, b, c);
    }
    let sum = va + vb + vc;
    let q = a + ab * (vb / sum) + ac * (vc / sum);
    if sum > 0.0 && q.iter().all(|x| x.is_finite()) {
        return q;
    }
    // NOTE: a zero-area triangle has no interior region; its closest point is on an edge.
    [
        closest_on_segment(p, a, b),
        closest_on_segment(p, b, c),
        closest_on_segment(p, c, a),
    ]
    .into_iter()
    .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
    .expect("three edges")
}

/// Exact Euclidean distance from `p` to the (filled) triangle `abc`.
pub fn point_triangle_distance(p: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3) -> Real {
    (closest_on_triangle(p, a, b, c) - p).norm()
}

/// Triangles whose bounding radius (centroid to farthest vertex) lies in one factor-of-two
/// band, with a k-d tree over their centroids.
struct SizeClass {
    tree: ImmutableKdTree<f64, u32, 3, 32>,
    /// Tree item → triangle index.
    members: Vec<u32>,
    /// Largest bounding radius in the class.
    max_radius: Real,
}

/// Exact nearest distance from points to a posed triangle mesh, built once per pose.
///
/// Triangles are indexed by centroid in k-d trees, one per factor-of-two band of bounding
/// radius `r` (centroid to farthest vertex). A triangle at centroid distance `d` is at
/// least `d − r` away, so once an upper bound `best` is known (the nearest centroid of
/// every band) only centroids within `best + r_max(band)` can do better, and each of them
/// is skipped unless `d − r < best`. The answer is exact; the bands keep a few large
/// triangles (cap fans) from widening the search among the many small ones.
pub struct SurfaceDistance {
    triangles: Vec<[Vec3; 3]>,
    radii: Vec<Real>,
    classes: Vec<SizeClass>,
}

impl std::fmt::Debug for SurfaceDistance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SurfaceDistance")
            .field("triangles", &self.triangles.len())
            .field(
                "class_max_radii",
                &self
                    .classes
                    .iter()
                    .map(|c| c.max_radius)
                    .collect::<Vec<_>>(),
            )
            .finish()
    }
}

impl SurfaceDistance {
    /// Number of factor-of-two radius bands; smaller triangles share the last one.
    const BANDS: usize = 8;

    /// Indexes the triangles of a mesh posed at `positions`.
    ///
    /// # Panics
    ///
    /// If a triangle refers to a vertex outside `positions`.
    pub fn new(positions: &[Vec3], triangles: &[[u32; 3]]) -> Self {
        let tris: Vec<[Vec3; 3]> = triangles
            .iter()
            .map(|t| t.map(|i| positions[i as usize]))
            .collect();
        let centroids: Vec<Vec3> = tris.iter().map(|[a, b, c]| (a + b + c) / 3.0).collect();
        let radii: Vec<Real> = tris
            .iter()
            .zip(&centroids)
            .map(|(t, c)| t.iter().map(|v| (v - c).norm()).fold(0.0, Real::max))
            .collect();
        let r_max = radii.iter().copied().fold(0.0, Real::max);
        let band = |r: Real| -> usize {
            if r_max <= 0.0 || r <= 0.0 {
                return Self::BANDS - 1;
            }
            ((r_max / r).log2().floor().max(0.0) as usize).min(Self::BANDS - 1)
        };
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); Self::BANDS];
        for (i, &r) in radii.iter().enumerate() {
            members[band(r)].push(i as u32);
        }
        let classes = members
            .into_iter()
            .filter(|m| !m.is_empty())
            .map(|members| {
                let points: Vec<[f64; 3]> = members
                    .iter()
                    .map(|&i| {
                        let c = centroids[i as usize];
                        [c.x, c.y, c.z]
                    })
                    .collect();
                let max_radius = members
                    .iter()
                    .map(|&i| radii[i as usize])
                    .fold(0.0, Real::max);
                SizeClass {
                    tree: ImmutableKdTree::new_from_slice(&points),
                    members,
                    max_radius,
                }
            })
            .collect();
        Self {
            triangles: tris,
            radii,
            classes,
        }
    }

    fn triangle_distance(&self, p: &Vec3, t: u32) -> Real {
        let [a, b, c] = &self.triangles[t as usize];
        point_triangle_distance(p, a, b, c)
    }

    /// Exact distance from `p` to the nearest triangle; `+∞` for a mesh without triangles.
    pub fn distance(&self, p: &Vec3) -> Real {
        let q = [p.x, p.y, p.z];
        let mut best = Real::INFINITY;
        for class in &self.classes {
            let nn = class.tree.nearest_one::<SquaredEuclidean>(&q);
            best = best.min(self.triangle_distance(p, class.members[nn.item as usize]));
        }
        for class in &self.classes {
            // NOTE: a relative and an absolute margin keep a centroid exactly on the search
            // sphere inside despite rounding; the per-triangle test below stays exact.
            let reach = (best + class.max_radius) * (1.0 + 1e-9) + 1e-300;
            for nn in class
                .tree
                .within_unsorted::<SquaredEuclidean>(&q, reach * reach)
            {
                let t = class.members[nn.item as usize];
                if nn.distance.sqrt() - self.radii[t as usize] < best {
                    best = best.min(self.triangle_distance(p, t));
                }
            }
        }
        best
    }

    /// Root-mean-square of [`distance`](Self::distance) over `points`; 0 for none.
    /// Computed in parallel, summed in order (deterministic).
    pub fn rms(&self, points: &[Vec3]) -> Real {
        if points.is_empty() {
            return 0.0;
        }
        let squares: Vec<Real> = points
            .par_iter()
            .map(|p| self.distance(p).powi(2))
            .collect();
        (squares.iter().sum::<Real>() / points.len() as Real).sqrt()
    }
}

/// Precision and recall of a binary detection (e.g. observations flagged as outliers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PrecisionRecall {
    /// `tp / (tp + fp)`; 1 when nothing is predicted.
    pub precision: f64,
    /// `tp / (tp + fn)`; 1 when there is nothing to find.
    pub recall: f64,
    /// Predicted and true.
    pub true_positives: usize,
    /// Predicted but false.
    pub false_positives: usize,
    /// True but missed.
    pub false_negatives: usize,
}

/// Precision and recall of `predicted` against `truth`, item by item.
///
/// # Panics
///
/// If the lengths differ.
pub fn precision_recall(predicted: &[bool], truth: &[bool]) -> PrecisionRecall {
    assert_eq!(
        predicted.len(),
        truth.len(),
        "flag sets of different lengths"
    );
    let (mut tp, mut fp, mut fn_) = (0, 0, 0);
    for (&p, &t) in predicted.iter().zip(truth) {
        match (p, t) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fn_ += 1,
            (false, false) => {}
        }
    }
    let ratio = |num: usize, den: usize| {
        if den == 0 {
            1.0
        } else {
            num as f64 / den as f64
        }
    };
    PrecisionRecall {
        precision: ratio(tp, tp + fp),
        recall: ratio(tp, tp + fn_),
        true_positives: tp,
        false_positives: fp,
        false_negatives: fn_,
    }
}

/// For each predicted label that has items, in increasing label order: how many of its items
/// carry each true label, largest count first (ties by label).
///
/// # Panics
///
/// If the lengths differ.
pub fn part_composition(predicted: &[usize], truth: &[usize]) -> Vec<(usize, Vec<(usize, usize)>)> {
    assert_eq!(
        predicted.len(),
        truth.len(),
        "labelings of different lengths"
    );
    let mut table: BTreeMap<usize, BTreeMap<usize, usize>> = BTreeMap::new();
    for (&p, &t) in predicted.iter().zip(truth) {
        *table.entry(p).or_default().entry(t).or_default() += 1;
    }
    table
        .into_iter()
        .map(|(label, counts)| {
            let mut counts: Vec<(usize, usize)> = counts.into_iter().collect();
            counts.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
            (label, counts)
        })
        .collect()
}

/// For each predicted label that has items, in increasing label order: the fraction of its
/// items that carry its most common true label (1 = the part lies inside one true part).
///
/// # Panics
///
/// If the lengths differ.
pub fn part_purity(predicted: &[usize], truth: &[usize]) -> Vec<(usize, f64)> {
    part_composition(predicted, truth)
        .into_iter()
        .map(|(label, counts)| {
            let size: usize = counts.iter().map(|c| c.1).sum();
            // Largest count first.
            (label, counts[0].1 as f64 / size as f64)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_vec(rng: &mut ChaCha8Rng, scale: Real) -> Vec3 {
        Vec3::new(
            rng.random_range(-scale..scale),
            rng.random_range(-scale..scale),
            rng.random_range(-scale..scale),
        )
    }

    #[test]
    fn ari_identical_and_relabelled_partitions_score_one() {
        let a = [0, 0, 1, 1, 2, 2, 2, 3];
        assert_eq!(adjusted_rand_index(&a, &a), 1.0);
        let relabelled = [7, 7, 0, 0, 5, 5, 5, 1];
        assert!((adjusted_rand_index(&a, &relabelled) - 1.0).abs() < 1e-15);
        // Trivial partitions.
        assert_eq!(adjusted_rand_index(&[3; 10], &[4; 10]), 1.0);
        let singletons: Vec<usize> = (0..10).collect();
        assert_eq!(adjusted_rand_index(&singletons, &singletons), 1.0);
        assert_eq!(adjusted_rand_index(&[], &[]), 1.0);
    }

    #[test]
    fn ari_matches_hand_computed_example() {
        // Contingency [[2,1,0],[0,1,2]]: index 2, expected 6·3/15 = 1.2, max 4.5.
        let a = [0, 0, 0, 1, 1, 1];
        let b = [0, 0, 1, 1, 2, 2];
        let want = (2.0 - 1.2) / (4.5 - 1.2);
        assert!((adjusted_rand_index(&a, &b) - want).abs() < 1e-15);
        assert!((adjusted_rand_index(&a, &b) - 0.242_424_242_424_242_4).abs() < 1e-15);
        assert!(
            (adjusted_rand_index(&b, &a) - want).abs() < 1e-15,
            "symmetric"
        );
        // Worse than chance is negative.
        assert!(adjusted_rand_index(&[0, 0, 1, 1], &[0, 1, 0, 1]) < 0.0);
    }

    #[test]
    fn ari_of_independent_labels_is_near_zero() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let a: Vec<usize> = (0..20_000).map(|_| rng.random_range(0..5)).collect();
        let b: Vec<usize> = (0..20_000).map(|_| rng.random_range(0..7)).collect();
        let ari = adjusted_rand_index(&a, &b);
        assert!(ari.abs() < 0.005, "{ari}");
        // A partly right labeling lands in between.
        let mixed: Vec<usize> = a
            .iter()
            .zip(&b)
            .enumerate()
            .map(|(i, (&x, &y))| if i % 2 == 0 { x } else { y })
            .collect();
        let ari = adjusted_rand_index(&a, &mixed);
        assert!(ari > 0.1 && ari < 0.6, "{ari}");
    }

    #[test]
    fn rms_distance_of_known_offsets() {
        let t = vec![Vec3::zeros(); 4];
        let e = vec![
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 3.0),
            Vec3::new(0.0, 0.0, 0.0),
        ];
        assert!((rms_distance(&e, &t) - (11.0_f64 / 4.0).sqrt()).abs() < 1e-15);
        assert_eq!(rms_distance(&t, &t), 0.0);
    }

    #[test]
    #[should_panic(expected = "different lengths")]
    fn rms_distance_rejects_mismatched_lengths() {
        rms_distance(&[Vec3::zeros()], &[]);
    }

    /// Distance to the triangle by dense barycentric sampling: an upper bound within
    /// `max edge / steps` of the truth.
    fn sampled_distance(p: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3, steps: usize) -> Real {
        let mut best = Real::INFINITY;
        for i in 0..=steps {
            for j in 0..=steps - i {
                let u = i as Real / steps as Real;
                let v = j as Real / steps as Real;
                let q = a + (b - a) * u + (c - a) * v;
                best = best.min((q - p).norm());
            }
        }
        best
    }

    #[test]
    fn point_triangle_distance_matches_dense_sampling() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let steps = 300;
        for _ in 0..200 {
            let [a, b, c] = [0; 3].map(|_| random_vec(&mut rng, 1.0));
            // Points all around, so every Voronoi region is hit.
            let p = random_vec(&mut rng, 2.0);
            let exact = point_triangle_distance(&p, &a, &b, &c);
            let sampled = sampled_distance(&p, &a, &b, &c, steps);
            let edge = [(b - a).norm(), (c - b).norm(), (a - c).norm()]
                .into_iter()
                .fold(0.0, Real::max);
            assert!(exact <= sampled + 1e-12, "{exact} > {sampled}");
            assert!(
                sampled - exact <= edge / steps as Real,
                "{exact} vs {sampled}"
            );
        }
    }

    #[test]
    fn point_triangle_distance_known_regions() {
        let a = Vec3::new(0.0, 0.0, 0.0);
        let b = Vec3::new(1.0, 0.0, 0.0);
        let c = Vec3::new(0.0, 1.0, 0.0);
        let d = |p: Vec3| point_triangle_distance(&p, &a, &b, &c);
        assert!((d(Vec3::new(0.2, 0.2, 0.5)) - 0.5).abs() < 1e-15, "face");
        assert!(
            (d(Vec3::new(-1.0, -1.0, 0.0)) - 2f64.sqrt()).abs() < 1e-15,
            "vertex a"
        );
        assert!(
            (d(Vec3::new(2.0, 0.0, 0.0)) - 1.0).abs() < 1e-15,
            "vertex b"
        );
        assert!(
            (d(Vec3::new(0.5, -2.0, 0.0)) - 2.0).abs() < 1e-15,
            "edge ab"
        );
        assert!(
            (d(Vec3::new(1.0, 1.0, 0.0)) - 0.5f64.sqrt()).abs() < 1e-15,
            "edge bc"
        );
        // Degenerate triangles: a segment and a point.
        let p = Vec3::new(0.5, 1.0, 0.0);
        assert!((point_triangle_distance(&p, &a, &b, &b) - 1.0).abs() < 1e-15);
        assert!((point_triangle_distance(&p, &a, &a, &a) - p.norm()).abs() < 1e-15);
    }

    /// A closed, bumpy sphere of `2 (n - 1) n` triangles with very uneven triangle sizes.
    fn bumpy_sphere(n: usize, rng: &mut ChaCha8Rng) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut v = vec![Vec3::new(0.0, 0.0, -1.0)];
        for i in 1..n {
            let theta = std::f64::consts::PI * i as Real / n as Real;
            for j in 0..n {
                let phi = std::f64::consts::TAU * j as Real / n as Real;
                let r = 1.0 + rng.random_range(-0.05..0.05);
                v.push(Vec3::new(
                    r * theta.sin() * phi.cos(),
                    r * theta.sin() * phi.sin(),
                    -r * theta.cos(),
                ));
            }
        }
        v.push(Vec3::new(0.0, 0.0, 1.0));
        let ring = |i: usize, j: usize| (1 + i * n + j % n) as u32;
        let last = v.len() as u32 - 1;
        let mut t = Vec::new();
        for j in 0..n {
            t.push([0, ring(0, j + 1), ring(0, j)]);
            t.push([last, ring(n - 2, j), ring(n - 2, j + 1)]);
        }
        for i in 0..n - 2 {
            for j in 0..n {
                t.push([ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)]);
                t.push([ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]);
            }
        }
        // A few huge triangles across the sphere, as a fan cap would be.
        t.push([0, last, ring(n / 2, 0)]);
        t.push([ring(1, 3), ring(n - 3, n / 2), ring(n / 2, n / 4)]);
        (v, t)
    }

    #[test]
    fn surface_distance_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (v, t) = bumpy_sphere(40, &mut rng);
        let surface = SurfaceDistance::new(&v, &t);
        let brute = |p: &Vec3| {
            t.iter()
                .map(|tri| {
                    let [a, b, c] = tri.map(|i| v[i as usize]);
                    point_triangle_distance(p, &a, &b, &c)
                })
                .fold(Real::INFINITY, Real::min)
        };
        for k in 0..2000 {
            // Near the surface, inside and far away.
            let scale = [1.2, 0.5, 5.0][k % 3];
            let p = random_vec(&mut rng, scale);
            let (fast, slow) = (surface.distance(&p), brute(&p));
            assert!((fast - slow).abs() < 1e-12, "{p}: {fast} vs {slow}");
        }
        // The vertices themselves are on the surface.
        assert_eq!(surface.rms(&v), 0.0);
    }

    #[test]
    fn surface_distance_of_tiny_and_empty_meshes() {
        let v = [Vec3::zeros(), Vec3::x(), Vec3::y()];
        let one = SurfaceDistance::new(&v, &[[0, 1, 2]]);
        assert!((one.distance(&Vec3::new(0.1, 0.1, 2.0)) - 2.0).abs() < 1e-15);
        assert!(
            (one.rms(&[Vec3::new(0.1, 0.1, 3.0), Vec3::new(0.1, 0.1, -4.0)]) - 12.5f64.sqrt())
                .abs()
                < 1e-12
        );
        let none = SurfaceDistance::new(&v, &[]);
        assert_eq!(none.distance(&Vec3::zeros()), Real::INFINITY);
        assert_eq!(none.rms(&[]), 0.0);
    }

    #[test]
    fn precision_recall_hand_example() {
        let predicted = [true, true, false, false, true, false];
        let truth = [true, false, true, false, true, true];
        let pr = precision_recall(&predicted, &truth);
        assert_eq!(
            pr,
            PrecisionRecall {
                precision: 2.0 / 3.0,
                recall: 0.5,
                true_positives: 2,
                false_positives: 1,
                false_negatives: 2,
            }
        );
        let nothing = precision_recall(&[false; 3], &[false; 3]);
        assert_eq!((nothing.precision, nothing.recall), (1.0, 1.0));
        let missed = precision_recall(&[false; 3], &[true, false, false]);
        assert_eq!((missed.precision, missed.recall), (1.0, 0.0));
    }

    #[test]
    fn part_purity_per_predicted_label() {
        let predicted = [4, 4, 4, 4, 1, 1, 9];
        let truth = [0, 0, 0, 1, 2, 2, 0];
        assert_eq!(
            part_purity(&predicted, &truth),
            vec![(1, 1.0), (4, 0.75), (9, 1.0)]
        );
        assert!(part_purity(&[], &[]).is_empty());
    }
}
