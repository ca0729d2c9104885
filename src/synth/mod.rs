//! Synthetic capture sessions with ground truth: the paper's two datasets (§6.1).
//!
//! Start with [`cylinder`] (1314 vertices, three segments, 22 frames) and [`dancer`]
//! (an articulated 13-part figure, ~3000 vertices, 200 frames); [`from_gltf`] makes one
//! from any skinned, animated glTF, posed with its own skin and animation. Both return a
//! [`SynthSequence`]: the reference [`Mesh`] (= frame 0's true pose), the observed
//! [`Frame`]s and the [`GroundTruth`] the solver is judged against (see
//! [`crate::metrics`]).
//!
//! Every generator works the same way:
//!
//! 1. build the reference mesh and the true part label of every vertex;
//! 2. for every frame, compute one [`RigidTransform`] per part (reference → frame) and
//!    move each vertex by its own part's transform, exactly;
//! 3. turn each frame's true vertex positions into observations with [`observe`]
//!    (vertex or surface sampling, missing data, noise, outliers, shuffling), drawing
//!    from one [`ChaCha8Rng`] seeded with [`SynthOptions::seed`], consumed in frame order.
//!
//! Everything is deterministic: the same options give the same sequence, bit for bit.

mod arm;
mod cylinder;
mod dancer;
mod gltf;
mod remesh;

pub use arm::arm;
pub use cylinder::cylinder;
pub use dancer::dancer;
pub use gltf::from_gltf;

use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::geometry::{Aabb, Frame, Mesh, Real, RigidTransform, Vec3};

/// Frame rate of the synthetic sequences: frame `i` is captured at `i / FPS` seconds.
pub const FPS: Real = 30.0;

/// How a sequence's true surfaces are turned into observed point clouds.
///
/// The defaults reproduce the paper's cylinder: every vertex observed exactly, shuffled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthOptions {
    /// Standard deviation of the isotropic Gaussian noise added to each inlier point (each
    /// coordinate independently), as a fraction of the reference bounding-box diagonal.
    /// Default 0: exact observations.
    pub noise: Real,
    /// Fraction of each frame's points that are outliers, in `[0, 1)`. Outliers are drawn
    /// uniformly in the capture volume: the bounding box of every frame's true vertex
    /// positions, grown by [`CAPTURE_MARGIN`] of the reference diagonal on each side (a
    /// capture system's clutter fills its working volume, not the subject's box). With
    /// `n_in` inliers there are `round(n_in * outliers / (1 - outliers))` of them.
    /// Default 0.
    pub outliers: Real,
    /// `true`: inliers are uniform, area-weighted random points on the true posed surface
    /// (its triangles); `false`: inliers are true posed vertices. Default `false` (the
    /// paper observes vertices).
    pub surface_sampling: bool,
    /// Fraction of the inlier candidates kept per frame (a random subset), in `(0, 1]`:
    /// `round(keep * vertex_count)` vertices without replacement, or as many surface
    /// samples. Simulates missing data. Default 1.
    pub keep: Real,
    /// If `Some(n)`: exactly `n` inlier points per frame (random vertices without
    /// replacement — at most the vertex count — or `n` surface samples). Overrides
    /// [`keep`](Self::keep). Default `None` (the dancer then uses 1000, as in the paper).
    pub points_per_frame: Option<usize>,
    /// Shuffle each frame's points, inliers and outliers mixed. With `false` the inliers
    /// come first (in increasing vertex order under vertex sampling), then the outliers.
    /// Default `true`.
    pub shuffle: bool,
    /// Seed of the one [`ChaCha8Rng`] all randomness is drawn from. Default 0.
    pub seed: u64,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            noise: 0.0,
            outliers: 0.0,
            surface_sampling: false,
            keep: 1.0,
            points_per_frame: None,
            shuffle: true,
            seed: 0,
        }
    }
}

