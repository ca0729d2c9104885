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
mod creature;
mod cylinder;
mod dancer;
mod gltf;
mod raycast;
mod remesh;

pub use arm::arm;
pub use creature::{CreatureOptions, creature};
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

/// Where a frame's inlier points come from on the true posed surface.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Capture {
    /// At the true posed vertices, each at most once: the paper's synthetic experiments
    /// (§6.1). No sensor works this way; it is kept as the control.
    #[default]
    Vertices,
    /// Uniform, area-weighted random points on the true posed triangles: a capture that
    /// covers the whole surface (a dome of cameras), sampling it rather than its vertices.
    Surface,
    /// What a fixed rig of [`SynthOptions::cameras`] depth sensors around the subject sees
    /// (see [`Rig`]): area-uniform points on the surface that face a sensor and that no
    /// other part of the surface hides from it (ray-cast), each with its noise along that
    /// sensor's ray. Regions no sensor sees (between the legs, the underside) get no points.
    Cameras,
}

impl Capture {
    /// Every capture, in the order of the accuracy suite's tables.
    pub const ALL: [Capture; 3] = [Capture::Surface, Capture::Cameras, Capture::Vertices];

    /// The capture's name in the CLI and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Capture::Vertices => "vertices",
            Capture::Surface => "surface",
            Capture::Cameras => "cameras",
        }
    }
}

impl std::fmt::Display for Capture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Capture {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Capture::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("unknown capture `{s}` (expected vertices, surface or cameras)"))
    }
}

/// How a sequence's true surfaces are turned into observed point clouds.
///
/// The defaults reproduce the paper's cylinder: every vertex observed exactly, shuffled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthOptions {
    /// Where the inliers come from: the vertices, the surface, or what a rig of depth
    /// sensors sees. Default [`Capture::Vertices`] (the paper's experiments; the CLI's
    /// default is `surface`).
    pub capture: Capture,
    /// Number of depth sensors of the [`Capture::Cameras`] rig, at least 1. Default 3.
    pub cameras: usize,
    /// Standard deviation of the Gaussian noise added to each inlier point, as a fraction
    /// of the reference bounding-box diagonal: on each coordinate independently, or, with
    /// [`Capture::Cameras`], along the ray from the sensor that saw the point (a depth
    /// sensor errs in depth). Default 0: exact observations.
    pub noise: Real,
    /// Fraction of each frame's points that are outliers, in `[0, 1)`. Outliers are drawn
    /// uniformly in the capture volume: the bounding box of every frame's true vertex
    /// positions, grown by [`CAPTURE_MARGIN`] of the reference diagonal on each side (a
    /// capture system's clutter fills its working volume, not the subject's box). With
    /// `n_in` inliers there are `round(n_in * outliers / (1 - outliers))` of them.
    /// Default 0.
    pub outliers: Real,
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
            capture: Capture::Vertices,
            cameras: 3,
            noise: 0.0,
            outliers: 0.0,
            keep: 1.0,
            points_per_frame: None,
            shuffle: true,
            seed: 0,
        }
    }
}

/// A fixed rig of depth sensors around the capture volume, the same in every frame.
///
/// The sensors stand on a circle about the subject's up axis through the capture volume's
/// centre, evenly spaced in azimuth (the first towards `up × x`, or `up × y` when `up` is
/// along x), [`SENSOR_ELEVATION`] above the horizontal, at one capture-volume diagonal
/// from the centre: far enough that each sees the whole subject, as a depth camera on a
/// tripod does.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Every sensor's position.
    pub sensors: Vec<Vec3>,
}

/// How far above the horizontal the [`Rig`]'s sensors look down on the subject: about a
/// tripod's height for a person at a few metres.
pub const SENSOR_ELEVATION: Real = 25.0 * std::f64::consts::PI / 180.0;

impl Rig {
    /// `count` sensors around `capture`, `up` being the subject's up axis.
    pub fn around(capture: &Aabb, up: &Vec3, count: usize) -> Self {
        let up = up.normalize();
        let side = if up.cross(&Vec3::x()).norm() > 0.5 {
            up.cross(&Vec3::x())
        } else {
            up.cross(&Vec3::y())
        }
        .normalize();
        let across = up.cross(&side);
        let (centre, distance) = (capture.center(), capture.diagonal());
        let sensors = (0..count)
            .map(|i| {
                let azimuth = std::f64::consts::TAU * i as Real / count as Real;
                let horizontal = side * azimuth.cos() + across * azimuth.sin();
                centre
                    + distance * (horizontal * SENSOR_ELEVATION.cos() + up * SENSOR_ELEVATION.sin())
            })
            .collect();
        Self { sensors }
    }
}

