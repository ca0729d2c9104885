//! A synthetic dancer: a 13-part articulated mannequin moving for 200 frames (§6.1).
//!
//! Start at [`dancer`]. The figure is 1.8 units tall, z up, facing +y, its left on +x;
//! the reference (frame 0) is a standing A-pose with the arms 30° away from the body.
//! Each part is its own closed surface — a slightly tapered tube with an elliptical
//! cross-section (axis ratio 0.7, so no limb is symmetric about its own axis) and rounded
//! ends, or an ellipsoid for the pelvis and head — overlapping its neighbours at the
//! joints like a mannequin. Vertices are spread at a uniform spacing, so each part's
//! count is roughly proportional to its area.
//!
//! The motion comes from a joint hierarchy (pelvis root → torso → head, torso → upper arm
//! → forearm, pelvis → thigh → shin → foot) driven by smooth joint-angle curves
//! ([`Pose::at`]): walking in place, then forward (hips ±30°, knees up to 60°), the whole
//! body turning 180° about the vertical, both arms raised overhead (140°) and lowered,
//! elbows bent to 90°, the torso bending forward 40° and back, the head nodding and
//! turning. Every curve starts at rest at frame 0, and the speeds are budgeted so that no
//! vertex moves more than 2 % of the bounding-box diagonal between consecutive frames.

use std::f64::consts::{PI, TAU};

use nalgebra::{Unit, UnitQuaternion, Vector3};

use super::{SynthOptions, SynthSequence, assemble, closed_tube_triangles, rotation_about};
use crate::geometry::{Mesh, Real, RigidTransform, Vec3};

/// Number of frames.
const FRAMES: usize = 200;
/// Observations per frame when [`SynthOptions::points_per_frame`] is `None` (the paper's).
const DEFAULT_POINTS: usize = 1000;
/// Target total vertex count (the paper's ~3000).
const TARGET_VERTICES: usize = 3000;
/// Cross-section depth / width.
const ASPECT: Real = 0.7;
/// Angle of the arms away from the body in the reference A-pose.
const ARM_SPREAD_DEG: Real = 30.0;

/// Part indices, in [`PART_NAMES`] order; paired parts as `[left, right]`.
mod part {
    pub const PELVIS: usize = 0;
    pub const TORSO: usize = 1;
    pub const HEAD: usize = 2;
    pub const UPPER_ARM: [usize; 2] = [3, 4];
    pub const FOREARM: [usize; 2] = [5, 6];
    pub const THIGH: [usize; 2] = [7, 8];
    pub const SHIN: [usize; 2] = [9, 10];
    pub const FOOT: [usize; 2] = [11, 12];
    pub const COUNT: usize = 13;
}

/// The parts' names, indexed by part.
const PART_NAMES: [&str; part::COUNT] = [
    "pelvis",
    "torso",
    "head",
    "upper_arm_l",
    "upper_arm_r",
    "forearm_l",
    "forearm_r",
    "thigh_l",
    "thigh_r",
    "shin_l",
    "shin_r",
    "foot_l",
    "foot_r",
];

/// The shape of one part: a tube from `start` to `end` whose cross-section is an ellipse
/// of semi-axes `w` along `e1` and `ASPECT * w` along `axis × e1`, `w` tapering linearly
/// from `w_start` to `w_end`, closed by rounded ends.
///
/// The profile is the superellipse `|2s - 1|^n + ρ^n = 1` (`s` along the axis, `ρ` the
/// fraction of the full cross-section): `n = 2` is an ellipsoid, larger `n` a capsule.
#[derive(Debug, Clone, Copy)]
struct PartShape {
    start: Vec3,
    end: Vec3,
    w_start: Real,
    w_end: Real,
    /// A direction roughly perpendicular to the axis (made exactly so).
    e1: Vec3,
    exponent: Real,
}

/// Where the joints are in the reference pose.
#[derive(Debug, Clone, Copy)]
struct Skeleton {
    /// Centre of the root's yaw.
    pelvis: Vec3,
    waist: Vec3,
    neck: Vec3,
    /// Left shoulder, elbow, hip, knee, ankle (the right ones mirror x).
    shoulder: Vec3,
    elbow: Vec3,
    hip: Vec3,
    knee: Vec3,
    ankle: Vec3,
    /// Unit direction of the left arm, shoulder to hand.
    arm_dir: Vec3,
}