/// The known answer of a synthetic sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Number of rigid parts.
    pub part_count: usize,
    /// Name of every part, indexed by part.
    pub part_names: Vec<String>,
    /// True part of every reference vertex.
    pub labels: Vec<usize>,
    /// `[frame][vertex]`: true vertex positions (frame 0 equals the reference mesh).
    pub positions: Vec<Vec<Vec3>>,
    /// `[frame][part]`: true rigid transform of each part, reference → frame.
    pub transforms: Vec<Vec<RigidTransform>>,
    /// `[frame][observation]`, in the frame's point order: was the point an injected outlier?
    pub outliers: Vec<Vec<bool>>,
    /// `[frame][observation]`: the vertex an inlier was taken at (vertex sampling), or the
    /// nearest vertex of the triangle it was sampled on (surface sampling); `None` for
    /// outliers.
    pub source_vertex: Vec<Vec<Option<u32>>>,
}

/// A synthetic capture session: reference mesh, observations and ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthSequence {
    /// Dataset name (`"cylinder"`, `"dancer"`, `"arm"`).
    pub name: String,
    /// The reference mesh; its pose is frame 0's true pose.
    pub mesh: Mesh,
    /// The observations; frame `i` has `time = i / 30`.
    pub frames: Vec<Frame>,
    /// What the solver should find.
    pub truth: GroundTruth,
}

/// What `rigidity synth` writes as `truth.json`: the reference mesh and the ground truth
/// (the observations go to `sequence.json`, the mesh also to `mesh.glb`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthDocument {
    /// Dataset name.
    pub name: String,
    /// The reference mesh (frame 0's true pose).
    pub reference: Mesh,
    /// The known answer.
    pub truth: GroundTruth,
}

/// Turns one frame's true vertex positions into observations.
///
/// `mesh_pose` are the posed vertex positions, `triangles` the mesh's triangles (used by
/// surface sampling), `diagonal` the reference bounding-box diagonal (the unit of
/// [`SynthOptions::noise`]), `capture` the box outliers are drawn in. Returns the points, whether each is an injected outlier, and
/// the source vertex of each inlier (see [`GroundTruth::source_vertex`]), all in the same
/// order.
///
/// Draws, in order: the inlier subset or surface samples, the noise, the outliers, the
/// shuffle permutation.
///
/// # Panics
///
/// If `opts.outliers` is not in `[0, 1)`, if `opts.keep` is not in `[0, 1]`, or if surface
/// sampling is asked of a mesh without triangles of positive area.
pub fn observe(
    mesh_pose: &[Vec3],
    triangles: &[[u32; 3]],
    opts: &SynthOptions,
    diagonal: Real,
    capture: &Aabb,
    rng: &mut ChaCha8Rng,
) -> (Vec<Vec3>, Vec<bool>, Vec<Option<u32>>) {
    assert!(
        (0.0..1.0).contains(&opts.outliers),
        "outlier fraction must be in [0, 1), got {}",
        opts.outliers
    );
    assert!(
        (0.0..=1.0).contains(&opts.keep),
        "keep fraction must be in [0, 1], got {}",
        opts.keep
    );
    let vertex_count = mesh_pose.len();
    let n_in = opts
        .points_per_frame
        .unwrap_or_else(|| (opts.keep * vertex_count as Real).round() as usize);

    let (mut points, mut sources): (Vec<Vec3>, Vec<Option<u32>>) = if opts.surface_sampling {
        surface_samples(mesh_pose, triangles, n_in, rng)
    } else {
        let n = n_in.min(vertex_count);
        let mut picked = rand::seq::index::sample(rng, vertex_count, n).into_vec();
        picked.sort_unstable();
        picked
            .into_iter()
            .map(|v| (mesh_pose[v], Some(v as u32)))
            .unzip()
    };

    if opts.noise > 0.0 {
        let sigma = opts.noise * diagonal;
        for p in &mut points {
            let d = Vec3::new(
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
            );
            *p += d * sigma;
        }
    }

    let inliers = points.len();
    let n_out = (inliers as Real * opts.outliers / (1.0 - opts.outliers)).round() as usize;
    let mut flags = vec![false; inliers];
    if n_out > 0 {
        let extent = capture.extent();
        for _ in 0..n_out {
            let u = Vec3::new(rng.random(), rng.random(), rng.random());
            points.push(capture.min + extent.component_mul(&u));
            sources.push(None);
            flags.push(true);
        }
    }

    if opts.shuffle {
        let mut perm: Vec<usize> = (0..points.len()).collect();
        perm.shuffle(rng);
        points = perm.iter().map(|&i| points[i]).collect();
        flags = perm.iter().map(|&i| flags[i]).collect();
        sources = perm.iter().map(|&i| sources[i]).collect();
    }
    (points, flags, sources)
}