/// What every frame of a sequence is observed in: the unit of noise, the box outliers
/// are drawn in, the sensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    /// The reference bounding-box diagonal: the unit of [`SynthOptions::noise`].
    pub diagonal: Real,
    /// The box outliers are drawn in (see [`capture_volume`]).
    pub capture: Aabb,
    /// The depth sensors of [`Capture::Cameras`].
    pub rig: Rig,
}

impl Stage {
    /// The stage of a sequence whose true poses are `positions` (frame 0 the reference),
    /// `up` its up axis.
    pub fn new(positions: &[Vec<Vec3>], up: &Vec3, opts: &SynthOptions) -> Self {
        let diagonal = Aabb::from_points(&positions[0]).diagonal();
        let capture = capture_volume(positions, diagonal);
        let rig = Rig::around(&capture, up, opts.cameras);
        Self {
            diagonal,
            capture,
            rig,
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
/// the surface and camera captures), `stage` the sequence's unit of noise, outlier box
/// and sensors. Returns the points, whether each is an injected outlier, and the source
/// vertex of each inlier (see [`GroundTruth::source_vertex`]), all in the same order.
///
/// Draws, in order: the inlier subset or surface samples, the noise, the outliers, the
/// shuffle permutation. The noise is drawn after every sample, so two option sets that
/// differ only in `noise` observe the same points before their noise.
///
/// # Panics
///
/// If `opts.outliers` is not in `[0, 1)`, if `opts.keep` is not in `[0, 1]`, if the
/// cameras capture has no sensor, or if a surface or camera capture is asked of a mesh
/// without triangles of positive area.
pub fn observe(
    mesh_pose: &[Vec3],
    triangles: &[[u32; 3]],
    opts: &SynthOptions,
    stage: &Stage,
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

    let sigma = opts.noise * stage.diagonal;
    let (mut points, mut sources): (Vec<Vec3>, Vec<Option<u32>>) = match opts.capture {
        Capture::Vertices => {
            let n = n_in.min(vertex_count);
            let mut picked = rand::seq::index::sample(rng, vertex_count, n).into_vec();
            picked.sort_unstable();
            let (mut points, sources): (Vec<Vec3>, Vec<Option<u32>>) = picked
                .into_iter()
                .map(|v| (mesh_pose[v], Some(v as u32)))
                .unzip();
            add_isotropic_noise(&mut points, sigma, rng);
            (points, sources)
        }
        Capture::Surface => {
            let samples = SurfaceSampler::new(mesh_pose, triangles);
            let (mut points, sources): (Vec<Vec3>, Vec<Option<u32>>) = (0..n_in)
                .map(|_| {
                    let s = samples.draw(rng);
                    (s.point, Some(s.nearest))
                })
                .unzip();
            add_isotropic_noise(&mut points, sigma, rng);
            (points, sources)
        }
        Capture::Cameras => {
            let seen = camera_samples(mesh_pose, triangles, &stage.rig, n_in, rng);
            let mut points = Vec::with_capacity(seen.len());
            let mut sources = Vec::with_capacity(seen.len());
            for s in &seen {
                let ray = (s.sample.point - stage.rig.sensors[s.sensor]).normalize();
                let depth_error: Real = rng.sample(StandardNormal);
                points.push(s.sample.point + ray * (depth_error * sigma));
                sources.push(Some(s.sample.nearest));
            }
            (points, sources)
        }
    };

    let inliers = points.len();
    let n_out = (inliers as Real * opts.outliers / (1.0 - opts.outliers)).round() as usize;
    let mut flags = vec![false; inliers];
    if n_out > 0 {
        let extent = stage.capture.extent();
        for _ in 0..n_out {
            let u = Vec3::new(rng.random(), rng.random(), rng.random());
            points.push(stage.capture.min + extent.component_mul(&u));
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

/// Adds isotropic Gaussian noise of standard deviation `sigma` on every coordinate (draws
/// nothing when `sigma` is 0).
fn add_isotropic_noise(points: &mut [Vec3], sigma: Real, rng: &mut ChaCha8Rng) {
    if sigma > 0.0 {
        for p in points {
            let d = Vec3::new(
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
            );
            *p += d * sigma;
        }
    }
}

/// A point drawn on a mesh's surface.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SurfaceSample {
    point: Vec3,
    /// The triangle it lies on.
    triangle: u32,
    /// The vertex of that triangle nearest to it.
    nearest: u32,
}

/// Draws points uniformly per unit of area on a posed mesh's triangles.
struct SurfaceSampler<'a> {
    positions: &'a [Vec3],
    triangles: &'a [[u32; 3]],
    /// Running sum of the triangles' areas.
    cumulative: Vec<Real>,
}

impl<'a> SurfaceSampler<'a> {
    fn new(positions: &'a [Vec3], triangles: &'a [[u32; 3]]) -> Self {
        let mut total = 0.0;
        let cumulative = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                total += 0.5 * (b - a).cross(&(c - a)).norm();
                total
            })
            .collect();
        Self {
            positions,
            triangles,
            cumulative,
        }
    }

    /// One sample: a triangle with probability proportional to its area, then a uniform
    /// point on it.
    ///
    /// # Panics
    ///
    /// If the mesh has no triangle of positive area.
    fn draw(&self, rng: &mut ChaCha8Rng) -> SurfaceSample {
        let total = self.cumulative.last().copied().unwrap_or(0.0);
        assert!(
            total > 0.0,
            "surface sampling needs triangles of positive area"
        );
        let target = rng.random::<Real>() * total;
        let ti = self
            .cumulative
            .partition_point(|&c| c <= target)
            .min(self.triangles.len() - 1);
        let tri = self.triangles[ti];
        let [a, b, c] = tri.map(|i| self.positions[i as usize]);
        // NOTE: (1 - √r1, √r1 (1 - r2), √r1 r2) is uniform over the triangle.
        let r1: Real = rng.random::<Real>().sqrt();
        let r2: Real = rng.random();
        let point = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
        let nearest = tri
            .into_iter()
            .min_by(|&i, &j| {
                let di = (self.positions[i as usize] - point).norm_squared();
                let dj = (self.positions[j as usize] - point).norm_squared();
                di.total_cmp(&dj)
            })
            .expect("a triangle has three vertices");
        SurfaceSample {
            point,
            triangle: ti as u32,
            nearest,
        }
    }
}

/// A surface point one of the rig's sensors sees.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SeenSample {
    sample: SurfaceSample,
    /// The sensor that sees it.
    sensor: usize,
}

/// Draws on a sensor's visible surface, per unit of visible area, this many times the
/// points asked at most: a subject that almost no sensor sees gets fewer points rather
/// than an endless loop.
const MAX_DRAWS_PER_POINT: usize = 200;

/// `n` points seen by the rig: each draw picks a sensor uniformly and a surface point
/// uniformly per unit of area, and keeps it when its triangle faces that sensor and no
/// other triangle crosses the ray between them. Every sensor's points are thus uniform on
/// the surface it sees, and a place that two sensors see gets the points of both.
fn camera_samples(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    rig: &Rig,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<SeenSample> {
    assert!(
        !rig.sensors.is_empty(),
        "the cameras capture needs a sensor"
    );
    let sampler = SurfaceSampler::new(positions, triangles);
    let bvh = raycast::Bvh::new(positions, triangles);
    let mut seen = Vec::with_capacity(n);
    for _ in 0..n.saturating_mul(MAX_DRAWS_PER_POINT) {
        if seen.len() == n {
            break;
        }
        let sensor = rng.random_range(0..rig.sensors.len());
        let sample = sampler.draw(rng);
        let eye = rig.sensors[sensor];
        if faces(
            positions,
            &triangles[sample.triangle as usize],
            &sample.point,
            &eye,
        ) && !bvh.occluded(&eye, &sample.point, Some(sample.triangle))
        {
            seen.push(SeenSample { sample, sensor });
        }
    }
    seen
}

/// Does the triangle (wound counter-clockwise seen from outside) face `eye` at `point`?
fn faces(positions: &[Vec3], triangle: &[u32; 3], point: &Vec3, eye: &Vec3) -> bool {
    let [a, b, c] = triangle.map(|i| positions[i as usize]);
    (b - a).cross(&(c - a)).dot(&(eye - point)) > 0.0
}

/// Moves every vertex by its own part's transform, observes every frame, and assembles
/// the sequence.
fn assemble(
    name: &str,
    mesh: Mesh,
    part_names: Vec<String>,
    labels: Vec<usize>,
    transforms: Vec<Vec<RigidTransform>>,
    up: Vec3,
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
        name, mesh, part_names, labels, transforms, positions, FPS, up, opts,
    )
}

/// Observes every frame's true `positions` (frame `i` at `i / fps` seconds; `up` the
/// subject's up axis, which the camera rig stands on) with one rng seeded from
/// `opts.seed`, and assembles the sequence.
fn assemble_posed(
    name: &str,
    mesh: Mesh,
    part_names: Vec<String>,
    labels: Vec<usize>,
    transforms: Vec<Vec<RigidTransform>>,
    positions: Vec<Vec<Vec3>>,
    fps: Real,
    up: Vec3,
    opts: &SynthOptions,
) -> SynthSequence {
    use rand::SeedableRng;

    let stage = Stage::new(&positions, &up, opts);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut frames = Vec::with_capacity(positions.len());
    let mut outliers = Vec::with_capacity(positions.len());
    let mut source_vertex = Vec::with_capacity(positions.len());
    for (i, pose) in positions.iter().enumerate() {
        let (points, flags, sources) = observe(pose, &mesh.triangles, opts, &stage, &mut rng);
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
    fn noise_has_the_requested_standard_deviation_on_every_axis() {
        // The same seed with and without noise: a frame's samples are drawn before its
        // noise, so in frame 0 the difference is the noise alone (at the vertices, or on
        // the surface; later frames draw other samples once noise was drawn).
        for capture in [Capture::Vertices, Capture::Surface] {
            let exact = SynthOptions {
                capture,
                points_per_frame: Some(20_000),
                shuffle: false,
                ..opts()
            };
            let o = SynthOptions {
                noise: 0.01,
                ..exact.clone()
            };
            let (s, e) = (cylinder(&o), cylinder(&exact));
            let diag = s.mesh.bbox().diagonal();
            let mut sum = Vec3::zeros();
            let mut sum_sq = Vec3::zeros();
            let mut n = 0.0;
            for (frame, truth) in s.frames.iter().zip(&e.frames).take(1) {
                for (p, t) in frame.points.iter().zip(&truth.points) {
                    let d = p - t;
                    sum += d;
                    sum_sq += d.component_mul(&d);
                    n += 1.0;
                }
            }
            for axis in 0..3 {
                let std = (sum_sq[axis] / n).sqrt();
                assert!(
                    (std / (0.01 * diag) - 1.0).abs() < 0.03,
                    "{capture}, axis {axis}: std {std}, expected {}",
                    0.01 * diag
                );
                assert!((sum[axis] / n).abs() < 0.001 * diag);
            }
        }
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
    fn points_per_frame_is_exact_for_every_capture() {
        for capture in Capture::ALL {
            let s = cylinder(&SynthOptions {
                points_per_frame: Some(321),
                keep: 0.1,
                outliers: 0.1,
                capture,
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
            capture: Capture::Surface,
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
            capture: Capture::Surface,
            points_per_frame: Some(20_000),
            ..opts()
        };
        let stage = Stage::new(std::slice::from_ref(&pos), &Vec3::z(), &o);
        let (pts, _, src) = observe(&pos, &tris, &o, &stage, &mut rng);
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

    /// Pearson's χ² of `observed` counts against `expected` ones.
    fn chi_square(observed: &[usize], expected: &[Real]) -> Real {
        observed
            .iter()
            .zip(expected)
            .map(|(&o, &e)| (o as Real - e).powi(2) / e)
            .sum()
    }

    #[test]
    fn surface_density_is_uniform_per_unit_of_area() {
        // 300 scattered triangles, their sizes over three orders of magnitude of area, in
        // twenty bins of equal total area, from the smallest triangles to the largest: a
        // sampler that favoured small or large triangles would fill some bins more than
        // others.
        let mut shapes = ChaCha8Rng::seed_from_u64(2);
        let mut mesh = Mesh {
            vertices: Vec::new(),
            triangles: Vec::new(),
        };
        for i in 0..300u32 {
            let scale = (10.0 as Real).powf(shapes.random_range(-0.75..0.75));
            let origin = Vec3::new(3.0 * i as Real, 0.0, 0.0);
            let mut corner =
                || origin + scale * Vec3::new(shapes.random(), shapes.random(), shapes.random());
            mesh.vertices.extend([corner(), corner(), corner()]);
            mesh.triangles.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        let area = |t: &[u32; 3]| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            0.5 * (b - a).cross(&(c - a)).norm()
        };
        let mut by_area: Vec<usize> = (0..mesh.triangles.len()).collect();
        by_area.sort_by(|&i, &j| area(&mesh.triangles[i]).total_cmp(&area(&mesh.triangles[j])));
        let total: Real = mesh.triangles.iter().map(area).sum();
        const BINS: usize = 20;
        let mut bin_of = vec![0; mesh.triangles.len()];
        let mut bin_area = [0.0; BINS];
        let mut running = 0.0;
        for &t in &by_area {
            let b = ((running / total * BINS as Real) as usize).min(BINS - 1);
            bin_of[t] = b;
            bin_area[b] += area(&mesh.triangles[t]);
            running += area(&mesh.triangles[t]);
        }
        let smallest = area(&mesh.triangles[by_area[0]]);
        let largest = area(&mesh.triangles[*by_area.last().unwrap()]);
        assert!(largest > 300.0 * smallest, "{smallest} .. {largest}");

        let n = 100_000;
        let sampler = SurfaceSampler::new(&mesh.vertices, &mesh.triangles);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut counts = [0; BINS];
        // Within a triangle: the four triangles cut by its edges' midpoints have equal areas.
        let mut quarters = [0; 4];
        for _ in 0..n {
            let s = sampler.draw(&mut rng);
            counts[bin_of[s.triangle as usize]] += 1;
            let [a, b, c] = mesh.triangles[s.triangle as usize].map(|i| mesh.vertices[i as usize]);
            // Barycentric coordinates of the point.
            let (e1, e2, d) = (b - a, c - a, s.point - a);
            let (d11, d12, d22) = (e1.dot(&e1), e1.dot(&e2), e2.dot(&e2));
            let (d1, d2) = (d.dot(&e1), d.dot(&e2));
            let det = d11 * d22 - d12 * d12;
            let v = (d22 * d1 - d12 * d2) / det;
            let w = (d11 * d2 - d12 * d1) / det;
            let u = 1.0 - v - w;
            quarters[if u > 0.5 {
                0
            } else if v > 0.5 {
                1
            } else if w > 0.5 {
                2
            } else {
                3
            }] += 1;
        }
        let expected: Vec<Real> = bin_area.iter().map(|a| a / total * n as Real).collect();
        // 99.9th percentiles of χ² with 19 and 3 degrees of freedom.
        let across = chi_square(&counts, &expected);
        assert!(
            across < 43.82,
            "χ² across triangle sizes {across}: {counts:?}"
        );
        let within = chi_square(&quarters, &[n as Real / 4.0; 4]);
        assert!(within < 16.27, "χ² within triangles {within}: {quarters:?}");
    }

    /// The arm in frame 70, bent: its parts hide one another from some sensors.
    fn bent_arm() -> (Vec<Vec3>, Vec<[u32; 3]>, Stage) {
        let s = arm(&SynthOptions {
            points_per_frame: Some(1),
            ..opts()
        });
        let stage = Stage::new(&s.truth.positions, &Vec3::z(), &opts());
        (s.truth.positions[70].clone(), s.mesh.triangles, stage)
    }

    #[test]
    fn cameras_see_no_back_facing_or_hidden_surface() {
        let (pose, tris, stage) = bent_arm();
        assert_eq!(stage.rig.sensors.len(), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let seen = camera_samples(&pose, &tris, &stage.rig, 4000, &mut rng);
        assert_eq!(seen.len(), 4000);
        let mut per_sensor = [0; 3];
        for s in &seen {
            let eye = stage.rig.sensors[s.sensor];
            let t = tris[s.sample.triangle as usize];
            assert!(faces(&pose, &t, &s.sample.point, &eye), "{s:?} faces away");
            assert!(
                !raycast::occluded_brute_force(
                    &pose,
                    &tris,
                    &eye,
                    &s.sample.point,
                    Some(s.sample.triangle)
                ),
                "{s:?} is hidden from its sensor"
            );
            per_sensor[s.sensor] += 1;
        }
        assert!(per_sensor.iter().all(|&n| n > 1000), "{per_sensor:?}");

        // And what the sensors miss is really hidden: a surface sample that none of them
        // sees faces away from, or is occluded for, every sensor — and there are such.
        let sampler = SurfaceSampler::new(&pose, &tris);
        let bvh = raycast::Bvh::new(&pose, &tris);
        let mut unseen = 0;
        for _ in 0..2000 {
            let s = sampler.draw(&mut rng);
            let t = tris[s.triangle as usize];
            let visible: Vec<bool> = stage
                .rig
                .sensors
                .iter()
                .map(|eye| {
                    faces(&pose, &t, &s.point, eye)
                        && !bvh.occluded(eye, &s.point, Some(s.triangle))
                })
                .collect();
            let brute: Vec<bool> = stage
                .rig
                .sensors
                .iter()
                .map(|eye| {
                    faces(&pose, &t, &s.point, eye)
                        && !raycast::occluded_brute_force(
                            &pose,
                            &tris,
                            eye,
                            &s.point,
                            Some(s.triangle),
                        )
                })
                .collect();
            assert_eq!(visible, brute);
            if visible.iter().all(|v| !v) {
                unseen += 1;
            }
        }
        assert!(unseen > 50, "only {unseen} of 2000 surface samples unseen");
    }

    #[test]
    fn camera_noise_lies_along_each_sensors_ray_at_the_level_asked() {
        let exact = SynthOptions {
            capture: Capture::Cameras,
            points_per_frame: Some(500),
            shuffle: false,
            seed: 4,
            ..opts()
        };
        let noisy = SynthOptions {
            noise: 0.01,
            ..exact.clone()
        };
        let (a, b) = (arm(&exact), arm(&noisy));
        let stage = Stage::new(&a.truth.positions, &Vec3::z(), &exact);
        let sigma = 0.01 * stage.diagonal;
        let (mut sum, mut sum_sq, mut n) = (0.0, 0.0, 0.0);
        for (fa, fb) in a.frames.iter().zip(&b.frames).step_by(5) {
            for (p, q) in fa.points.iter().zip(&fb.points) {
                let d = q - p;
                // Along the ray of one of the sensors, to rounding.
                let along = stage
                    .rig
                    .sensors
                    .iter()
                    .map(|eye| (p - eye).normalize())
                    .min_by(|r, s| d.cross(r).norm().total_cmp(&d.cross(s).norm()))
                    .unwrap();
                assert!(
                    d.cross(&along).norm() < 1e-9 * stage.diagonal,
                    "{d} off the ray"
                );
                let depth = d.dot(&along);
                sum += depth;
                sum_sq += depth * depth;
                n += 1.0;
            }
        }
        let std = (sum_sq / n).sqrt();
        assert!(
            (std / sigma - 1.0).abs() < 0.03,
            "std {std}, expected {sigma}"
        );
        assert!((sum / n).abs() < 0.05 * sigma);
    }

    #[test]
    fn rig_stands_around_the_subject_above_its_middle() {
        let capture = Aabb::from_points(&[Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 2.0)]);
        let rig = Rig::around(&capture, &Vec3::z(), 4);
        let centre = capture.center();
        for (i, eye) in rig.sensors.iter().enumerate() {
            let offset = eye - centre;
            assert!((offset.norm() - capture.diagonal()).abs() < 1e-12);
            let elevation = (offset.z / offset.norm()).asin();
            assert!((elevation - SENSOR_ELEVATION).abs() < 1e-12);
            let next = rig.sensors[(i + 1) % 4] - centre;
            let turn = offset.xy().normalize().dot(&next.xy().normalize());
            assert!(turn.abs() < 1e-12, "a quarter turn apart");
        }
    }

    #[test]
    fn captures_parse_and_serialise_by_name() {
        for c in Capture::ALL {
            assert_eq!(c.name().parse::<Capture>(), Ok(c));
            assert_eq!(serde_json::to_string(&c).unwrap(), format!("\"{c}\""));
        }
        assert!(
            "lidar"
                .parse::<Capture>()
                .unwrap_err()
                .contains("vertices, surface or cameras")
        );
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