fn mirror(v: Vec3) -> Vec3 {
    Vec3::new(-v.x, v.y, v.z)
}

fn skeleton() -> Skeleton {
    let spread = ARM_SPREAD_DEG.to_radians();
    let arm_dir = Vec3::new(spread.sin(), 0.0, -spread.cos());
    let shoulder = Vec3::new(0.20, 0.0, 1.44);
    Skeleton {
        pelvis: Vec3::new(0.0, 0.0, 0.95),
        waist: Vec3::new(0.0, 0.0, 1.02),
        neck: Vec3::new(0.0, 0.0, 1.50),
        shoulder,
        elbow: shoulder + arm_dir * 0.28,
        hip: Vec3::new(0.09, 0.0, 0.90),
        knee: Vec3::new(0.09, 0.0, 0.50),
        ankle: Vec3::new(0.09, 0.0, 0.09),
        arm_dir,
    }
}

/// The 13 part shapes, in [`PART_NAMES`] order.
fn shapes(sk: &Skeleton) -> [PartShape; part::COUNT] {
    let x = Vec3::x();
    let y = Vec3::y();
    let d = sk.arm_dir;
    let tube = |start, end, w_start, w_end, e1, exponent| PartShape {
        start,
        end,
        w_start,
        w_end,
        e1,
        exponent,
    };
    let upper_arm = tube(
        sk.shoulder - d * 0.03,
        sk.shoulder + d * 0.30,
        0.050,
        0.038,
        y,
        6.0,
    );
    let forearm = tube(
        sk.elbow - d * 0.025,
        sk.elbow + d * 0.40,
        0.038,
        0.028,
        y,
        6.0,
    );
    let thigh = tube(
        Vec3::new(0.09, 0.0, 0.96),
        Vec3::new(0.09, 0.0, 0.48),
        0.072,
        0.055,
        x,
        5.0,
    );
    let shin = tube(
        Vec3::new(0.09, 0.0, 0.53),
        Vec3::new(0.09, 0.0, 0.06),
        0.055,
        0.038,
        x,
        5.0,
    );
    let foot = tube(
        Vec3::new(0.09, -0.05, 0.045),
        Vec3::new(0.09, 0.20, 0.035),
        0.042,
        0.046,
        x,
        3.0,
    );
    let mirrored = |s: PartShape| PartShape {
        start: mirror(s.start),
        end: mirror(s.end),
        e1: mirror(s.e1),
        ..s
    };
    [
        tube(
            Vec3::new(0.0, 0.0, 0.84),
            Vec3::new(0.0, 0.0, 1.07),
            0.16,
            0.15,
            x,
            2.5,
        ),
        tube(
            Vec3::new(0.0, 0.0, 1.00),
            Vec3::new(0.0, 0.0, 1.53),
            0.14,
            0.18,
            x,
            4.0,
        ),
        tube(
            Vec3::new(0.0, 0.0, 1.50),
            Vec3::new(0.0, 0.0, 1.80),
            0.095,
            0.09,
            y,
            2.0,
        ),
        upper_arm,
        mirrored(upper_arm),
        forearm,
        mirrored(forearm),
        thigh,
        mirrored(thigh),
        shin,
        mirrored(shin),
        foot,
        mirrored(foot),
    ]
    .map(|s| {
        // Gram–Schmidt: e1 exactly perpendicular to the axis.
        let axis = (s.end - s.start).normalize();
        PartShape {
            e1: (s.e1 - axis * s.e1.dot(&axis)).normalize(),
            ..s
        }
    })
}

/// Ellipse perimeter (Ramanujan's approximation).
fn ellipse_perimeter(a: Real, b: Real) -> Real {
    let h = ((a - b) / (a + b)).powi(2);
    PI * (a + b) * (1.0 + 3.0 * h / (10.0 + (4.0 - 3.0 * h).sqrt()))
}

impl PartShape {
    fn length(&self) -> Real {
        (self.end - self.start).norm()
    }

    /// `(s, ρ)` on the profile at parameter `t ∈ [0, π]`.
    fn profile(&self, t: Real) -> (Real, Real) {
        let p = 2.0 / self.exponent;
        let c = t.cos();
        let s = 0.5 * (1.0 - c.signum() * c.abs().powf(p));
        let rho = t.sin().max(0.0).powf(p);
        (s, rho)
    }

    fn width(&self, s: Real) -> Real {
        self.w_start + (self.w_end - self.w_start) * s
    }