/// `n` uniform, area-weighted samples on the triangles, each with the nearest vertex of
/// its triangle.
fn surface_samples(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    n: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<Vec3>, Vec<Option<u32>>) {
    let mut cumulative = Vec::with_capacity(triangles.len());
    let mut total = 0.0;
    for t in triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        total += 0.5 * (b - a).cross(&(c - a)).norm();
        cumulative.push(total);
    }
    assert!(
        n == 0 || total > 0.0,
        "surface sampling needs triangles of positive area"
    );
    (0..n)
        .map(|_| {
            let target = rng.random::<Real>() * total;
            let ti = cumulative
                .partition_point(|&c| c <= target)
                .min(triangles.len() - 1);
            let tri = triangles[ti];
            let [a, b, c] = tri.map(|i| positions[i as usize]);
            // NOTE: (1 - √r1, √r1 (1 - r2), √r1 r2) is uniform over the triangle.
            let r1: Real = rng.random::<Real>().sqrt();
            let r2: Real = rng.random();
            let p = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
            let nearest = tri
                .into_iter()
                .min_by(|&i, &j| {
                    let di = (positions[i as usize] - p).norm_squared();
                    let dj = (positions[j as usize] - p).norm_squared();
                    di.total_cmp(&dj)
                })
                .expect("a triangle has three vertices");
            (p, Some(nearest))
        })
        .unzip()
}

/// Moves every vertex by its own part's transform, observes every frame, and assembles
/// the sequence.
fn assemble(
    name: &str,
    mesh: Mesh,
    part_names: Vec<String>,
    labels: Vec<usize>,
    transforms: Vec<Vec<RigidTransform>>,
    opts: &SynthOptions,
) -> SynthSequence {
    let positions: Vec<Vec<Vec3>> = transforms
        .iter()
        .map(|frame| {
            mesh.vertices
                .iter()
                .zip(&labels)
                .map(|(x, &k)| frame[k].apply(x))
                .collect()
        })
        .collect();
    assemble_posed(
        name, mesh, part_names, labels, transforms, positions, FPS, opts,
    )
}

/// Observes every frame's true `positions` (frame `i` at `i / fps` seconds) with one rng
/// seeded from `opts.seed`, and assembles the sequence.
fn assemble_posed(
    name: &str,
    mesh: Mesh,
    part_names: Vec<String>,
    labels: Vec<usize>,
    transforms: Vec<Vec<RigidTransform>>,
    positions: Vec<Vec<Vec3>>,
    fps: Real,
    opts: &SynthOptions,
) -> SynthSequence {
    use rand::SeedableRng;

    let diagonal = mesh.bbox().diagonal();
    let capture = capture_volume(&positions, diagonal);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut frames = Vec::with_capacity(positions.len());
    let mut outliers = Vec::with_capacity(positions.len());
    let mut source_vertex = Vec::with_capacity(positions.len());
    for (i, pose) in positions.iter().enumerate() {
        let (points, flags, sources) =
            observe(pose, &mesh.triangles, opts, diagonal, &capture, &mut rng);
        frames.push(Frame {
            time: i as Real / fps,
            points,
        });
        outliers.push(flags);
        source_vertex.push(sources);
    }
    SynthSequence {
        name: name.to_owned(),
        mesh,
        frames,
        truth: GroundTruth {
            part_count: part_names.len(),
            part_names,
            labels,
            positions,
            transforms,
            outliers,
            source_vertex,
        },
    }
}

