//! The paper's folding cylinder (§6.1): three rigid segments, two hinges, 22 frames.
//!
//! Start at [`cylinder`]. The reference (frame 0) is a straight, vertical tube of unit
//! height along +z (radius 0.15, 32 vertices around × 41 rings, plus the two cap
//! centres: 1314 vertices). Both joints are hinges about the x axis through the tube's
//! axis, at heights 1/3 and 2/3. Over frames 1–10 joint 1 folds from 0° to 40° (the upper
//! two segments move together); over frames 11–21 joint 1 goes on to 80° while joint 2
//! folds from 0° to 80° relative to segment 1. Segment 0 never moves.

use nalgebra::{UnitQuaternion, Vector3};

use super::{SynthOptions, SynthSequence, assemble, closed_tube_triangles, rotation_about};
use crate::geometry::{Mesh, Real, RigidTransform, Vec3};

/// Tube height.
const HEIGHT: Real = 1.0;
/// Tube radius (0.15 of the height).
const RADIUS: Real = 0.10 * HEIGHT;
/// Vertices around each ring.
const AROUND: usize = 32;
/// Rings from bottom to top.
const RINGS: usize = 41;
/// Frames 0..=21.
const FRAMES: usize = 22;

/// Fold angles `(joint 1, joint 2)` in degrees at `frame`.
fn fold_angles(frame: usize) -> (Real, Real) {
    let f = frame as Real;
    if frame <= 10 {
        (4.0 * f, 0.0)
    } else {
        let u = (f - 10.0) / 11.0;
        (40.0 + 40.0 * u, 80.0 * u)
    }
}

/// Segment of the ring at height `z`: 0 below 1/3 of the height, 1 below 2/3, else 2.
fn segment_of(z: Real) -> usize {
    if z < HEIGHT / 3.0 {
        0
    } else if z < 2.0 * HEIGHT / 3.0 {
        1
    } else {
        2
    }
}

