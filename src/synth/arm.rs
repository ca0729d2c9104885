//! A crane-like robot arm of boxes with L-shaped junctions, as **one connected surface**
//! (issue 6).
//!
//! Start at [`arm`]. A square `base`; a vertical `column` on it (a flat box, 0.16 × 0.10:
//! a square column looks the same turned by a quarter, and with `"clusters": "auto"` it
//! broke into pieces that each turned their own way, seed 3); a `boom` across the
//! column's top that is itself an L (a horizontal beam and a drop at its tip); a `forearm`
//! pointing back from the drop's foot, under the beam, towards the column; a `hand` (a
//! vertical plate) at the forearm's inner end, beside the column. The boxes are united
//! and remeshed by surface nets over the union of their signed distance fields, so the
//! reference is a single closed, connected surface: nothing in the topology says where one
//! part ends. Every vertex belongs to the part of the box nearest to it (smallest signed
//! distance). The boom's Gaussian spans the concavity that the forearm and hand sit in:
//! one spatial Gaussian per part, even fitted to the true parts, segments the reference
//! at ARI 0.89, and the mixture's optimum from there at 0.58.
//!
//! The joints turn about different axes, each starting at its own time: the column yaws
//! about the vertical (from frame 6), the boom pitches its tip up about y at the column's
//! top (from frame 25), the elbow at the drop's foot lowers the forearm about y (from
//! frame 38) and the wrist rolls the hand about the forearm's axis (from frame 50); from
//! frame 88 the joints turn back, the wrist past its rest. No vertex moves more than 2 %
//! of the diagonal between frames, and the parts that do not touch come no closer than
//! 0.08, as at rest (measured over every third frame; the diagonal is 1.36).

use nalgebra::{UnitQuaternion, Vector3};

use super::remesh::surface_nets;
use super::{SynthOptions, SynthSequence, assemble, rotation_about};
use crate::geometry::{Real, RigidTransform, Vec3};

/// Number of frames.
const FRAMES: usize = 185;
/// Observations per frame when [`SynthOptions::points_per_frame`] is `None`.
const DEFAULT_POINTS: usize = 1000;
/// Grid spacing of the surface nets (about 3000 vertices).
const SPACING: Real = 0.025;

/// The parts' names, indexed by part.
const PART_NAMES: [&str; 5] = ["base", "column", "boom", "forearm", "hand"];

/// An axis-aligned box.
#[derive(Debug, Clone, Copy)]
struct Cuboid {
    min: Vec3,
    max: Vec3,
}

impl Cuboid {
    const fn new(min: [Real; 3], max: [Real; 3]) -> Self {
        Self {
            min: Vec3::new(min[0], min[1], min[2]),
            max: Vec3::new(max[0], max[1], max[2]),
        }
    }

    /// Signed distance of `p` to the box (negative inside).
    fn distance(&self, p: &Vec3) -> Real {
        let centre = 0.5 * (self.min + self.max);
        let half = 0.5 * (self.max - self.min);
        let q = (p - centre).abs() - half;
        q.sup(&Vec3::zeros()).norm() + q.max().min(0.0)
    }
}

/// The boxes and the part each belongs to. Neighbours overlap, so that their union is
/// one solid.
const BOXES: [(usize, Cuboid); 6] = [
    (0, Cuboid::new([-0.15, -0.15, 0.0], [0.15, 0.15, 0.1])),
    (1, Cuboid::new([-0.08, -0.05, 0.08], [0.08, 0.05, 0.86])),
    // The boom is an L: a beam across the column's top and a drop at its tip.
    (2, Cuboid::new([-0.15, -0.06, 0.8], [0.8, 0.06, 0.92])),
    (2, Cuboid::new([0.68, -0.06, 0.25], [0.8, 0.06, 0.86])),
    // The forearm points back from the drop's foot, under the beam, towards the column.
    (3, Cuboid::new([0.24, -0.05, 0.25], [0.74, 0.05, 0.35])),
    // The hand: a vertical plate at the forearm's inner end, beside the column.
    (4, Cuboid::new([0.16, -0.1, 0.25], [0.26, 0.1, 0.72])),
];

/// Column yaw pivot (a vertical axis through the origin), boom pitch pivot (at the
/// column's top), elbow pivot (the drop's foot), wrist pivot (on the forearm's axis).
const COLUMN_PIVOT: Vec3 = Vec3::new(0.0, 0.0, 0.0);
const BOOM_PIVOT: Vec3 = Vec3::new(0.0, 0.0, 0.86);
const ELBOW_PIVOT: Vec3 = Vec3::new(0.74, 0.0, 0.3);
const WRIST_PIVOT: Vec3 = Vec3::new(0.21, 0.0, 0.3);

/// 0 before `start`, 1 after `start + length`, smooth in between.
fn ramp(frame: Real, start: Real, length: Real) -> Real {
    let u = ((frame - start) / length).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// Joint angles in degrees at `frame`: column yaw, boom pitch, elbow, wrist.
fn joint_angles(frame: usize) -> [Real; 4] {
    let f = frame as Real;
    let yaw = 50.0 * ramp(f, 6.0, 75.0) - 30.0 * ramp(f, 106.0, 75.0);
    // Negative pitch lifts the boom's tip; a negative elbow lowers the hand.
    let pitch = -30.0 * ramp(f, 25.0, 63.0) + 15.0 * ramp(f, 112.0, 63.0);
    let elbow = -25.0 * ramp(f, 38.0, 56.0) + 15.0 * ramp(f, 88.0, 75.0);
    let wrist = 40.0 * ramp(f, 50.0, 60.0) - 70.0 * ramp(f, 115.0, 60.0);
    [yaw, pitch, elbow, wrist]
}

/// Every part's transform at `frame`, reference → frame.
fn transforms_at(frame: usize) -> Vec<RigidTransform> {
    let [yaw, pitch, elbow, wrist] = joint_angles(frame);
    let turn = |axis: Vector3<Real>, deg: Real, centre: &Vec3| {
        rotation_about(
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()),
            centre,
        )
    };
    let column = turn(Vector3::z(), yaw, &COLUMN_PIVOT);
    let boom = column.compose(&turn(Vector3::y(), pitch, &BOOM_PIVOT));
    let forearm = boom.compose(&turn(Vector3::y(), elbow, &ELBOW_PIVOT));
    // The wrist rolls the hand about the forearm's axis.
    let hand = forearm.compose(&turn(Vector3::x(), wrist, &WRIST_PIVOT));
    vec![RigidTransform::identity(), column, boom, forearm, hand]
}