/// Margin of the capture volume around the performance, as a fraction of the reference
/// diagonal.
pub const CAPTURE_MARGIN: Real = 0.1;

/// The box outliers are drawn in: every pose's bounding box, grown by
/// [`CAPTURE_MARGIN`] × `diagonal`.
pub fn capture_volume(positions: &[Vec<Vec3>], diagonal: Real) -> Aabb {
    positions
        .iter()
        .fold(Aabb::empty(), |b, p| b.union(&Aabb::from_points(p)))
        .expanded(CAPTURE_MARGIN * diagonal)
}

/// Triangles of a closed tube: `rings` rings of `around` vertices each, stored ring after
/// ring starting at `base`, closed by a fan to a start pole (stored just before the rings)
/// and an end pole (just after them).
///
/// Counter-clockwise seen from outside when the rings advance along the tube's axis and
/// vertex `j` of a ring sits at angle `2πj/around` counter-clockwise about that axis.
fn closed_tube_triangles(base: u32, rings: usize, around: usize) -> Vec<[u32; 3]> {
    let start = base;
    let ring = |i: usize, j: usize| base + 1 + (i * around + j % around) as u32;
    let end = base + 1 + (rings * around) as u32;
    let mut tris = Vec::with_capacity(2 * around * rings);
    for j in 0..around {
        tris.push([start, ring(0, j + 1), ring(0, j)]);
    }
    for i in 0..rings - 1 {
        for j in 0..around {
            let (a, b, c, d) = (
                ring(i, j),
                ring(i, j + 1),
                ring(i + 1, j + 1),
                ring(i + 1, j),
            );
            tris.push([a, b, c]);
            tris.push([a, c, d]);
        }
    }
    for j in 0..around {
        tris.push([end, ring(rings - 1, j), ring(rings - 1, j + 1)]);
    }
    tris
}