    /// `(rings, around)` for a vertex spacing `h`.
    fn resolution(&self, h: Real) -> (usize, usize) {
        let w = self.w_start.max(self.w_end);
        let perimeter = ellipse_perimeter(w, ASPECT * w);
        let around = ((perimeter / h).round() as usize).max(8);
        let segments = ((self.arc_length_table().last().unwrap().1 / h).round() as usize).max(4);
        (segments - 1, around)
    }

    /// `(t, cumulative arc length)` along the profile, the radius measured by the mean
    /// semi-axis.
    fn arc_length_table(&self) -> Vec<(Real, Real)> {
        const STEPS: usize = 2000;
        let len = self.length();
        let point = |t: Real| {
            let (s, rho) = self.profile(t);
            (s * len, rho * self.width(s) * 0.5 * (1.0 + ASPECT))
        };
        let mut table = Vec::with_capacity(STEPS + 1);
        let mut acc = 0.0;
        let mut prev = point(0.0);
        table.push((0.0, 0.0));
        for i in 1..=STEPS {
            let t = PI * i as Real / STEPS as Real;
            let q = point(t);
            acc += ((q.0 - prev.0).powi(2) + (q.1 - prev.1).powi(2)).sqrt();
            table.push((t, acc));
            prev = q;
        }
        table
    }

    /// The part's vertices (start pole, `rings` rings of `around`, end pole): rings at
    /// equal arc length along the profile.
    fn vertices(&self, rings: usize, around: usize) -> Vec<Vec3> {
        let axis = (self.end - self.start).normalize();
        let e1 = self.e1;
        let e2 = axis.cross(&e1);
        let table = self.arc_length_table();
        let total = table.last().unwrap().1;
        let mut out = Vec::with_capacity(rings * around + 2);
        out.push(self.start);
        for i in 1..=rings {
            let target = total * i as Real / (rings + 1) as Real;
            let k = table
                .partition_point(|&(_, l)| l < target)
                .clamp(1, table.len() - 1);
            let (t0, l0) = table[k - 1];
            let (t1, l1) = table[k];
            let t = t0 + (t1 - t0) * (target - l0) / (l1 - l0).max(Real::MIN_POSITIVE);
            let (s, rho) = self.profile(t);
            let centre = self.start + (self.end - self.start) * s;
            let w = rho * self.width(s);
            for j in 0..around {
                let a = TAU * j as Real / around as Real;
                out.push(centre + e1 * (w * a.cos()) + e2 * (ASPECT * w * a.sin()));
            }
        }
        out.push(self.end);
        out
    }
}

/// The reference mesh and its labels, at about [`TARGET_VERTICES`] vertices.
fn reference_mesh(shapes: &[PartShape]) -> (Mesh, Vec<usize>) {
    let count = |h: Real| -> usize {
        shapes
            .iter()
            .map(|s| {
                let (r, a) = s.resolution(h);
                r * a + 2
            })
            .sum()
    };
    // NOTE: the count goes as 1/h²; a few secant steps land within rounding of the target.
    let mut h: Real = 0.03;
    for _ in 0..6 {
        h *= (count(h) as Real / TARGET_VERTICES as Real).sqrt();
    }
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    let mut labels = Vec::new();
    for (k, s) in shapes.iter().enumerate() {
        let (rings, around) = s.resolution(h);
        let base = vertices.len() as u32;
        let v = s.vertices(rings, around);
        labels.extend(std::iter::repeat_n(k, v.len()));
        vertices.extend(v);
        triangles.extend(closed_tube_triangles(base, rings, around));
    }
    (
        Mesh {
            vertices,
            triangles,
        },
        labels,
    )
}