/// The folding cylinder, observed as `opts` says.
///
/// 1314 vertices (bottom cap centre, 41 rings of 32, top cap centre), 2624 triangles
/// wound counter-clockwise seen from outside, three parts `bottom` (0), `middle` (1) and
/// `top` (2) of 449, 416 and 449 vertices, 22 frames. Every vertex is moved by its own
/// segment's transform, so the triangles across the two joints stretch.
pub fn cylinder(opts: &SynthOptions) -> SynthSequence {
    let mut vertices = Vec::with_capacity(RINGS * AROUND + 2);
    let mut labels = Vec::with_capacity(RINGS * AROUND + 2);
    vertices.push(Vec3::zeros());
    labels.push(0);
    for i in 0..RINGS {
        let z = HEIGHT * i as Real / (RINGS - 1) as Real;
        for j in 0..AROUND {
            let a = std::f64::consts::TAU * j as Real / AROUND as Real;
            vertices.push(Vec3::new(RADIUS * a.cos(), RADIUS * a.sin(), z));
            labels.push(segment_of(z));
        }
    }
    vertices.push(Vec3::new(0.0, 0.0, HEIGHT));
    labels.push(2);
    let triangles = closed_tube_triangles(0, RINGS, AROUND);

    let joint1 = Vec3::new(0.0, 0.0, HEIGHT / 3.0);
    let joint2 = Vec3::new(0.0, 0.0, 2.0 * HEIGHT / 3.0);
    let transforms = (0..FRAMES)
        .map(|f| {
            let (a1, a2) = fold_angles(f);
            let hinge = |deg: Real, c: &Vec3| {
                rotation_about(
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), deg.to_radians()),
                    c,
                )
            };
            let t1 = hinge(a1, &joint1);
            let t2 = t1.compose(&hinge(a2, &joint2));
            vec![RigidTransform::identity(), t1, t2]
        })
        .collect();

    assemble(
        "cylinder",
        Mesh {
            vertices,
            triangles,
        },
        vec!["bottom".into(), "middle".into(), "top".into()],
        labels,
        transforms,
        Vec3::z(),
        opts,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::test_support::closed_oriented_volume;

    fn exact() -> SynthSequence {
        cylinder(&SynthOptions::default())
    }

    #[test]
    fn shape_and_sizes() {
        let s = exact();
        let n = s.mesh.vertices.len();
        assert!((1200..=1400).contains(&n), "{n} vertices");
        assert_eq!(s.frames.len(), 22);
        assert_eq!(s.truth.positions.len(), 22);
        assert_eq!(s.truth.transforms.len(), 22);
        assert_eq!(s.truth.part_count, 3);
        assert_eq!(s.truth.part_names.len(), 3);
        assert_eq!(s.truth.labels.len(), n);
        for (i, f) in s.frames.iter().enumerate() {
            assert_eq!(f.time, i as Real / 30.0);
        }
        let bbox = s.mesh.bbox();
        assert!((bbox.extent().z - HEIGHT).abs() < 1e-12);
        assert!((bbox.extent().x - 2.0 * RADIUS).abs() < 1e-12);
    }

    #[test]
    fn mesh_is_closed_and_wound_outward() {
        let s = exact();
        let vol = closed_oriented_volume(&s.mesh.vertices, &s.mesh.triangles);
        let cylinder_volume = std::f64::consts::PI * RADIUS * RADIUS * HEIGHT;
        // A 32-gon prism holds 99.4 % of the circle's area.
        assert!(
            (vol / cylinder_volume - 0.9936).abs() < 1e-3,
            "{vol} vs {cylinder_volume}"
        );
    }

    #[test]
    fn labels_are_three_stacked_equal_segments() {
        let s = exact();
        let mut counts = [0usize; 3];
        let mut z_range = [(Real::INFINITY, Real::NEG_INFINITY); 3];
        for (v, &k) in s.mesh.vertices.iter().zip(&s.truth.labels) {
            counts[k] += 1;
            z_range[k].0 = z_range[k].0.min(v.z);
            z_range[k].1 = z_range[k].1.max(v.z);
        }
        let n = s.mesh.vertices.len() as Real;
        for c in counts {
            assert!((c as Real / n - 1.0 / 3.0).abs() < 0.03, "{counts:?}");
        }
        assert!(z_range[0].1 < z_range[1].0 && z_range[1].1 < z_range[2].0);
        assert!((z_range[0].0 - 0.0).abs() < 1e-12 && (z_range[2].1 - HEIGHT).abs() < 1e-12);
    }

    #[test]
    fn frame_zero_is_the_reference_and_positions_follow_true_transforms() {
        let s = exact();
        assert_eq!(s.truth.positions[0], s.mesh.vertices);
        for t in &s.truth.transforms[0] {
            assert!(t.rotation.angle() < 1e-15 && t.translation.norm() < 1e-15);
        }
        for f in 0..22 {
            for (v, x) in s.mesh.vertices.iter().enumerate() {
                let k = s.truth.labels[v];
                let want = s.truth.transforms[f][k].apply(x);
                assert!((s.truth.positions[f][v] - want).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn bottom_segment_never_moves() {
        let s = exact();
        for f in 0..22 {
            for (v, x) in s.mesh.vertices.iter().enumerate() {
                if s.truth.labels[v] == 0 {
                    assert_eq!(s.truth.positions[f][v], *x);
                }
            }
        }
    }

    #[test]
    fn joints_fold_on_schedule_to_80_plus_80_degrees() {
        let s = exact();
        let x = Vector3::x_axis();
        let angle = |t: &RigidTransform| -> Real {
            let (axis, a) = t.rotation.axis_angle().unwrap_or((x, 0.0));
            assert!(axis.dot(&x).abs() > 1.0 - 1e-12, "hinge about x");
            a.to_degrees() * axis.dot(&x).signum()
        };
        for f in 0..22 {
            let t = &s.truth.transforms[f];
            let j1 = angle(&t[1]);
            let j2 = angle(&t[1].inverse().compose(&t[2]));
            let (w1, w2) = fold_angles(f);
            assert!(
                (j1 - w1).abs() < 1e-9 && (j2 - w2).abs() < 1e-9,
                "frame {f}"
            );
            if f <= 10 {
                assert!((j2).abs() < 1e-9, "segments 1 and 2 move together");
            }
        }
        let last = &s.truth.transforms[21];
        assert!((angle(&last[1]) - 80.0).abs() < 1e-9);
        assert!((angle(&last[1].inverse().compose(&last[2])) - 80.0).abs() < 1e-9);
        // Each hinge turns about its joint centre: the joint stays put.
        let j1 = Vec3::new(0.0, 0.0, HEIGHT / 3.0);
        assert!((last[1].apply(&j1) - j1).norm() < 1e-12);
        let j2 = Vec3::new(0.0, 0.0, 2.0 * HEIGHT / 3.0);
        assert!((last[2].apply(&j2) - last[1].apply(&j2)).norm() < 1e-12);
    }
}