/// The robot arm, observed as `opts` says.
///
/// About 3000 vertices on one closed, connected, outward-wound surface; five parts
/// `base`, `column`, `boom`, `forearm`, `hand`; 185 frames. With `opts.points_per_frame ==
/// None`, 1000 points per frame are observed.
pub fn arm(opts: &SynthOptions) -> SynthSequence {
    let union = |p: &Vec3| {
        BOXES
            .iter()
            .map(|(_, b)| b.distance(p))
            .fold(Real::INFINITY, Real::min)
    };
    let lo = BOXES
        .iter()
        .fold(Vec3::repeat(Real::INFINITY), |m, (_, b)| m.inf(&b.min));
    let hi = BOXES
        .iter()
        .fold(Vec3::repeat(Real::NEG_INFINITY), |m, (_, b)| m.sup(&b.max));
    let mesh = surface_nets(union, lo, hi, SPACING);
    let labels = mesh
        .vertices
        .iter()
        .map(|p| {
            BOXES
                .iter()
                .min_by(|a, b| a.1.distance(p).total_cmp(&b.1.distance(p)))
                .expect("boxes")
                .0
        })
        .collect();
    let transforms = (0..FRAMES).map(transforms_at).collect();
    let opts = SynthOptions {
        points_per_frame: Some(opts.points_per_frame.unwrap_or(DEFAULT_POINTS)),
        ..opts.clone()
    };
    assemble(
        "arm",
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
    use crate::synth::test_support::closed_oriented_volume;

    fn exact() -> SynthSequence {
        arm(&SynthOptions::default())
    }

    #[test]
    fn one_closed_connected_surface_wound_outward() {
        let s = exact();
        let volume = closed_oriented_volume(&s.mesh.vertices, &s.mesh.triangles);
        // The union's volume, less what the overlaps count twice, within the remeshing's
        // rounding of the edges.
        let boxes: Real = BOXES.iter().map(|(_, b)| (b.max - b.min).product()).sum();
        assert!(
            volume > 0.0 && volume < boxes,
            "volume {volume}, boxes {boxes}"
        );
        assert!(volume > 0.85 * boxes, "volume {volume}, boxes {boxes}");
        // One connected component.
        let n = s.mesh.vertices.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn root(parent: &mut [usize], mut v: usize) -> usize {
            while parent[v] != v {
                parent[v] = parent[parent[v]];
                v = parent[v];
            }
            v
        }
        for t in &s.mesh.triangles {
            for e in [(t[0], t[1]), (t[1], t[2])] {
                let (a, b) = (
                    root(&mut parent, e.0 as usize),
                    root(&mut parent, e.1 as usize),
                );
                parent[a] = b;
            }
        }
        let r0 = root(&mut parent, 0);
        assert!(
            (0..n).all(|v| root(&mut parent, v) == r0),
            "more than one piece"
        );
    }

    #[test]
    fn sizes_labels_and_motion() {
        let s = exact();
        let n = s.mesh.vertices.len();
        assert!((2500..=4000).contains(&n), "{n} vertices");
        assert_eq!(s.frames.len(), FRAMES);
        assert_eq!(s.truth.part_count, 5);
        let mut counts = [0usize; 5];
        for l in &s.truth.labels {
            counts[*l] += 1;
        }
        assert!(counts.iter().all(|c| *c >= 100), "part sizes {counts:?}");
        // Every vertex lies on the surface of the box it is labelled with.
        for (p, l) in s.mesh.vertices.iter().zip(&s.truth.labels) {
            let on = BOXES
                .iter()
                .filter(|b| b.0 == *l)
                .map(|b| b.1.distance(p).abs());
            assert!(
                on.fold(Real::INFINITY, Real::min) < SPACING,
                "{p:?} off part {l}"
            );
        }
        // Every pair of parts moves apart at some frame: no two parts share a motion.
        let last = s.truth.transforms.len() - 1;
        for a in 0..5 {
            for b in a + 1..5 {
                let moved = (0..=last).any(|f| {
                    let (ta, tb) = (&s.truth.transforms[f][a], &s.truth.transforms[f][b]);
                    ta.rotation.angle_to(&tb.rotation) > 0.1
                });
                assert!(moved, "parts {a} and {b} move together throughout");
            }
        }
        // No vertex moves more than 2 % of the diagonal between frames.
        let diag = s.mesh.bbox().diagonal();
        let (step, frame) = (1..s.truth.positions.len())
            .map(|f| {
                let p = &s.truth.positions;
                let step = p[f]
                    .iter()
                    .zip(&p[f - 1])
                    .map(|(a, b)| (a - b).norm())
                    .fold(0.0, Real::max);
                (step / diag, f)
            })
            .fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
        assert!(
            step < 0.02,
            "{:.2} % of the diagonal at frame {frame}",
            100.0 * step
        );
    }
}