/// Smoothstep of `(x - a) / (b - a)`: 0 before `a`, 1 after `b`, zero slope at both ends.
fn ramp(x: Real, a: Real, b: Real) -> Real {
    let u = ((x - a) / (b - a)).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// 0 before `a`, 1 after `b`, moving at constant speed in between except for smooth
/// (raised-cosine) accelerations over `r` frames at each end: the peak speed is only
/// `(b - a) / (b - a - r)` times the mean, against 1.5 for [`ramp`].
fn cruise(x: Real, a: Real, b: Real, r: Real) -> Real {
    let span = b - a;
    let area = span - r;
    // Integral of the ramp-up velocity (1 - cos(πu/r)) / 2 from 0 to u.
    let up = |u: Real| 0.5 * u - r / (2.0 * PI) * (PI * u / r).sin();
    let u = (x - a).clamp(0.0, span);
    let dist = if u <= r {
        up(u)
    } else if u <= span - r {
        0.5 * r + (u - r)
    } else {
        area - up(span - u)
    };
    dist / area
}

/// The joint angles at one instant, in degrees (lengths in units).
#[derive(Debug, Clone, Copy, Default)]
struct Pose {
    /// Root turn about the vertical through the pelvis.
    yaw: Real,
    /// Hip flexion (leg forward), left and right.
    hip: [Real; 2],
    /// Knee flexion (shin backward).
    knee: [Real; 2],
    /// Ankle flexion (toes up).
    ankle: [Real; 2],
    /// Arm raise in the frontal plane, from the A-pose towards overhead.
    raise: [Real; 2],
    /// Arm swing forward.
    swing: [Real; 2],
    /// Elbow flexion (forearm forward).
    elbow: [Real; 2],
    /// Torso bending forward at the waist, and twisting about the vertical.
    bend: Real,
    twist: Real,
    /// Head nodding forward and turning left.
    nod: Real,
    turn: Real,
    /// Forward speed of the root along its heading, in units per frame.
    speed: Real,
}

impl Pose {
    /// The joint-angle curves at (fractional) frame `f`.
    fn at(f: Real) -> Self {
        // Walking: 125-frame cycles, in place and then forward; both ends at rest.
        let walk = ramp(f, 0.0, 50.0) * (1.0 - ramp(f, 150.0, 199.0));
        let psi = TAU * f / 125.0;
        let hip = 30.0 * walk * psi.sin();
        // NOTE: each knee peaks as its hip swings forward through vertical, when the hip
        // moves fastest and the knee not at all: their speeds do not add up at the foot.
        let knee_l = 60.0 * walk * 0.5 * (1.0 + psi.cos());
        let knee_r = 60.0 * walk * 0.5 * (1.0 - psi.cos());
        let ankle = 12.0 * walk * psi.cos();
        // NOTE: speeds are budgeted per vertex. Motions that overlap in time are chosen to
        // move the hands in perpendicular directions, so their speeds add in quadrature:
        // the arm raise moves a straight arm within the torso's frontal plane, the torso
        // bend moves it normal to that plane.
        // Torso: forward and back while the arms rise; a slow twist throughout.
        let bend = 40.0 * (ramp(f, 0.0, 30.0) - ramp(f, 30.0, 75.0));
        let twist = 10.0 * ramp(f, 0.0, 40.0) * (TAU * f / 200.0).sin();
        // Arms: up overhead, elbows bent and unbent while up, then down, with a small
        // swing against the legs while they are down.
        let raise = 140.0 * (cruise(f, 0.0, 80.0, 20.0) - cruise(f, 128.0, 199.0, 20.0));
        let down = 1.0 - raise / 140.0;
        let swing = 10.0 * walk * down * psi.sin();
        let elbow_l = 90.0 * (ramp(f, 70.0, 105.0) - ramp(f, 105.0, 140.0));
        let elbow_r = 90.0 * (ramp(f, 74.0, 109.0) - ramp(f, 109.0, 144.0));
        // Head: nod down and up, then turn left and right.
        let nod = 25.0 * (ramp(f, 80.0, 100.0) - ramp(f, 100.0, 120.0));
        let turn =
            40.0 * (ramp(f, 140.0, 160.0) - 2.0 * ramp(f, 160.0, 180.0) + ramp(f, 180.0, 199.0));
        // The whole body turns 180° while it walks: faster while the hands are overhead
        // (close to the vertical axis), slowly while they sweep out sideways.
        let yaw = 135.0 * cruise(f, 55.0, 140.0, 20.0) + 45.0 * cruise(f, 125.0, 199.0, 20.0);
        let speed = 0.004 * ramp(f, 90.0, 115.0) * (1.0 - ramp(f, 150.0, 190.0));
        Self {
            yaw,
            hip: [hip, -hip],
            knee: [knee_l, knee_r],
            ankle: [ankle, -ankle],
            raise: [raise, raise],
            swing: [-swing, swing],
            elbow: [elbow_l, elbow_r],
            bend,
            twist,
            nod,
            turn,
            speed,
        }
    }
}

/// Rotation by `deg` degrees about `axis`.
fn rot(axis: &Vec3, deg: Real) -> UnitQuaternion<Real> {
    UnitQuaternion::from_axis_angle(&Unit::new_normalize(*axis), deg.to_radians())
}

/// The 13 part transforms (reference → pose) for joint angles `pose` and a root position
/// offset `root` (horizontal displacement of the pelvis from the reference).
fn forward_kinematics(sk: &Skeleton, pose: &Pose, root: &Vec3) -> Vec<RigidTransform> {
    let x = Vector3::x();
    let y = Vector3::y();
    let z = Vector3::z();
    let translate = RigidTransform {
        rotation: UnitQuaternion::identity(),
        translation: *root,
    };
    let pelvis = translate.compose(&rotation_about(rot(&z, pose.yaw), &sk.pelvis));
    // Figure faces +y: bending forward turns +z towards +y, i.e. negatively about x.
    let torso = pelvis.compose(&rotation_about(
        rot(&z, pose.twist) * rot(&x, -pose.bend),
        &sk.waist,
    ));
    let head = torso.compose(&rotation_about(
        rot(&z, pose.turn) * rot(&x, -pose.nod),
        &sk.neck,
    ));
    let mut t = vec![RigidTransform::identity(); part::COUNT];
    t[part::PELVIS] = pelvis;
    t[part::TORSO] = torso;
    t[part::HEAD] = head;
    for side in 0..2 {
        let m = |v: Vec3| if side == 0 { v } else { mirror(v) };
        // Raising the left arm outwards turns it negatively about y; the right, positively.
        let sign = if side == 0 { 1.0 } else { -1.0 };
        let arm_dir = m(sk.arm_dir);
        let upper = torso.compose(&rotation_about(
            rot(&y, -sign * pose.raise[side]) * rot(&x, pose.swing[side]),
            &m(sk.shoulder),
        ));
        // Elbow flexion turns the forearm from the arm's direction towards +y.
        let fore = upper.compose(&rotation_about(
            rot(&arm_dir.cross(&y), pose.elbow[side]),
            &m(sk.elbow),
        ));
        let thigh = pelvis.compose(&rotation_about(rot(&x, pose.hip[side]), &m(sk.hip)));
        let shin = thigh.compose(&rotation_about(rot(&x, -pose.knee[side]), &m(sk.knee)));
        let foot = shin.compose(&rotation_about(rot(&x, -pose.ankle[side]), &m(sk.ankle)));
        t[part::UPPER_ARM[side]] = upper;
        t[part::FOREARM[side]] = fore;
        t[part::THIGH[side]] = thigh;
        t[part::SHIN[side]] = shin;
        t[part::FOOT[side]] = foot;
    }
    t
}

/// Per-frame part transforms: the root position integrates the forward speed along the
/// current heading.
fn motion(sk: &Skeleton) -> Vec<Vec<RigidTransform>> {
    // NOTE: Simpson's rule on 16 sub-steps per frame integrates the heading exactly enough
    // (the curves are smooth) and keeps frame 0 at exactly zero.
    const SUB: usize = 16;
    let velocity = |f: Real| {
        let p = Pose::at(f);
        let yaw = p.yaw.to_radians();
        Vec3::new(-yaw.sin(), yaw.cos(), 0.0) * p.speed
    };
    let mut root = Vec3::zeros();
    let mut out = Vec::with_capacity(FRAMES);
    for frame in 0..FRAMES {
        if frame > 0 {
            let f0 = (frame - 1) as Real;
            let h = 1.0 / SUB as Real;
            let mut acc = velocity(f0) + velocity(f0 + 1.0);
            for i in 1..SUB {
                let w = if i % 2 == 1 { 4.0 } else { 2.0 };
                acc += velocity(f0 + i as Real * h) * w;
            }
            root += acc * (h / 3.0);
        }
        out.push(forward_kinematics(sk, &Pose::at(frame as Real), &root));
    }
    out
}

/// The dancer, observed as `opts` says.
///
/// 3001 vertices and 5950 triangles in 13 closed parts — `pelvis`, `torso`, `head`,
/// `upper_arm_l`/`_r`, `forearm_l`/`_r` (hand included), `thigh_l`/`_r`, `shin_l`/`_r`,
/// `foot_l`/`_r`, in that label order — and 200 frames; the bounding-box diagonal is
/// 2.12 and no vertex moves more than 1.8 % of it between consecutive frames. With
/// `opts.points_per_frame == None`, 1000 points per frame are observed (the paper's
/// setting; [`SynthOptions::keep`] is then ignored).
pub fn dancer(opts: &SynthOptions) -> SynthSequence {
    let sk = skeleton();
    let shapes = shapes(&sk);
    let (mesh, labels) = reference_mesh(&shapes);
    let transforms = motion(&sk);
    let opts = SynthOptions {
        points_per_frame: Some(opts.points_per_frame.unwrap_or(DEFAULT_POINTS)),
        ..opts.clone()
    };
    assemble(
        "dancer",
        mesh,
        PART_NAMES.iter().map(|s| s.to_string()).collect(),
        labels,
        transforms,
        Vec3::z(),
        &opts,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::SurfaceDistance;
    use crate::synth::test_support::closed_oriented_volume;

    fn exact() -> SynthSequence {
        dancer(&SynthOptions::default())
    }

    /// Largest displacement of any vertex between consecutive frames, as a fraction of
    /// the diagonal, with its frame (the later one) and vertex.
    fn max_step(s: &SynthSequence) -> (Real, usize, usize) {
        let diag = s.mesh.bbox().diagonal();
        let p = &s.truth.positions;
        let mut worst = (0.0, 0, 0);
        for f in 1..p.len() {
            for v in 0..p[f].len() {
                let d = (p[f][v] - p[f - 1][v]).norm() / diag;
                if d > worst.0 {
                    worst = (d, f, v);
                }
            }
        }
        worst
    }

    #[test]
    fn shape_and_sizes() {
        let s = exact();
        let n = s.mesh.vertices.len();
        assert!((2800..=3200).contains(&n), "{n} vertices");
        assert_eq!(s.truth.part_count, 13);
        assert_eq!(s.truth.part_names.len(), 13);
        assert_eq!(s.frames.len(), 200);
        assert_eq!(s.truth.positions.len(), 200);
        assert_eq!(s.truth.transforms.len(), 200);
        for (i, f) in s.frames.iter().enumerate() {
            assert_eq!(f.points.len(), 1000, "frame {i}");
            assert_eq!(f.time, i as Real / 30.0);
        }
        let bbox = s.mesh.bbox();
        assert!((bbox.max.z - 1.8).abs() < 1e-9 && bbox.min.z > 0.0 && bbox.min.z < 0.02);
        let diag = bbox.diagonal();
        assert!(diag > 2.0 && diag < 2.3, "{diag}");
    }

    #[test]
    fn other_point_counts_are_honoured() {
        let s = dancer(&SynthOptions {
            points_per_frame: Some(400),
            outliers: 0.2,
            ..SynthOptions::default()
        });
        for (f, flags) in s.truth.outliers.iter().enumerate() {
            assert_eq!(flags.iter().filter(|&&o| !o).count(), 400, "frame {f}");
            assert_eq!(flags.iter().filter(|&&o| o).count(), 100, "frame {f}");
        }
    }

    #[test]
    fn parts_are_closed_outward_surfaces_with_area_proportional_counts() {
        let s = exact();
        let labels = &s.truth.labels;
        let mut per_part: Vec<Vec<[u32; 3]>> = vec![Vec::new(); part::COUNT];
        for t in &s.mesh.triangles {
            let k = labels[t[0] as usize];
            assert!(
                t.iter().all(|&v| labels[v as usize] == k),
                "triangle across parts"
            );
            per_part[k].push(*t);
        }
        let mut density = Vec::new();
        for (k, tris) in per_part.iter().enumerate() {
            let count = labels.iter().filter(|&&l| l == k).count();
            assert!(count >= 80, "{} has {count} vertices", PART_NAMES[k]);
            assert!(closed_oriented_volume(&s.mesh.vertices, tris) > 0.0);
            let area: Real = tris
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| s.mesh.vertices[i as usize]);
                    0.5 * (b - a).cross(&(c - a)).norm()
                })
                .sum();
            density.push(count as Real / area);
        }
        let mean = density.iter().sum::<Real>() / density.len() as Real;
        for (k, d) in density.iter().enumerate() {
            assert!(
                (0.6..1.6).contains(&(d / mean)),
                "{}: {d} vertices per unit area, mean {mean}",
                PART_NAMES[k]
            );
        }
    }

    #[test]
    fn limbs_have_elliptical_cross_sections() {
        let s = exact();
        for (k, shape) in shapes(&skeleton()).iter().enumerate() {
            let axis = (shape.end - shape.start).normalize();
            let e1 = shape.e1;
            let e2 = axis.cross(&e1);
            let pts: Vec<&Vec3> = s
                .mesh
                .vertices
                .iter()
                .zip(&s.truth.labels)
                .filter(|&(_, &l)| l == k)
                .map(|(v, _)| v)
                .collect();
            let c = pts.iter().copied().sum::<Vec3>() / pts.len() as Real;
            let spread = |e: &Vec3| pts.iter().map(|p| (*p - c).dot(e).powi(2)).sum::<Real>();
            let ratio = (spread(&e2) / spread(&e1)).sqrt();
            assert!((ratio - ASPECT).abs() < 0.05, "{}: {ratio}", PART_NAMES[k]);
        }
    }

    #[test]
    fn arms_hang_clear_of_the_body_in_the_reference() {
        let s = exact();
        let v = &s.mesh.vertices;
        let trunk: Vec<[u32; 3]> = s
            .mesh
            .triangles
            .iter()
            .filter(|t| {
                let l = s.truth.labels[t[0] as usize];
                l == part::TORSO || l == part::PELVIS
            })
            .copied()
            .collect();
        let surface = SurfaceDistance::new(v, &trunk);
        for (p, &l) in v.iter().zip(&s.truth.labels) {
            if l == part::FOREARM[0] || l == part::FOREARM[1] {
                assert!(
                    surface.distance(p) > 0.1,
                    "forearm touches the trunk at {p}"
                );
            }
            if (l == part::UPPER_ARM[0] || l == part::UPPER_ARM[1]) && p.z < 1.3 {
                assert!(
                    surface.distance(p) > 0.03,
                    "upper arm touches the trunk at {p}"
                );
            }
        }
    }

    #[test]
    fn frame_zero_is_the_reference_and_positions_follow_true_transforms() {
        let s = exact();
        assert_eq!(s.truth.positions[0], s.mesh.vertices);
        for t in &s.truth.transforms[0] {
            assert!(t.rotation.angle() < 1e-15 && t.translation.norm() < 1e-15);
        }
        for f in [1, 37, 100, 150, 199] {
            for (v, x) in s.mesh.vertices.iter().enumerate() {
                let want = s.truth.transforms[f][s.truth.labels[v]].apply(x);
                assert!((s.truth.positions[f][v] - want).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn no_vertex_moves_more_than_two_percent_of_the_diagonal_per_frame() {
        let s = exact();
        let (worst, f, v) = max_step(&s);
        assert!(
            worst <= 0.02,
            "vertex {v} ({}) moves {:.3} % of the diagonal into frame {f}",
            PART_NAMES[s.truth.labels[v]],
            worst * 100.0
        );
        // The motion starts gently.
        let diag = s.mesh.bbox().diagonal();
        let first = (0..s.mesh.vertices.len())
            .map(|v| (s.truth.positions[1][v] - s.truth.positions[0][v]).norm())
            .fold(0.0, Real::max);
        assert!(first < 0.002 * diag, "{first}");
    }

    #[test]
    fn motion_is_large() {
        let s = exact();
        let diag = s.mesh.bbox().diagonal();
        let farthest = s
            .truth
            .positions
            .iter()
            .flat_map(|frame| {
                frame
                    .iter()
                    .zip(&s.mesh.vertices)
                    .map(|(p, x)| (p - x).norm())
            })
            .fold(0.0, Real::max);
        assert!(farthest > 0.5 * diag, "{farthest} vs diagonal {diag}");
        // The root turns about the vertical by at least 150° (180° by design).
        let root = &s.truth.transforms[199][part::PELVIS];
        let heading = root.rotation * Vec3::y();
        assert!(heading.z.abs() < 1e-12, "root yaw only");
        let turned = heading.y.clamp(-1.0, 1.0).acos().to_degrees();
        assert!(turned >= 150.0, "{turned}");
        assert!((turned - 180.0).abs() < 1e-6);
        // It walks away from where it started.
        let moved = (root.apply(&skeleton().pelvis) - skeleton().pelvis).norm();
        assert!(moved > 0.1, "{moved}");
        // Every part turns by a large angle at some frame (the root's yaw included).
        for k in 0..part::COUNT {
            let most = s
                .truth
                .transforms
                .iter()
                .map(|t| t[k].rotation.angle().to_degrees())
                .fold(0.0, Real::max);
            assert!(most > 90.0, "{} turns at most {most}°", PART_NAMES[k]);
        }
    }

    /// `p` in `parent`'s reference-aligned frame: where it sits relative to the parent.
    fn relative(parent: &RigidTransform, child: &RigidTransform, p: &Vec3) -> Vec3 {
        parent.inverse().compose(child).apply(p)
    }

    #[test]
    fn joints_bend_the_anatomical_way() {
        let s = exact();
        let sk = skeleton();
        let t = &s.truth.transforms;
        let hand = sk.shoulder + sk.arm_dir * 0.68;
        // Arms overhead (frame 76): the left hand is far above the head, out to the left.
        let up = t[76][part::FOREARM[0]].apply(&hand);
        let head_top = t[76][part::HEAD].apply(&Vec3::new(0.0, 0.0, 1.8));
        assert!(up.z > head_top.z + 0.3, "{up} vs head top {head_top}");
        let torso = t[76][part::TORSO];
        assert!(torso.inverse().apply(&up).x > 0.2);
        let up_r = torso
            .inverse()
            .apply(&t[76][part::FOREARM[1]].apply(&mirror(hand)));
        assert!(up_r.x < -0.2);
        // Elbows bent (frame 107): the hand goes forward of the upper arm.
        let bent = relative(
            &t[107][part::UPPER_ARM[0]],
            &t[107][part::FOREARM[0]],
            &hand,
        );
        assert!(bent.y > 0.35, "{bent}");
        // Torso bent forward (frame 30, before any turn): the head goes forward.
        let head = t[30][part::HEAD].apply(&Vec3::new(0.0, 0.0, 1.8));
        assert!(head.y > 0.4, "{head}");
        // Left hip flexed (ψ = π/2 in the second cycle): the knee goes forward of the
        // hip; with the left knee bent, the ankle goes behind the thigh's line.
        let f = 156;
        let knee = relative(&t[f][part::PELVIS], &t[f][part::THIGH[0]], &sk.knee);
        assert!(knee.y > 0.15, "{knee}");
        let f = 125;
        let ankle = relative(&t[f][part::THIGH[0]], &t[f][part::SHIN[0]], &sk.ankle);
        assert!(ankle.y < -0.2, "{ankle}");
    }

    #[test]
    fn same_seed_same_sequence() {
        let o = SynthOptions {
            noise: 0.002,
            seed: 5,
            ..SynthOptions::default()
        };
        let a = dancer(&o);
        assert_eq!(a, dancer(&o));
        assert_ne!(a.frames, dancer(&SynthOptions { seed: 6, ..o }).frames);
    }

    #[test]
    fn cruise_and_ramp_are_smooth_unit_steps() {
        for (a, b) in [(0.0, 10.0), (5.0, 25.0)] {
            assert_eq!(ramp(a - 1.0, a, b), 0.0);
            assert_eq!(ramp(b + 1.0, a, b), 1.0);
            assert_eq!(cruise(a - 1.0, a, b, 3.0), 0.0);
            assert!((cruise(b + 1.0, a, b, 3.0) - 1.0).abs() < 1e-15);
            let mut prev = 0.0;
            for i in 0..=1000 {
                let x = a + (b - a) * i as Real / 1000.0;
                let c = cruise(x, a, b, 3.0);
                assert!(c >= prev - 1e-15, "monotone");
                // Peak speed (b - a) / (b - a - r) times the mean.
                assert!((c - prev) * 1000.0 <= (b - a) / (b - a - 3.0) + 1e-9);
                prev = c;
            }
        }
    }

    #[test]
    #[ignore = "prints the dataset's statistics"]
    fn print_statistics() {
        let s = exact();
        let bbox = s.mesh.bbox();
        println!(
            "vertices {}, triangles {}, diagonal {}, bbox {:?}",
            s.mesh.vertices.len(),
            s.mesh.triangles.len(),
            bbox.diagonal(),
            bbox
        );
        for (k, name) in PART_NAMES.iter().enumerate() {
            let n = s.truth.labels.iter().filter(|&&l| l == k).count();
            println!("  {name}: {n}");
        }
        let (worst, f, v) = max_step(&s);
        println!(
            "max per-frame displacement {:.4} % of the diagonal (frame {f}, {})",
            worst * 100.0,
            PART_NAMES[s.truth.labels[v]]
        );
    }
}