/// A rotation `rotation` about the point `centre`.
fn rotation_about(rotation: nalgebra::UnitQuaternion<Real>, centre: &Vec3) -> RigidTransform {
    RigidTransform {
        rotation,
        translation: centre - rotation * centre,
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    //! Checks shared by the generators' tests.

    use std::collections::HashMap;

    use crate::geometry::{Real, Vec3};

    /// Asserts every edge is used exactly twice, once in each direction (closed, consistently
    /// oriented), and returns the signed volume (positive when the winding is outward).
    pub fn closed_oriented_volume(vertices: &[Vec3], triangles: &[[u32; 3]]) -> Real {
        let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
        for t in triangles {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1, "directed edge {a}->{b} used {n} times");
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}-{b} is a border");
        }
        triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::SurfaceDistance;
    use rand::SeedableRng;

    fn opts() -> SynthOptions {
        SynthOptions::default()
    }

    #[test]
    fn default_options_observe_every_vertex_exactly_shuffled() {
        let s = cylinder(&opts());
        for (f, frame) in s.frames.iter().enumerate() {
            assert_eq!(frame.points.len(), s.mesh.vertices.len());
            assert!(s.truth.outliers[f].iter().all(|&o| !o));
            let mut seen = vec![false; s.mesh.vertices.len()];
            for (p, src) in frame.points.iter().zip(&s.truth.source_vertex[f]) {
                let v = src.expect("inlier has a source") as usize;
                assert!(!seen[v], "vertex {v} observed twice");
                seen[v] = true;
                assert_eq!(*p, s.truth.positions[f][v]);
            }
        }
        // Shuffled: the points are not in vertex order.
        let in_order = s.truth.source_vertex[3]
            .windows(2)
            .filter(|w| w[0] < w[1])
            .count();
        assert!(in_order < s.mesh.vertices.len() * 3 / 4);
    }

    #[test]
    fn unshuffled_points_are_the_vertices_in_order() {
        let s = cylinder(&SynthOptions {
            shuffle: false,
            ..opts()
        });
        assert_eq!(s.frames[7].points, s.truth.positions[7]);
    }

    #[test]
    fn noise_has_the_requested_standard_deviation() {
        let o = SynthOptions {
            noise: 0.01,
            shuffle: false,
            ..opts()
        };
        let s = cylinder(&o);
        let diag = s.mesh.bbox().diagonal();
        let mut sum = 0.0;
        let mut sum_sq = 0.0;
        let mut n = 0.0;
        for (frame, truth) in s.frames.iter().zip(&s.truth.positions) {
            for (p, t) in frame.points.iter().zip(truth) {
                for c in (p - t).iter() {
                    sum += c;
                    sum_sq += c * c;
                    n += 1.0;
                }
            }
        }
        let std = (sum_sq / n).sqrt();
        assert!(
            (std / (0.01 * diag) - 1.0).abs() < 0.02,
            "std {std}, expected {}",
            0.01 * diag
        );
        assert!((sum / n).abs() < 0.001 * diag);
    }

    #[test]
    fn outlier_fraction_is_respected_and_flagged() {
        let o = SynthOptions {
            outliers: 0.2,
            ..opts()
        };
        let s = cylinder(&o);
        let n_in = s.mesh.vertices.len();
        let expected = (n_in as Real * 0.25).round() as usize;
        for f in 0..s.frames.len() {
            let flags = &s.truth.outliers[f];
            assert_eq!(flags.len(), s.frames[f].points.len());
            assert_eq!(flags.iter().filter(|&&o| o).count(), expected);
            assert_eq!(s.frames[f].points.len(), n_in + expected);
            let bbox = capture_volume(&s.truth.positions, s.mesh.bbox().diagonal());
            for ((p, &out), src) in s.frames[f]
                .points
                .iter()
                .zip(flags)
                .zip(&s.truth.source_vertex[f])
            {
                assert_eq!(out, src.is_none());
                if out {
                    let inside = (0..3).all(|k| bbox.min[k] <= p[k] && p[k] <= bbox.max[k]);
                    assert!(inside, "outlier {p} outside {bbox:?}");
                }
            }
        }
        // Mixed in: outliers are not all at the end.
        let first_outlier = s.truth.outliers[5].iter().position(|&o| o).unwrap();
        assert!(first_outlier < n_in);
    }

    #[test]
    fn keep_fraction_selects_distinct_vertices() {
        let s = cylinder(&SynthOptions {
            keep: 0.5,
            ..opts()
        });
        let n = s.mesh.vertices.len();
        let want = (0.5 * n as Real).round() as usize;
        let mut sets = Vec::new();
        for f in 0..s.frames.len() {
            assert_eq!(s.frames[f].points.len(), want);
            let mut v: Vec<u32> = s.truth.source_vertex[f]
                .iter()
                .map(|s| s.unwrap())
                .collect();
            v.sort_unstable();
            v.dedup();
            assert_eq!(v.len(), want);
            sets.push(v);
        }
        assert_ne!(sets[1], sets[2], "each frame draws its own subset");
    }

    #[test]
    fn points_per_frame_is_exact_for_both_samplings() {
        for surface_sampling in [false, true] {
            let s = cylinder(&SynthOptions {
                points_per_frame: Some(321),
                keep: 0.1,
                outliers: 0.1,
                surface_sampling,
                ..opts()
            });
            for f in 0..s.frames.len() {
                let inliers = s.truth.outliers[f].iter().filter(|&&o| !o).count();
                assert_eq!(inliers, 321);
                assert_eq!(s.frames[f].points.len(), 321 + 36);
            }
        }
    }

    #[test]
    fn surface_samples_lie_on_the_true_surface_near_their_source() {
        let s = cylinder(&SynthOptions {
            surface_sampling: true,
            ..opts()
        });
        let diag = s.mesh.bbox().diagonal();
        for f in [0, 10, 21] {
            let pose = &s.truth.positions[f];
            let surface = SurfaceDistance::new(pose, &s.mesh.triangles);
            assert!(surface.rms(&s.frames[f].points) < 1e-12);
            for (p, src) in s.frames[f].points.iter().zip(&s.truth.source_vertex[f]) {
                let v = src.unwrap() as usize;
                // Cap fans are the largest triangles: radius 0.15 of a unit height.
                assert!((p - pose[v]).norm() < 0.11 * diag);
            }
        }
        // Not the vertices themselves.
        let at_vertex = s.frames[4]
            .points
            .iter()
            .zip(&s.truth.source_vertex[4])
            .filter(|(p, v)| **p == s.truth.positions[4][v.unwrap() as usize])
            .count();
        assert_eq!(at_vertex, 0);
    }

    #[test]
    fn surface_sampling_is_area_weighted() {
        // Two triangles, the second three times the area of the first.
        let pos = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(10.0, 0.0, 0.0),
            Vec3::new(13.0, 0.0, 0.0),
            Vec3::new(10.0, 1.0, 0.0),
        ];
        let tris = [[0, 1, 2], [3, 4, 5]];
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let o = SynthOptions {
            surface_sampling: true,
            points_per_frame: Some(20_000),
            ..opts()
        };
        let (pts, _, src) = observe(&pos, &tris, &o, 1.0, &Aabb::from_points(&pos), &mut rng);
        let second = pts.iter().filter(|p| p.x > 5.0).count() as Real / pts.len() as Real;
        assert!((second - 0.75).abs() < 0.01, "{second}");
        for (p, s) in pts.iter().zip(&src) {
            let v = s.unwrap() as usize;
            let tri = if v < 3 { &tris[0] } else { &tris[1] };
            let d = (p - pos[v]).norm();
            for &w in tri {
                assert!(d <= (p - pos[w as usize]).norm());
            }
        }
    }

    #[test]
    fn same_seed_same_sequence_other_seed_other_sequence() {
        let o = SynthOptions {
            noise: 0.005,
            outliers: 0.1,
            keep: 0.8,
            seed: 42,
            ..opts()
        };
        let a = cylinder(&o);
        let b = cylinder(&o);
        assert_eq!(a, b);
        let c = cylinder(&SynthOptions { seed: 43, ..o });
        assert_eq!(a.mesh, c.mesh);
        assert_eq!(a.truth.positions, c.truth.positions);
        assert_ne!(a.frames, c.frames);
    }

    #[test]
    fn options_round_trip_through_json_with_defaults_filled_in() {
        let o: SynthOptions = serde_json::from_str(r#"{"noise":0.01,"seed":7}"#).unwrap();
        assert_eq!(
            o,
            SynthOptions {
                noise: 0.01,
                seed: 7,
                ..opts()
            }
        );
        let back: SynthOptions = serde_json::from_str(&serde_json::to_string(&o).unwrap()).unwrap();
        assert_eq!(back, o);
    }

    #[test]
    fn closed_tube_is_closed_and_outward() {
        // A unit-radius square-section tube along +z.
        let around = 4;
        let mut v = vec![Vec3::new(0.0, 0.0, -1.0)];
        for z in [0.0, 1.0, 2.0] {
            for j in 0..around {
                let a = std::f64::consts::TAU * j as Real / around as Real;
                v.push(Vec3::new(a.cos(), a.sin(), z));
            }
        }
        v.push(Vec3::new(0.0, 0.0, 3.0));
        let t = closed_tube_triangles(0, 3, around);
        assert_eq!(t.len(), 2 * around * 3);
        let vol = test_support::closed_oriented_volume(&v, &t);
        assert!(vol > 0.0);
    }
}
