//! Procedural articulated creatures with ground truth: a varied test population.
//!
//! Start at [`creature`]. A [`CreatureOptions::seed`] gives one creature, its shape and
//! its motion, from one [`ChaCha8Rng`] seeded with it (the observations draw from their
//! own, [`SynthOptions::seed`]); [`CreatureOptions::vertices`] only sets how finely it is
//! meshed, [`CreatureOptions::frames`] how long it moves.
//!
//! **Shape.** A seed draws a part count in 3..=16, a body plan — horizontal (a quadruped,
//! an insect, a lizard: the body long along y) or upright (a biped: the body tall along
//! z) — and spends the part count on features, in a random order: legs (one to three
//! pairs, 1–3 segments each, the third a foot at a right angle to the shin), arms (upright
//! creatures: upper arm, a forearm that continues it or folds forward at a right angle,
//! a hand), a head (on a neck or straight on the body), a tail (1–4 tapering segments),
//! then small parts on the head (ears, one or two horns, antennae) or the hands
//! (fingers). The creature faces +y with z up and its left on −x; paired parts are
//! mirror images about the sagittal plane x = 0, and the lowest point stands on z = 0.
//! The body is an ellipsoid or a rounded box, limbs, tails, necks, horns, antennae and
//! fingers are capsules (symmetric about their axes), heads, hands, feet and ears are
//! ellipsoids or rounded boxes; sizes range from a torso of half-length 0.55 to an
//! antenna of radius 0.03. A head has one kind of adornment at most, and rows of legs
//! lean apart: parts that nearly touch leave gaps finer than the grid.
//!
//! **Mesh and labels.** The parts' signed distances are united by a polynomial smooth
//! minimum (blend radius [`BLEND`]) and remeshed by [`surface_nets`]; parts thinner than
//! [`THIN_CELLS`] grid cells are first thickened to it. Where surface nets joins two
//! sheets at an edge (a crease or a gap finer than the grid makes a grid face ambiguous)
//! the sheets are pulled apart by [`split_sheets`], which gives the vertices there a
//! twin; then only the largest connected component is kept. So the reference is one
//! closed, outward-wound surface, every edge in two triangles, in which nothing says
//! where one part ends. The grid spacing is fitted (a coarse pass, then
//! `h ← h √(n / target)`) until the vertex count is within [`VERTEX_TOLERANCE`] of the
//! target. Every vertex belongs to the part whose own signed distance is smallest there. A part left
//! with fewer than [`MIN_PART_VERTICES`] (or [`MIN_PART_FRACTION`] of them) — swallowed
//! by a neighbour, or too thin for the grid — is dropped: its vertices go to the nearest
//! remaining part and its children hang from its parent (at 2000 vertices and more, seeds
//! 0..60 lose none; at 1000, about one creature in four loses a tail tip or an ear). A
//! creature left with fewer than three parts, or whose surface cannot be meshed cleanly,
//! would be drawn again from the same generator (seeds 0..60 never are).
//!
//! **Motion.** Every joint sits where the child meets its parent and is a hinge (one
//! axis perpendicular to the bone, up to 25–70°) or a ball joint (a rotation vector on
//! three axes, up to ~40° on each swing axis, less in twist). Each angle is a sum of two
//! sinusoids with random frequencies and phases, `A (sin(ω t + φ) − sin φ)`, zero at
//! frame 0 and never past the joint's limit. The body drifts a little and turns about the
//! vertical (up to 25°). Transforms compose down the tree: a child's pose is its parent's
//! pose after its own rotation about its pivot (in the reference). The tempo of the whole
//! motion is scaled so that no vertex moves more than 0.8–1.8 % of the bounding-box
//! diagonal between frames; in about a third of the seeds one limb (a leg, an arm, the
//! tail or the neck) is then sped up until its tip moves 3.5–7 % of the diagonal per frame
//! at its peak. Limits keep limbs from swinging through the body, though parts may graze.

use std::f64::consts::TAU;

use nalgebra::{Unit, UnitQuaternion};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::remesh::surface_nets;
use super::{FPS, SynthOptions, SynthSequence, assemble, rotation_about};
use crate::geometry::{Mat3, Mesh, Real, RigidTransform, Vec3};

/// Shape of a creature: which one, how fine, how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CreatureOptions {
    /// Seed of the creature's shape and motion. The same options give the same mesh,
    /// labels and motion, bit for bit, whatever the [`SynthOptions`]. Default 0.
    pub seed: u64,
    /// Target vertex count of the reference mesh, met within 25 % (usually 8 %); works
    /// from 1000 to 15 000. Default 2000.
    pub vertices: usize,
    /// Number of frames, at 30 fps. Default 60.
    pub frames: usize,
}

impl Default for CreatureOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            vertices: 2000,
            frames: 60,
        }
    }
}

/// Observations per frame when [`SynthOptions::points_per_frame`] is `None` (as the arm).
const DEFAULT_POINTS: usize = 1000;
/// Fewest parts a creature has: a body and two more.
const MIN_PARTS: usize = 3;
/// Most parts a creature has.
const MAX_PARTS: usize = 16;
/// Smallest vertex target honoured: below it the thin parts vanish from the grid.
const MIN_TARGET_VERTICES: usize = 200;
/// Blend radius of the smooth union: a fillet at the joints; the surface moves out by at
/// most a quarter of it, small against the thinnest radius ([`MIN_RADIUS`]), so that
/// every part keeps its shape.
const BLEND: Real = 0.04;
/// Least half-thickness of a part in grid cells: thinner parts are thickened to it, as
/// the grid could not resolve them (only below about 2000 vertices).
const THIN_CELLS: Real = 0.75;
/// Thinnest capsule radius (antennae): resolved by the grid from about 2000 vertices
/// (spacing ~0.045).
const MIN_RADIUS: Real = 0.03;
/// Least half-thickness of a flat part (feet, hands): a little over [`MIN_RADIUS`].
const MIN_HALF_THICKNESS: Real = 0.035;
/// A part needs this many vertices to stay a part...
const MIN_PART_VERTICES: usize = 15;
/// ...or this fraction of the mesh's vertices, if more.
const MIN_PART_FRACTION: Real = 0.005;
/// Relative distance of the vertex count from its target at which the spacing is kept.
const VERTEX_TOLERANCE: Real = 0.08;
/// Cells along the bounding-box diagonal in the coarse pass that first measures the
/// surface (about 40³ grid points: a few milliseconds).
const COARSE_CELLS: Real = 40.0;
/// Spacing refinements after the coarse pass (two usually suffice).
const SPACING_PASSES: usize = 4;
/// Nudged grids tried when a surface keeps a non-manifold edge after [`split_sheets`]
/// (never seen: a safeguard).
const GRID_RETRIES: usize = 4;
/// Creatures drawn before giving up on a clean one (a draw rarely fails).
const MAX_DRAWS: usize = 12;
/// Chance of a horizontal body plan (else upright): more variety of legs.
const HORIZONTAL_CHANCE: f64 = 0.6;
/// Chance of each optional adornment of the head (ears, horns, antennae) where it fits.
const EXTRA_CHANCE: f64 = 0.5;
/// Chance that hands have fingers (where they fit).
const FINGER_CHANCE: f64 = 0.7;
/// Chance that a head sits on a neck.
const NECK_CHANCE: f64 = 0.6;
/// Chance that a creature has a fast limb.
const FAST_CHANCE: f64 = 1.0 / 3.0;
/// Peak per-frame step of the whole creature, as a fraction of the diagonal.
const SLOW_STEP: (Real, Real) = (0.008, 0.018);
/// Peak per-frame step of a fast creature's fast limb, as a fraction of the diagonal.
const FAST_STEP: (Real, Real) = (0.035, 0.07);
/// Tempo fitting: iterations, and the relative error at which it stops.
const TEMPO_ITERATIONS: usize = 8;
const TEMPO_TOLERANCE: Real = 0.02;
/// Least half-length of a body with three rows of legs: rows 0.27 apart.
const THREE_ROWS_HALF_LENGTH: Real = 0.42;
/// Least gap between the two legs of a pair at the hips.
const HIP_GAP: Real = 0.1;
/// Least half-width of a hand: room for two fingers side by side.
const HAND_HALF_WIDTH: Real = 0.065;
/// Most segments of a tail.
const MAX_TAIL: usize = 4;

/// The creature's axes: x to its right, y forward, z up.
const X: Vec3 = Vec3::new(1.0, 0.0, 0.0);
const Y: Vec3 = Vec3::new(0.0, 1.0, 0.0);
const Z: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// A creature, observed as `opts` says.
///
/// `shape.seed` alone decides the creature and its motion (`opts.seed` only the
/// observations): a random kinematic tree of 3–16 rigid parts — a body (ellipsoid or
/// rounded box) with legs (1–3 mirrored pairs of 1–3 segments, the third a foot at a
/// right angle), arms (upper arm, forearm, hand, fingers), a neck and a head (with ears,
/// horns or antennae) and a tapering tail, in any combination — made of capsules,
/// ellipsoids and rounded boxes, facing +y with z up and standing on z = 0. They are
/// united into one closed, connected, outward-wound surface of about `shape.vertices`
/// vertices (within 8 % as a rule), every vertex labelled with the part whose solid is
/// nearest; the parts are named after what they are (`body`, always part 0, `neck`,
/// `head`, `tail1`, `leg_front_left_upper`, `ear_left`, …). Over `shape.frames` frames at
/// 30 fps every joint turns, as a hinge or a ball joint, by smooth sums of sinusoids that
/// start at zero, and the body drifts and turns; no vertex moves more than about 2 % of
/// the bounding-box diagonal between frames, except in about a third of the seeds, where
/// one limb's tip moves 3.5–7 % at its peak. The sequence is named `creature-<seed>`.
/// With `opts.points_per_frame == None`, 1000 points per frame are observed.
pub fn creature(shape: &CreatureOptions, opts: &SynthOptions) -> SynthSequence {
    let mut rng = ChaCha8Rng::seed_from_u64(shape.seed);
    let target = shape.vertices.max(MIN_TARGET_VERTICES) as Real;
    let mut built = None;
    for _ in 0..MAX_DRAWS {
        let (candidate, clean) = draw_creature(&mut rng, target);
        built = Some(candidate);
        if clean {
            break;
        }
    }
    let mut c = built.expect("MAX_DRAWS is positive");
    let transforms = c.motion.fit_tempo(&c.mesh, &c.labels, shape.frames);
    let opts = SynthOptions {
        points_per_frame: Some(opts.points_per_frame.unwrap_or(DEFAULT_POINTS)),
        ..opts.clone()
    };
    assemble(
        &format!("creature-{}", shape.seed),
        c.mesh,
        c.names,
        c.labels,
        transforms,
        Vec3::z(),
        &opts,
    )
}

/// A drawn creature: its surface, the surviving parts' names and labels, its motion.
struct Creature {
    mesh: Mesh,
    names: Vec<String>,
    labels: Vec<usize>,
    motion: Motion,
}

/// Draws one creature; `true` if it is clean (meshed without a non-manifold edge, and
/// at least [`MIN_PARTS`] parts survive).
fn draw_creature(rng: &mut ChaCha8Rng, target: Real) -> (Creature, bool) {
    let layout = Layout::draw(rng);
    let parts = build(&layout, rng);
    let motions: Vec<[Curve; 3]> = parts.iter().map(|p| p.draw_curves(rng)).collect();
    let root = RootMotion::draw(rng, parts[0].shape.centre());
    let pace = Pace::draw(rng);
    let shapes: Vec<Primitive> = parts.iter().map(|p| p.shape).collect();
    let (mesh, manifold, shapes) = remesh(&shapes, target);
    let (alive, labels) = surviving_parts(&shapes, &mesh);
    let kept: Vec<usize> = (0..parts.len()).filter(|&i| alive[i]).collect();
    let motion = Motion::new(&parts, &kept, motions, root, pace);
    let clean = manifold && kept.len() >= MIN_PARTS;
    let names = kept.iter().map(|&i| parts[i].name.clone()).collect();
    let creature = Creature {
        mesh,
        names,
        labels,
        motion,
    };
    (creature, clean)
}

// ---------------------------------------------------------------------------------------
// Shape primitives.

/// One part's solid.
#[derive(Debug, Clone, Copy)]
enum Primitive {
    /// The points within `radius` of the segment `a`–`b`.
    Capsule { a: Vec3, b: Vec3, radius: Real },
    /// An ellipsoid of semi-axes `radii` along `frame`'s columns.
    Ellipsoid {
        centre: Vec3,
        frame: Mat3,
        radii: Vec3,
    },
    /// A box of half-extents `half` along `frame`'s columns, its edges rounded by
    /// `rounding`.
    RoundedBox {
        centre: Vec3,
        frame: Mat3,
        half: Vec3,
        rounding: Real,
    },
}

impl Primitive {
    /// An ellipsoid or a rounded box (`boxy`) of half-extents `half` along `frame`.
    fn solid(boxy: bool, centre: Vec3, frame: Mat3, half: Vec3, rounding: Real) -> Self {
        if boxy {
            Self::RoundedBox {
                centre,
                frame,
                half,
                rounding: rounding.min(half.min()),
            }
        } else {
            Self::Ellipsoid {
                centre,
                frame,
                radii: half,
            }
        }
    }

    /// Signed distance of `p` (negative inside; the ellipsoid's is the usual close
    /// approximation, exact on the surface).
    fn distance(&self, p: &Vec3) -> Real {
        match self {
            Self::Capsule { a, b, radius } => {
                let ab = b - a;
                let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                (p - a - ab * t).norm() - radius
            }
            Self::Ellipsoid {
                centre,
                frame,
                radii,
            } => {
                let q = frame.tr_mul(&(p - centre));
                let k0 = q.component_div(radii).norm();
                let k1 = q.component_div(&radii.component_mul(radii)).norm();
                if k1 < 1e-12 {
                    -radii.min()
                } else {
                    k0 * (k0 - 1.0) / k1
                }
            }
            Self::RoundedBox {
                centre,
                frame,
                half,
                rounding,
            } => {
                let q = frame.tr_mul(&(p - centre)).abs() - half.add_scalar(-rounding);
                q.sup(&Vec3::zeros()).norm() + q.max().min(0.0) - rounding
            }
        }
    }

    /// The centre of the solid (a capsule's midpoint).
    fn centre(&self) -> Vec3 {
        match self {
            Self::Capsule { a, b, .. } => (a + b) * 0.5,
            Self::Ellipsoid { centre, .. } | Self::RoundedBox { centre, .. } => *centre,
        }
    }

    /// Corners of a box holding the solid.
    fn bounds(&self) -> (Vec3, Vec3) {
        let (centre, reach) = match self {
            Self::Capsule { a, b, radius } => {
                let reach = (a - b).abs() * 0.5 + Vec3::repeat(*radius);
                ((a + b) * 0.5, reach)
            }
            Self::Ellipsoid {
                centre,
                frame,
                radii,
            } => {
                let reach = Vec3::from_fn(|i, _| {
                    (0..3)
                        .map(|j| (frame[(i, j)] * radii[j]).powi(2))
                        .sum::<Real>()
                        .sqrt()
                });
                (*centre, reach)
            }
            Self::RoundedBox {
                centre,
                frame,
                half,
                ..
            } => (*centre, frame.abs() * half),
        };
        (centre - reach, centre + reach)
    }

    /// The solid with no half-thickness below `least`.
    fn thickened(self, least: Real) -> Self {
        match self {
            Self::Capsule { a, b, radius } => Self::Capsule {
                a,
                b,
                radius: radius.max(least),
            },
            Self::Ellipsoid {
                centre,
                frame,
                radii,
            } => Self::Ellipsoid {
                centre,
                frame,
                radii: radii.sup(&Vec3::repeat(least)),
            },
            Self::RoundedBox {
                centre,
                frame,
                half,
                rounding,
            } => Self::RoundedBox {
                centre,
                frame,
                half: half.sup(&Vec3::repeat(least)),
                rounding,
            },
        }
    }

    /// The solid moved by `offset`.
    fn translated(self, offset: Vec3) -> Self {
        match self {
            Self::Capsule { a, b, radius } => Self::Capsule {
                a: a + offset,
                b: b + offset,
                radius,
            },
            Self::Ellipsoid {
                centre,
                frame,
                radii,
            } => Self::Ellipsoid {
                centre: centre + offset,
                frame,
                radii,
            },
            Self::RoundedBox {
                centre,
                frame,
                half,
                rounding,
            } => Self::RoundedBox {
                centre: centre + offset,
                frame,
                half,
                rounding,
            },
        }
    }

    /// Where the ray from `from` (inside) along `dir` leaves the solid.
    fn exit(&self, from: Vec3, dir: Vec3) -> Vec3 {
        let dir = dir.normalize();
        let mut outside = 0.05;
        while self.distance(&(from + dir * outside)) < 0.0 {
            outside *= 2.0;
        }
        let mut inside = 0.0;
        for _ in 0..50 {
            let mid = 0.5 * (inside + outside);
            if self.distance(&(from + dir * mid)) < 0.0 {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        from + dir * inside
    }
}

/// A right-handed frame whose columns are (side, `along`, up): up is `hint` made
/// perpendicular to `along`, side = along × up.
fn frame_along(along: Vec3, hint: Vec3) -> Mat3 {
    let along = along.normalize();
    let up = (hint - along * hint.dot(&along)).normalize();
    Mat3::from_columns(&[along.cross(&up), along, up])
}

/// `v` turned by `angle` radians about `axis`.
fn turned(v: Vec3, axis: Vec3, angle: Real) -> Vec3 {
    UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), angle) * v
}

/// A uniform draw in `[range.0, range.1)`.
fn uniform(rng: &mut ChaCha8Rng, range: (Real, Real)) -> Real {
    rng.random_range(range.0..range.1)
}

/// A uniform draw in degrees, returned in radians.
fn degrees(rng: &mut ChaCha8Rng, range: (Real, Real)) -> Real {
    uniform(rng, range).to_radians()
}

// ---------------------------------------------------------------------------------------
// The kinematic tree.

/// How a part turns on its parent, about its pivot.
#[derive(Debug, Clone, Copy)]
enum Joint {
    /// About the unit `axis` (perpendicular to the bone), within ±`limit` radians.
    Hinge { axis: Vec3, limit: Real },
    /// By the rotation vector `Σ θᵢ axesᵢ` (the columns of `axes`, the bone the second:
    /// twist), each `|θᵢ| ≤ limits[i]` radians.
    Ball { axes: Mat3, limits: Vec3 },
}

impl Joint {
    /// A ball joint on the frame of the bone `along` (side, twist, up), within `limits`
    /// degrees.
    fn ball(along: Vec3, hint: Vec3, limits: [Real; 3]) -> Self {
        Self::Ball {
            axes: frame_along(along, hint),
            limits: Vec3::from(limits.map(Real::to_radians)),
        }
    }

    /// A hinge about the side axis of the bone `along` (its frame's first column).
    fn side_hinge(along: Vec3, hint: Vec3, limit: Real) -> Self {
        Self::Hinge {
            axis: frame_along(along, hint).column(0).into(),
            limit,
        }
    }
}

/// One rigid part of the design.
#[derive(Debug, Clone)]
struct Part {
    name: String,
    /// Index of the parent part (`None` for the body, part 0). Parents come first.
    parent: Option<usize>,
    shape: Primitive,
    /// Where the part turns on its parent.
    pivot: Vec3,
    /// `None` for the body, which moves as the root.
    joint: Option<Joint>,
}

impl Part {
    /// Angle curves of the joint's axes (a hinge uses the first), within its limits.
    fn draw_curves(&self, rng: &mut ChaCha8Rng) -> [Curve; 3] {
        let limits = match self.joint {
            Some(Joint::Hinge { limit, .. }) => [limit, 0.0, 0.0],
            Some(Joint::Ball { limits, .. }) => limits.into(),
            None => [0.0; 3],
        };
        limits.map(|l| Curve::draw(rng, l))
    }
}

/// Which body plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Plan {
    /// Long along y, legs underneath, head in front, tail behind.
    Horizontal,
    /// Tall along z, legs below, arms at the shoulders, head on top.
    Upright,
}

/// What a creature is made of: its plan and how many of each feature.
#[derive(Debug, Clone, Copy)]
struct Layout {
    plan: Plan,
    leg_pairs: usize,
    leg_segments: usize,
    /// 0: no arms; 3: upper arm, forearm, hand.
    arm_segments: usize,
    head: bool,
    neck: bool,
    tail: usize,
    ears: bool,
    horns: usize,
    antennae: bool,
    /// Per hand.
    fingers: usize,
}

/// The features a layout spends its parts on.
#[derive(Debug, Clone, Copy)]
enum Feature {
    Legs,
    Arms,
    Head,
    Tail,
    Ears,
    Horns,
    Antennae,
}

impl Layout {
    /// A random part count in 3..=16, spent on random features (main ones first, in a
    /// random order, then extras), topped up with single parts.
    fn draw(rng: &mut ChaCha8Rng) -> Self {
        let target = rng.random_range(MIN_PARTS..=MAX_PARTS);
        let plan = if rng.random_bool(HORIZONTAL_CHANCE) {
            Plan::Horizontal
        } else {
            Plan::Upright
        };
        let mut layout = Self {
            plan,
            leg_pairs: 0,
            leg_segments: 0,
            arm_segments: 0,
            head: false,
            neck: false,
            tail: 0,
            ears: false,
            horns: 0,
            antennae: false,
            fingers: 0,
        };
        let mut main = [Feature::Legs, Feature::Arms, Feature::Head, Feature::Tail];
        main.shuffle(rng);
        for feature in main {
            layout.add(feature, target - layout.part_count(), rng);
        }
        let mut extras = [Feature::Ears, Feature::Horns, Feature::Antennae];
        extras.shuffle(rng);
        for feature in extras {
            if rng.random_bool(EXTRA_CHANCE) {
                layout.add(feature, target - layout.part_count(), rng);
            }
        }
        layout.top_up(target);
        layout
    }

    /// Number of parts, the body included.
    fn part_count(&self) -> usize {
        1 + 2 * self.leg_pairs * self.leg_segments
            + 2 * self.arm_segments
            + usize::from(self.head)
            + usize::from(self.neck)
            + self.tail
            + 2 * usize::from(self.ears)
            + self.horns
            + 2 * usize::from(self.antennae)
            + 2 * self.fingers
    }

    /// Whether the head has ears, horns or antennae.
    fn adorned(&self) -> bool {
        self.ears || self.horns > 0 || self.antennae
    }

    /// Adds `feature` at a random size that fits in `budget` parts (or not at all).
    fn add(&mut self, feature: Feature, budget: usize, rng: &mut ChaCha8Rng) {
        // One kind of adornment per head: two kinds would crowd it, and parts that
        // nearly touch leave gaps finer than the grid.
        let bare = self.head && !self.adorned();
        match feature {
            Feature::Legs => {
                let pairs = match self.plan {
                    Plan::Horizontal => rng.random_range(1..=3),
                    Plan::Upright => 1,
                };
                let segments = rng.random_range(1..=3);
                (self.leg_pairs, self.leg_segments) = fit_pairs(pairs, segments, budget);
            }
            Feature::Arms if self.plan == Plan::Upright => {
                // Mostly whole arms (5 in 9 with a hand), for the hands and fingers.
                let segments = rng.random_range(1..=3).max(rng.random_range(1..=3));
                self.arm_segments = fit_pairs(1, segments, budget).1;
                // Fingers come with the hands (while the budget lasts), or not at all.
                if self.arm_segments == 3 && rng.random_bool(FINGER_CHANCE) {
                    self.fingers = rng.random_range(1..=2).min((budget - 6) / 2);
                }
            }
            Feature::Head if budget >= 1 => {
                self.head = true;
                self.neck = budget >= 2 && rng.random_bool(NECK_CHANCE);
            }
            Feature::Tail => self.tail = rng.random_range(1..=MAX_TAIL).min(budget),
            Feature::Ears if bare && budget >= 2 => self.ears = true,
            Feature::Horns if bare => self.horns = rng.random_range(1..=2).min(budget),
            Feature::Antennae if bare && budget >= 2 => self.antennae = true,
            _ => {}
        }
    }

    /// Adds fingers (to hands), single parts (tail segments, a head, a neck), then a horn
    /// or a pair of ears, while they fit in `target`.
    fn top_up(&mut self, target: usize) {
        while self.part_count() < target {
            let left = target - self.part_count();
            if self.arm_segments == 3 && self.fingers < 2 && left >= 2 {
                self.fingers += 1;
            } else if self.tail < MAX_TAIL {
                self.tail += 1;
            } else if !self.head {
                self.head = true;
            } else if !self.neck {
                self.neck = true;
            } else if !self.adorned() && left == 1 {
                self.horns = 1;
            } else if !self.adorned() {
                self.ears = true;
            } else {
                break;
            }
        }
    }
}

/// The largest `(pairs, segments) ≤ (pairs, segments)` with `2 · pairs · segments ≤
/// budget`, fewer segments first; `(0, 0)` if none.
fn fit_pairs(mut pairs: usize, mut segments: usize, budget: usize) -> (usize, usize) {
    while 2 * pairs * segments > budget {
        if segments > 1 {
            segments -= 1;
        } else if pairs > 1 {
            pairs -= 1;
        } else {
            return (0, 0);
        }
    }
    (pairs, segments)
}

/// The two sides of a pair: left on −x.
const SIDES: [(Real, &str); 2] = [(-1.0, "left"), (1.0, "right")];

/// The parts under construction.
struct Builder {
    parts: Vec<Part>,
}

impl Builder {
    /// Appends a part; returns its index.
    fn push(
        &mut self,
        name: String,
        parent: usize,
        shape: Primitive,
        pivot: Vec3,
        joint: Joint,
    ) -> usize {
        self.parts.push(Part {
            name,
            parent: Some(parent),
            shape,
            pivot,
            joint: Some(joint),
        });
        self.parts.len() - 1
    }

    /// Appends a capsule from `pivot` along `dir`; returns its index and far end.
    fn capsule(
        &mut self,
        name: String,
        parent: usize,
        pivot: Vec3,
        dir: Vec3,
        length: Real,
        radius: Real,
        joint: Joint,
    ) -> (usize, Vec3) {
        let end = pivot + dir.normalize() * length;
        let shape = Primitive::Capsule {
            a: pivot,
            b: end,
            radius: radius.max(MIN_RADIUS),
        };
        (self.push(name, parent, shape, pivot, joint), end)
    }

    /// The shape of part `i`.
    fn shape(&self, i: usize) -> Primitive {
        self.parts[i].shape
    }
}

/// The body plan and the body's half-extents, for the features attached to the body.
struct Anchors {
    plan: Plan,
    /// Half-extents of the body.
    half: Vec3,
}

/// A head: its part, centre and frame (side, forward, up).
struct Head {
    index: usize,
    centre: Vec3,
    frame: Mat3,
}

/// Builds the parts of `layout` (body first, parents before children), standing on
/// z = 0.
fn build(layout: &Layout, rng: &mut ChaCha8Rng) -> Vec<Part> {
    let (body, half) = draw_body(layout, rng);
    let mut b = Builder {
        parts: vec![Part {
            name: "body".to_owned(),
            parent: None,
            shape: body,
            pivot: Vec3::zeros(),
            joint: None,
        }],
    };
    let anchors = Anchors {
        plan: layout.plan,
        half,
    };
    add_legs(&mut b, &anchors, layout, rng);
    let hands = add_arms(&mut b, &anchors, layout.arm_segments, rng);
    add_fingers(&mut b, &hands, layout.fingers, rng);
    if layout.head {
        let head = add_head(&mut b, &anchors, layout.neck, rng);
        add_head_extras(&mut b, &head, layout, rng);
    }
    add_tail(&mut b, &anchors, layout.tail, rng);
    stand_on_ground(b.parts)
}

/// The body at the origin: an ellipsoid or a rounded box, and its half-extents. Long
/// enough for three rows of legs to stand apart.
fn draw_body(layout: &Layout, rng: &mut ChaCha8Rng) -> (Primitive, Vec3) {
    let mut half = match layout.plan {
        Plan::Horizontal => Vec3::new(
            uniform(rng, (0.16, 0.28)),
            uniform(rng, (0.3, 0.55)),
            uniform(rng, (0.14, 0.24)),
        ),
        Plan::Upright => Vec3::new(
            uniform(rng, (0.18, 0.28)),
            uniform(rng, (0.12, 0.2)),
            uniform(rng, (0.28, 0.45)),
        ),
    };
    if layout.leg_pairs == 3 {
        half.y = half.y.max(THREE_ROWS_HALF_LENGTH);
    }
    let boxy = rng.random_bool(0.5);
    let rounding = half.min() * uniform(rng, (0.3, 0.7));
    let body = Primitive::solid(boxy, Vec3::zeros(), Mat3::identity(), half, rounding);
    (body, half)
}

/// Shared draws of one pair of legs.
struct LegSpec {
    radius: Real,
    upper: Real,
    lower: Real,
    foot: Real,
    splay: Real,
    tilt: Real,
    bend: Real,
    hip_ball: bool,
    boxy_foot: bool,
    knee: Real,
}

/// How every leg of a creature leans: its thighs `lean` forward (the front row) or back
/// (the back row), its shins all `bend` alike, so that rows never close in on each other.
#[derive(Debug, Clone, Copy)]
struct Stance {
    lean: Real,
    bend: Real,
}

impl LegSpec {
    /// The legs of row `row` (1 front, 0 middle or the only row, −1 back) out of `pairs`,
    /// under a body of half-extents `half`: thinner than a third of the body's width.
    fn draw(
        rng: &mut ChaCha8Rng,
        plan: Plan,
        pairs: usize,
        row: Real,
        half: &Vec3,
        stance: Stance,
    ) -> Self {
        let splay = match (plan, pairs) {
            (Plan::Upright, _) => (0.0, 0.2),
            (_, 3) => (0.3, 0.8),
            _ => (0.0, 0.4),
        };
        let radius_cap = if pairs == 3 { 0.065 } else { 0.09 };
        let upper = uniform(rng, (0.22, 0.4));
        Self {
            radius: uniform(rng, (0.045, radius_cap)).min(0.3 * half.x),
            upper,
            lower: upper * uniform(rng, (0.8, 1.1)),
            foot: uniform(rng, (0.12, 0.2)),
            splay: uniform(rng, splay),
            tilt: if pairs == 1 {
                stance.lean - 0.15
            } else {
                row * stance.lean
            },
            bend: stance.bend,
            hip_ball: rng.random_bool(0.5),
            boxy_foot: rng.random_bool(0.5),
            knee: degrees(rng, (45.0, 70.0)),
        }
    }
}

/// Pairs of legs under the body: a capsule, or thigh and shin, or thigh, shin and a foot
/// at a right angle to the shin, pointing forward.
fn add_legs(b: &mut Builder, anchors: &Anchors, layout: &Layout, rng: &mut ChaCha8Rng) {
    let pairs = layout.leg_pairs;
    let rows: &[&str] = match pairs {
        1 => &[""],
        2 => &["front_", "back_"],
        _ => &["front_", "middle_", "back_"],
    };
    let stance = Stance {
        lean: uniform(rng, (0.0, 0.3)),
        bend: uniform(rng, (-0.4, 0.4)),
    };
    for (k, row) in rows.iter().enumerate().take(pairs) {
        // 1 front, 0 middle, -1 back.
        let place = if pairs == 1 {
            0.0
        } else {
            1.0 - 2.0 * k as Real / (pairs - 1) as Real
        };
        let spec = LegSpec::draw(rng, layout.plan, pairs, place, &anchors.half, stance);
        let along = 0.65 * anchors.half.y * place;
        let across = (anchors.half.x * uniform(rng, (0.45, 0.7)))
            .max(spec.radius + 0.5 * HIP_GAP)
            .min(0.72 * anchors.half.x);
        for (s, side) in SIDES {
            let name = |part: &str| match layout.leg_segments {
                1 => format!("leg_{row}{side}"),
                _ => format!("leg_{row}{side}_{part}"),
            };
            let exit = b.shape(0).exit(Vec3::new(s * across, along, 0.0), -Z);
            let pivot = exit + Z * (0.5 * spec.radius);
            let d1 = Vec3::new(s * spec.splay, spec.tilt, -1.0).normalize();
            // Rows of legs 0.27 apart swing less, not to cross.
            let swing = if pairs == 3 { 25.0 } else { 35.0 };
            let hip = if spec.hip_ball {
                Joint::ball(d1, Y, [swing, 15.0, 12.0])
            } else {
                Joint::side_hinge(d1, Y, (swing + 10.0).to_radians())
            };
            let length = if layout.leg_segments == 1 {
                spec.upper * 1.5
            } else {
                spec.upper
            };
            let (thigh, knee) = b.capsule(name("upper"), 0, pivot, d1, length, spec.radius, hip);
            if layout.leg_segments < 2 {
                continue;
            }
            let d2 = Vec3::new(s * spec.splay * 0.4, spec.bend, -1.0).normalize();
            let r2 = spec.radius * 0.85;
            let hinge = Joint::side_hinge(d2, Y, spec.knee);
            let (shin, ankle) = b.capsule(name("lower"), thigh, knee, d2, spec.lower, r2, hinge);
            if layout.leg_segments < 3 {
                continue;
            }
            // The foot leaves the shin at a right angle, forward.
            let f = (Y - d2 * Y.dot(&d2)).normalize();
            let frame = frame_along(f, -d2);
            let half = Vec3::new(
                (1.1 * r2).max(MIN_RADIUS),
                0.5 * spec.foot,
                (0.6 * r2).max(MIN_HALF_THICKNESS),
            );
            let centre = ankle + f * (0.5 * spec.foot - 0.6 * r2);
            let shape = Primitive::solid(spec.boxy_foot, centre, frame, half, half.z * 0.6);
            let joint = Joint::side_hinge(f, -d2, 30f64.to_radians());
            b.push(name("foot"), shin, shape, ankle, joint);
        }
    }
}

/// A hand: its part, shape, centre and frame (side, along the forearm, up), and which
/// side it is on (−1 left).
struct Hand {
    index: usize,
    shape: Primitive,
    centre: Vec3,
    frame: Mat3,
    side: Real,
    name: &'static str,
}

/// A pair of arms at the shoulders (upright plan): a capsule, or upper arm and forearm
/// (continuing it, or folded forward at a right angle), or those and a hand.
fn add_arms(
    b: &mut Builder,
    anchors: &Anchors,
    segments: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Hand> {
    let mut hands = Vec::new();
    if segments == 0 {
        return hands;
    }
    let radius = uniform(rng, (0.04, 0.07));
    let upper = uniform(rng, (0.2, 0.32));
    let fore = upper * uniform(rng, (0.8, 1.05));
    let spread = degrees(rng, (45.0, 70.0));
    let folded = rng.random_bool(0.5);
    let forward = uniform(rng, (0.2, 0.6));
    let height = anchors.half.z * uniform(rng, (0.45, 0.7));
    let hand_length = uniform(rng, (0.14, 0.2));
    let boxy_hand = rng.random_bool(0.5);
    let wrist_ball = rng.random_bool(0.5);
    for (s, side) in SIDES {
        let exit = b.shape(0).exit(Vec3::new(0.0, 0.0, height), X * s);
        let pivot = exit - X * (s * 0.5 * radius);
        let d1 = Vec3::new(s * spread.sin(), 0.0, -spread.cos());
        let shoulder = Joint::ball(d1, Y, [35.0, 25.0, 15.0]);
        if segments == 1 {
            let name = format!("arm_{side}");
            b.capsule(name, 0, pivot, d1, upper + fore, radius, shoulder);
            continue;
        }
        let name = format!("upper_arm_{side}");
        let (arm, elbow) = b.capsule(name, 0, pivot, d1, upper, radius, shoulder);
        // Folded: the forearm points forward, at a right angle to the upper arm.
        let d2 = if folded {
            Y
        } else {
            (d1 + Y * forward).normalize()
        };
        let hinge = Joint::Hinge {
            axis: d1.cross(&Y).normalize(),
            limit: 60f64.to_radians(),
        };
        let r2 = radius * 0.85;
        let name = format!("forearm_{side}");
        let (forearm, wrist) = b.capsule(name, arm, elbow, d2, fore, r2, hinge);
        if segments < 3 {
            continue;
        }
        let frame = frame_along(d2, Z);
        let half = Vec3::new(
            (1.3 * r2).max(HAND_HALF_WIDTH),
            0.5 * hand_length,
            (0.5 * r2).max(MIN_HALF_THICKNESS),
        );
        let centre = wrist + d2 * (0.45 * hand_length);
        let shape = Primitive::solid(boxy_hand, centre, frame, half, half.z * 0.6);
        let joint = if wrist_ball {
            Joint::ball(d2, Z, [25.0, 30.0, 25.0])
        } else {
            Joint::side_hinge(d2, Z, 40f64.to_radians())
        };
        let index = b.push(format!("hand_{side}"), forearm, shape, wrist, joint);
        hands.push(Hand {
            index,
            shape,
            centre,
            frame,
            side: s,
            name: side,
        });
    }
    hands
}

/// `count` thin fingers at the far end of each hand, fanned out in the hand's plane.
fn add_fingers(b: &mut Builder, hands: &[Hand], count: usize, rng: &mut ChaCha8Rng) {
    if count == 0 {
        return;
    }
    let radius = uniform(rng, (0.032, 0.04));
    let length = uniform(rng, (0.1, 0.15));
    let fan = degrees(rng, (8.0, 20.0));
    for hand in hands {
        let side: Vec3 = hand.frame.column(0).into();
        let along: Vec3 = hand.frame.column(1).into();
        let up: Vec3 = hand.frame.column(2).into();
        for k in 0..count {
            // Two fingers sit side by side across the hand, fanning out (mirrored on the
            // right).
            let spread = if count == 1 {
                0.0
            } else {
                hand.side * (2.0 * k as Real - 1.0)
            };
            let dir = turned(along, up, -spread * fan);
            let across = hand.centre + side * (spread * 0.5 * HAND_HALF_WIDTH);
            let pivot = hand.shape.exit(across, along) - along * (0.6 * radius);
            let joint = Joint::side_hinge(dir, up, 50f64.to_radians());
            let name = format!("finger_{}_{}", hand.name, k + 1);
            b.capsule(name, hand.index, pivot, dir, length, radius, joint);
        }
    }
}

/// A head, on a neck or straight on the body: in front (horizontal) or on top (upright).
fn add_head(b: &mut Builder, anchors: &Anchors, neck: bool, rng: &mut ChaCha8Rng) -> Head {
    let horizontal = anchors.plan == Plan::Horizontal;
    let neck_radius = uniform(rng, (0.06, 0.1)).min(0.8 * anchors.half.x.min(anchors.half.z));
    let neck_length = if horizontal {
        uniform(rng, (0.18, 0.35))
    } else {
        uniform(rng, (0.1, 0.2))
    };
    let (base, neck_dir) = if horizontal {
        let up = uniform(rng, (0.3, 0.9));
        let ahead = uniform(rng, (0.3, 1.0));
        (Vec3::new(0.0, 1.0, up), Vec3::new(0.0, ahead, 1.0))
    } else {
        let ahead = uniform(rng, (0.0, 0.3));
        (Z, Vec3::new(0.0, ahead, 1.0))
    };
    let half = if horizontal {
        Vec3::new(
            uniform(rng, (0.09, 0.16)),
            uniform(rng, (0.12, 0.22)),
            uniform(rng, (0.08, 0.14)),
        )
    } else {
        Vec3::new(
            uniform(rng, (0.1, 0.16)),
            uniform(rng, (0.1, 0.16)),
            uniform(rng, (0.11, 0.18)),
        )
    }
    .sup(&Vec3::repeat(1.2 * neck_radius));
    let forward = if horizontal {
        Vec3::new(0.0, 1.0, uniform(rng, (-0.4, 0.1))).normalize()
    } else {
        Y
    };
    let boxy = rng.random_bool(0.5);
    let rounding = half.min() * uniform(rng, (0.4, 0.8));
    let nod_ball = rng.random_bool(0.5);
    let nod_limit = degrees(rng, (25.0, 40.0));

    let exit = b.shape(0).exit(Vec3::zeros(), base);
    let (parent, pivot) = if neck {
        let pivot = exit - base.normalize() * (0.5 * neck_radius);
        let joint = Joint::ball(neck_dir, Y, [25.0, 20.0, 25.0]);
        let name = "neck".to_owned();
        b.capsule(name, 0, pivot, neck_dir, neck_length, neck_radius, joint)
    } else {
        (0, exit)
    };
    let frame = frame_along(forward, Z);
    let (bone, centre) = if horizontal {
        (forward, pivot + forward * (0.6 * half.y))
    } else {
        (Z, pivot + Z * (0.7 * half.z))
    };
    let shape = Primitive::solid(boxy, centre, frame, half, rounding);
    let joint = if nod_ball {
        Joint::ball(bone, forward + Z, [25.0, 30.0, 20.0])
    } else {
        Joint::Hinge {
            axis: frame.column(0).into(),
            limit: nod_limit,
        }
    };
    let index = b.push("head".to_owned(), parent, shape, pivot, joint);
    Head {
        index,
        centre,
        frame,
    }
}

/// Ears, horns and antennae on the head, where the layout has them.
fn add_head_extras(b: &mut Builder, head: &Head, layout: &Layout, rng: &mut ChaCha8Rng) {
    let shape = b.shape(head.index);
    let local = |v: Vec3| (head.frame * v).normalize();
    let forward: Vec3 = head.frame.column(1).into();
    if layout.ears {
        let length = uniform(rng, (0.08, 0.13));
        let width = uniform(rng, (0.045, 0.07));
        let thickness = uniform(rng, (0.035, 0.045));
        let boxy = rng.random_bool(0.5);
        for (s, side) in SIDES {
            let dir = local(Vec3::new(s * 0.75, -0.25, 1.0));
            let exit = shape.exit(head.centre, dir);
            let frame = frame_along(dir, forward);
            let half = Vec3::new(width, length, thickness);
            let centre = exit + dir * (0.6 * length);
            let ear = Primitive::solid(boxy, centre, frame, half, thickness * 0.7);
            let joint = Joint::side_hinge(dir, forward, 30f64.to_radians());
            b.push(format!("ear_{side}"), head.index, ear, exit, joint);
        }
    }
    if layout.horns > 0 {
        let radius = uniform(rng, (0.03, 0.045));
        let length = uniform(rng, (0.1, 0.2));
        let horns: &[(Real, &str)] = if layout.horns == 1 {
            &[(0.0, "horn")]
        } else {
            &[(-1.0, "horn_left"), (1.0, "horn_right")]
        };
        for &(s, name) in horns {
            let dir = local(Vec3::new(s * 0.55, 0.4, 1.0));
            let pivot = shape.exit(head.centre, dir) - dir * (0.5 * radius);
            let joint = Joint::side_hinge(dir, forward, 25f64.to_radians());
            b.capsule(
                name.to_owned(),
                head.index,
                pivot,
                dir,
                length,
                radius,
                joint,
            );
        }
    }
    if layout.antennae {
        let radius = uniform(rng, (0.03, 0.036));
        let length = uniform(rng, (0.22, 0.38));
        for (s, side) in SIDES {
            let dir = local(Vec3::new(s * 0.4, 0.9, 0.8));
            let pivot = shape.exit(head.centre, dir) - dir * (0.5 * radius);
            let joint = Joint::ball(dir, forward, [30.0, 10.0, 30.0]);
            let name = format!("antenna_{side}");
            b.capsule(name, head.index, pivot, dir, length, radius, joint);
        }
    }
}

/// A tail of `segments` tapering capsules behind the body (low on the back, upright),
/// curling by the same angle at every joint.
fn add_tail(b: &mut Builder, anchors: &Anchors, segments: usize, rng: &mut ChaCha8Rng) {
    if segments == 0 {
        return;
    }
    let r0 = uniform(rng, (0.05, 0.09)).min(0.7 * anchors.half.x.min(anchors.half.z));
    let total = uniform(rng, (0.35, 0.8));
    let curl = degrees(rng, (-15.0, 25.0));
    let (base, mut dir) = match anchors.plan {
        Plan::Horizontal => (
            Vec3::new(0.0, -1.0, uniform(rng, (-0.1, 0.4))),
            Vec3::new(0.0, -1.0, uniform(rng, (-0.4, 0.6))).normalize(),
        ),
        Plan::Upright => (
            Vec3::new(0.0, -1.0, -0.8),
            Vec3::new(0.0, -1.0, -0.6).normalize(),
        ),
    };
    let exit = b.shape(0).exit(Vec3::zeros(), base);
    let mut pivot = exit - base.normalize() * (0.5 * r0);
    let mut parent = 0;
    for i in 0..segments {
        let joint = match rng.random_range(0..3) {
            0 => Joint::ball(dir, Z, [30.0, 10.0, 30.0]),
            1 => Joint::side_hinge(dir, Z, 40f64.to_radians()),
            _ => Joint::Hinge {
                axis: frame_along(dir, Z).column(2).into(),
                limit: 40f64.to_radians(),
            },
        };
        let radius = r0 * 0.8f64.powi(i as i32);
        let length = total / segments as Real;
        let name = format!("tail{}", i + 1);
        (parent, pivot) = b.capsule(name, parent, pivot, dir, length, radius, joint);
        dir = turned(dir, frame_along(dir, Z).column(0).into(), curl);
    }
}

/// The parts moved up so that the lowest point of their union is on z = 0.
fn stand_on_ground(parts: Vec<Part>) -> Vec<Part> {
    let lowest = parts
        .iter()
        .map(|p| p.shape.bounds().0.z)
        .fold(Real::INFINITY, Real::min);
    let up = Z * -lowest;
    parts
        .into_iter()
        .map(|p| Part {
            shape: p.shape.translated(up),
            pivot: p.pivot + up,
            ..p
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// Meshing and labelling.

/// Polynomial smooth minimum of blend radius `k`.
fn smooth_min(a: Real, b: Real, k: Real) -> Real {
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// Signed distance of the smooth union of `shapes`.
fn union_distance(shapes: &[Primitive], k: Real, p: &Vec3) -> Real {
    shapes
        .iter()
        .map(|s| s.distance(p))
        .reduce(|a, b| smooth_min(a, b, k))
        .expect("a creature has a body")
}

/// The union of `shapes` as one closed surface of about `target` vertices, whether it is
/// edge-manifold (every edge in exactly two triangles), and the shapes as meshed (thin
/// ones thickened to [`THIN_CELLS`]).
fn remesh(shapes: &[Primitive], target: Real) -> (Mesh, bool, Vec<Primitive>) {
    let (lo, hi) = shapes.iter().map(Primitive::bounds).fold(
        (
            Vec3::repeat(Real::INFINITY),
            Vec3::repeat(Real::NEG_INFINITY),
        ),
        |(lo, hi), (a, b)| (lo.inf(&a), hi.sup(&b)),
    );
    let diagonal = (hi - lo).norm();
    // Room for the thickening and the blend at the coarsest spacing tried.
    let margin = 2.0 * diagonal / COARSE_CELLS;
    let (lo, hi) = (lo.add_scalar(-margin), hi.add_scalar(margin));
    let thickened = |h: Real| -> Vec<Primitive> {
        shapes.iter().map(|s| s.thickened(THIN_CELLS * h)).collect()
    };
    let mesh_at = |lo: Vec3, h: Real| {
        let shapes = thickened(h);
        let f = |p: &Vec3| union_distance(&shapes, BLEND, p);
        largest_component(split_sheets(surface_nets(f, lo, hi, h)))
    };
    let mut h = diagonal / COARSE_CELLS;
    let mut mesh = mesh_at(lo, h);
    for _ in 0..SPACING_PASSES {
        let n = mesh.vertices.len() as Real;
        if (n / target - 1.0).abs() <= VERTEX_TOLERANCE {
            break;
        }
        h *= (n / target).sqrt();
        mesh = mesh_at(lo, h);
    }
    let mut spacing = h;
    for attempt in 1..=GRID_RETRIES {
        if is_edge_manifold(&mesh) {
            return (mesh, true, thickened(spacing));
        }
        // NOTE: a shift by an irrational-looking fraction of a cell and a 1 % change of
        // spacing move the grid off the saddle that made the edge ambiguous.
        let a = attempt as Real;
        let shift = Vec3::new(0.31, 0.17, 0.43) * (a * h);
        spacing = h * (1.0 + 0.01 * if attempt % 2 == 0 { a } else { -a });
        mesh = mesh_at(lo - shift, spacing);
    }
    let manifold = is_edge_manifold(&mesh);
    (mesh, manifold, thickened(spacing))
}

/// `mesh` with its sheets pulled apart where surface nets joined them: a grid face whose
/// corners alternate in sign (a crease or a gap finer than the grid) leaves the edge
/// between its two cells in four triangles, and sheets may touch at a vertex.
///
/// Around every edge, the triangles using it one way are paired with those using it the
/// other way, each pair bounding one wedge of solid ([`pair_around_edge`]; an ordinary
/// edge has one pair); the triangle corners at a vertex that are linked through such
/// pairs make one umbrella, and every umbrella after a vertex's first gets its own copy
/// of the vertex (at the same place, appended). A manifold mesh comes back as it was.
/// The result has every edge in exactly two triangles unless an edge is used more often
/// one way than the other (not seen).
fn split_sheets(mesh: Mesh) -> Mesh {
    let triangles = &mesh.triangles;
    let mut uses: Vec<EdgeUse> = Vec::with_capacity(3 * triangles.len());
    for (t, tri) in triangles.iter().enumerate() {
        for k in 0..3 {
            uses.push(((tri[k], tri[(k + 1) % 3]), t));
        }
    }
    let undirected = |u: &EdgeUse| (u.0.0.min(u.0.1), u.0.0.max(u.0.1));
    uses.sort_unstable_by_key(|u| (undirected(u), u.1));
    let corner = |t: usize, v: u32| 3 * t + triangles[t].iter().position(|&x| x == v).unwrap();
    let mut parent: Vec<usize> = (0..3 * triangles.len()).collect();
    fn root(parent: &mut [usize], mut c: usize) -> usize {
        while parent[c] != c {
            parent[c] = parent[parent[c]];
            c = parent[c];
        }
        c
    }
    for group in uses.chunk_by(|x, y| undirected(x) == undirected(y)) {
        for (t1, t2) in pair_around_edge(&mesh, group) {
            let (a, b) = group[0].0;
            for v in [a, b] {
                let (r1, r2) = (
                    root(&mut parent, corner(t1, v)),
                    root(&mut parent, corner(t2, v)),
                );
                parent[r1.max(r2)] = r1.min(r2);
            }
        }
    }
    let mut vertices = mesh.vertices.clone();
    let mut placed = vec![false; mesh.vertices.len()];
    let mut index = vec![u32::MAX; 3 * triangles.len()];
    let mut out = triangles.clone();
    for c in 0..3 * triangles.len() {
        let v = triangles[c / 3][c % 3] as usize;
        let r = root(&mut parent, c);
        if index[r] == u32::MAX {
            index[r] = if !placed[v] {
                placed[v] = true;
                v as u32
            } else {
                vertices.push(mesh.vertices[v]);
                (vertices.len() - 1) as u32
            };
        }
        out[c / 3][c % 3] = index[r];
    }
    Mesh {
        vertices,
        triangles: out,
    }
}

/// One triangle's use of an edge: `((from, to), triangle)`.
type EdgeUse = ((u32, u32), usize);

/// The triangles using the edge of `group` (its uses) paired
/// one way with the other, so that each pair bounds one wedge of solid: seen down the
/// edge from its lower vertex `a` to `b`, an outward-wound triangle using it from `a` has
/// the solid on its clockwise side, up to the next triangle that way, which uses it from
/// `b`. Unbalanced uses, or uses that do not alternate round the edge, are paired in
/// order.
fn pair_around_edge(mesh: &Mesh, group: &[EdgeUse]) -> Vec<(usize, usize)> {
    let forward = |u: &EdgeUse| u.0.0 < u.0.1;
    let (ups, downs): (Vec<&EdgeUse>, Vec<_>) = group.iter().partition(|u| forward(u));
    let in_order = || ups.iter().zip(&downs).map(|(x, y)| (x.1, y.1)).collect();
    if group.len() == 2 || ups.len() != downs.len() {
        return in_order();
    }
    let (a, b) = (
        group[0].0.0.min(group[0].0.1),
        group[0].0.0.max(group[0].0.1),
    );
    let pa = mesh.vertices[a as usize];
    let axis = (mesh.vertices[b as usize] - pa).normalize();
    // The third vertex of triangle `t`, seen down the edge.
    let across = |t: usize| {
        let tri = mesh.triangles[t];
        let c = tri
            .iter()
            .find(|&&v| v != a && v != b)
            .expect("three vertices");
        let w = mesh.vertices[*c as usize] - pa;
        w - axis * w.dot(&axis)
    };
    let u = across(group[0].1).normalize();
    let v = axis.cross(&u);
    let mut around: Vec<(Real, bool, usize)> = group
        .iter()
        .map(|g| {
            let w = across(g.1);
            (w.dot(&v).atan2(w.dot(&u)), forward(g), g.1)
        })
        .collect();
    around.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.2.cmp(&y.2)));
    // Counter-clockwise from a triangle using the edge from `b`.
    let start = around.iter().position(|x| !x.1).expect("balanced");
    let n = around.len();
    let ring: Vec<(bool, usize)> = (0..n)
        .map(|i| around[(start + i) % n])
        .map(|x| (x.1, x.2))
        .collect();
    if ring.chunks(2).all(|p| !p[0].0 && p[1].0) {
        ring.chunks(2).map(|p| (p[1].1, p[0].1)).collect()
    } else {
        in_order()
    }
}

/// The largest connected component of `mesh` (ties: the one with the lowest vertex),
/// reindexed.
fn largest_component(mesh: Mesh) -> Mesh {
    let n = mesh.vertices.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut v: usize) -> usize {
        while parent[v] != v {
            parent[v] = parent[parent[v]];
            v = parent[v];
        }
        v
    }
    for t in &mesh.triangles {
        for (a, b) in [(t[0], t[1]), (t[1], t[2])] {
            let (ra, rb) = (root(&mut parent, a as usize), root(&mut parent, b as usize));
            parent[ra.max(rb)] = ra.min(rb);
        }
    }
    let roots: Vec<usize> = (0..n).map(|v| root(&mut parent, v)).collect();
    let mut size = vec![0usize; n];
    for &r in &roots {
        size[r] += 1;
    }
    let Some(best) = (0..n).max_by_key(|&r| (size[r], std::cmp::Reverse(r))) else {
        return mesh;
    };
    let mut index = vec![u32::MAX; n];
    let mut vertices = Vec::with_capacity(size[best]);
    for v in 0..n {
        if roots[v] == best {
            index[v] = vertices.len() as u32;
            vertices.push(mesh.vertices[v]);
        }
    }
    let triangles = mesh
        .triangles
        .iter()
        .filter(|t| roots[t[0] as usize] == best)
        .map(|t| t.map(|v| index[v as usize]))
        .collect();
    Mesh {
        vertices,
        triangles,
    }
}

/// Every directed edge used once and its reverse once: closed, consistently wound, and
/// no edge shared by four triangles (surface nets' ambiguous faces).
fn is_edge_manifold(mesh: &Mesh) -> bool {
    let mut edges: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
        .collect();
    edges.sort_unstable();
    let unique = edges.windows(2).all(|w| w[0] != w[1]);
    unique
        && edges
            .iter()
            .all(|&(a, b)| edges.binary_search(&(b, a)).is_ok())
}

/// The part (among those `alive`) whose own signed distance at `p` is smallest.
fn nearest_part(shapes: &[Primitive], alive: &[bool], p: &Vec3) -> usize {
    (0..shapes.len())
        .filter(|&i| alive[i])
        .map(|i| (i, shapes[i].distance(p)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("the body is always alive")
        .0
}

/// Which parts keep enough vertices (the body always does), and every vertex's label
/// among those, numbered in order.
fn surviving_parts(shapes: &[Primitive], mesh: &Mesh) -> (Vec<bool>, Vec<usize>) {
    let all = vec![true; shapes.len()];
    let first: Vec<usize> = mesh
        .vertices
        .iter()
        .map(|p| nearest_part(shapes, &all, p))
        .collect();
    let mut counts = vec![0usize; shapes.len()];
    for &l in &first {
        counts[l] += 1;
    }
    let n = mesh.vertices.len() as Real;
    let threshold = MIN_PART_VERTICES.max((MIN_PART_FRACTION * n).ceil() as usize);
    let alive: Vec<bool> = (0..shapes.len())
        .map(|i| i == 0 || counts[i] >= threshold)
        .collect();
    let labels = if alive.iter().all(|&a| a) {
        first
    } else {
        // Dropping parts only moves their vertices to others.
        mesh.vertices
            .iter()
            .map(|p| nearest_part(shapes, &alive, p))
            .collect()
    };
    let mut renumber = vec![usize::MAX; shapes.len()];
    let mut next = 0;
    for i in 0..shapes.len() {
        if alive[i] {
            renumber[i] = next;
            next += 1;
        }
    }
    let labels = labels.into_iter().map(|l| renumber[l]).collect();
    (alive, labels)
}

// ---------------------------------------------------------------------------------------
// Motion.

/// One term `amplitude (sin(omega t + phase) − sin phase)`: zero at t = 0.
#[derive(Debug, Clone, Copy)]
struct Wave {
    amplitude: Real,
    omega: Real,
    phase: Real,
}

/// A joint angle over time: two waves, together never past the limit they were drawn
/// for.
#[derive(Debug, Clone, Copy)]
struct Curve([Wave; 2]);

impl Curve {
    /// Angular frequencies (rad/s) of the slow and the fast wave, before the tempo.
    const OMEGA: [(Real, Real); 2] = [(1.5, 4.0), (3.0, 8.0)];

    /// A curve within ±`limit` (each wave spans at most twice its amplitude).
    fn draw(rng: &mut ChaCha8Rng, limit: Real) -> Self {
        let share = uniform(rng, (0.55, 1.0));
        let shares = [share, 1.0 - share];
        Self(std::array::from_fn(|k| Wave {
            amplitude: 0.5 * limit * shares[k],
            omega: uniform(rng, Self::OMEGA[k]),
            phase: uniform(rng, (0.0, TAU)),
        }))
    }

    fn at(&self, t: Real) -> Real {
        self.0
            .iter()
            .map(|w| w.amplitude * ((w.omega * t + w.phase).sin() - w.phase.sin()))
            .sum()
    }
}

/// The body's own motion: a turn about the vertical through its centre, a drift and a
/// bob.
#[derive(Debug, Clone, Copy)]
struct RootMotion {
    centre: Vec3,
    yaw: Curve,
    /// Horizontal velocity, units per second (before the tempo).
    drift: Vec3,
    bob: Curve,
}

impl RootMotion {
    fn draw(rng: &mut ChaCha8Rng, centre: Vec3) -> Self {
        let yaw_limit = degrees(rng, (10.0, 25.0));
        let yaw = Curve::draw(rng, yaw_limit);
        let heading = uniform(rng, (0.0, TAU));
        let speed = uniform(rng, (0.0, 0.15));
        let bob_limit = uniform(rng, (0.0, 0.04));
        let bob = Curve::draw(rng, bob_limit);
        Self {
            centre,
            yaw,
            drift: Vec3::new(heading.cos(), heading.sin(), 0.0) * speed,
            bob,
        }
    }

    fn at(&self, t: Real) -> RigidTransform {
        let turn = UnitQuaternion::from_axis_angle(&Vec3::z_axis(), self.yaw.at(t));
        let mut pose = rotation_about(turn, &self.centre);
        pose.translation += self.drift * t + Z * self.bob.at(t);
        pose
    }
}

/// A surviving part's joint: its parent among the survivors, how it turns, and its
/// angle curves.
#[derive(Debug, Clone)]
struct JointMotion {
    parent: usize,
    pivot: Vec3,
    joint: Joint,
    curves: [Curve; 3],
    /// The limb it belongs to: its ancestor (or itself) hanging from the body.
    limb: usize,
}

impl JointMotion {
    /// The joint's rotation about its pivot at time `t` (seconds of its own tempo).
    fn at(&self, t: Real) -> RigidTransform {
        let rotation = match self.joint {
            Joint::Hinge { axis, .. } => {
                UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), self.curves[0].at(t))
            }
            Joint::Ball { axes, .. } => {
                let angles = Vec3::from_fn(|i, _| self.curves[i].at(t));
                UnitQuaternion::from_scaled_axis(axes * angles)
            }
        };
        rotation_about(rotation, &self.pivot)
    }
}

/// How fast a creature moves: the peak per-frame step of the whole (a fraction of the
/// diagonal) and, for a fast one, where among its limbs (in `[0, 1)`) the fast limb is
/// picked and that limb's peak step.
#[derive(Debug, Clone, Copy)]
struct Pace {
    slow_step: Real,
    fast: Option<(Real, Real)>,
}

impl Pace {
    fn draw(rng: &mut ChaCha8Rng) -> Self {
        let slow_step = uniform(rng, SLOW_STEP);
        let fast = rng
            .random_bool(FAST_CHANCE)
            .then(|| (rng.random::<Real>(), uniform(rng, FAST_STEP)));
        Self { slow_step, fast }
    }
}

/// The whole creature's motion: the root, the surviving joints (in part order, part 0
/// the body), the tempo and the fast limb's extra tempo.
#[derive(Debug, Clone)]
struct Motion {
    root: RootMotion,
    /// `joints[i - 1]` moves part `i`.
    joints: Vec<JointMotion>,
    pace: Pace,
    /// Multiplies every frequency.
    tempo: Real,
    /// The fast limb (the index of its part hanging from the body) and its extra tempo.
    fast_limb: Option<(usize, Real)>,
}

impl Motion {
    /// The motion of the parts `kept` (indices into `parts`, the body first), with the
    /// curves drawn for every designed part.
    fn new(
        parts: &[Part],
        kept: &[usize],
        curves: Vec<[Curve; 3]>,
        root: RootMotion,
        pace: Pace,
    ) -> Self {
        let mut index = vec![usize::MAX; parts.len()];
        for (new, &old) in kept.iter().enumerate() {
            index[old] = new;
        }
        // The nearest surviving ancestor (the body always survives).
        let surviving_parent = |mut i: usize| loop {
            i = parts[i].parent.expect("only the body has no parent");
            if index[i] != usize::MAX {
                break index[i];
            }
        };
        let mut joints: Vec<JointMotion> = Vec::with_capacity(kept.len());
        for &old in &kept[1..] {
            let parent = surviving_parent(old);
            let limb = if parent == 0 {
                index[old]
            } else {
                joints[parent - 1].limb
            };
            joints.push(JointMotion {
                parent,
                pivot: parts[old].pivot,
                joint: parts[old]
                    .joint
                    .expect("every part but the body has a joint"),
                curves: curves[old],
                limb,
            });
        }
        Self {
            root,
            joints,
            pace,
            tempo: 1.0,
            fast_limb: None,
        }
    }

    /// Every part's transform at time `t` seconds.
    fn pose(&self, t: Real) -> Vec<RigidTransform> {
        let t = t * self.tempo;
        let mut world = Vec::with_capacity(self.joints.len() + 1);
        world.push(self.root.at(t));
        for j in &self.joints {
            let speed = match self.fast_limb {
                Some((limb, extra)) if limb == j.limb => extra,
                _ => 1.0,
            };
            let local = j.at(t * speed);
            world.push(world[j.parent].compose(&local));
        }
        world
    }

    /// `[frame][part]` transforms over `frames` frames; frame 0 exactly the identity.
    fn transforms(&self, frames: usize) -> Vec<Vec<RigidTransform>> {
        let parts = self.joints.len() + 1;
        (0..frames)
            .map(|f| match f {
                0 => vec![RigidTransform::identity(); parts],
                _ => self.pose(f as Real / FPS),
            })
            .collect()
    }

    /// Scales the tempo to the slow step, then (fast creatures) the fast limb's tempo to
    /// the fast step; returns the transforms over `frames` frames.
    fn fit_tempo(
        &mut self,
        mesh: &Mesh,
        labels: &[usize],
        frames: usize,
    ) -> Vec<Vec<RigidTransform>> {
        if frames < 2 || self.joints.is_empty() {
            return self.transforms(frames);
        }
        let diagonal = mesh.bbox().diagonal();
        let step = |m: &Motion| peak_step(&mesh.vertices, labels, &m.transforms(frames)) / diagonal;
        self.tempo = fit_multiplier(self.pace.slow_step, |tempo| {
            self.tempo = tempo;
            step(self)
        });
        if let Some((pick, fast_step)) = self.pace.fast {
            let mut limbs: Vec<usize> = self.joints.iter().map(|j| j.limb).collect();
            limbs.sort_unstable();
            limbs.dedup();
            let limb = limbs[((pick * limbs.len() as Real) as usize).min(limbs.len() - 1)];
            let extra = fit_multiplier(fast_step, |extra| {
                self.fast_limb = Some((limb, extra));
                step(self)
            });
            self.fast_limb = Some((limb, extra));
        }
        self.transforms(frames)
    }
}

/// The multiplier `m` at which `step(m)` meets `target` (within [`TEMPO_TOLERANCE`]), by
/// rescaling: steps grow about linearly with the tempo.
fn fit_multiplier(target: Real, mut step: impl FnMut(Real) -> Real) -> Real {
    let mut m = 1.0;
    for _ in 0..TEMPO_ITERATIONS {
        let s = step(m);
        if s <= 0.0 || (s / target - 1.0).abs() < TEMPO_TOLERANCE {
            break;
        }
        m *= (target / s).clamp(0.25, 4.0);
    }
    m
}

/// The largest distance any vertex moves between consecutive frames.
fn peak_step(vertices: &[Vec3], labels: &[usize], transforms: &[Vec<RigidTransform>]) -> Real {
    transforms
        .windows(2)
        .map(|w| {
            vertices
                .iter()
                .zip(labels)
                .map(|(x, &k)| (w[1][k].apply(x) - w[0][k].apply(x)).norm())
                .fold(0.0, Real::max)
        })
        .fold(0.0, Real::max)
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::synth::test_support::closed_oriented_volume;

    /// Observations small enough not to matter.
    fn small() -> SynthOptions {
        SynthOptions {
            points_per_frame: Some(200),
            ..Default::default()
        }
    }

    fn seed(seed: u64) -> CreatureOptions {
        CreatureOptions {
            seed,
            ..Default::default()
        }
    }

    /// Seeds 0..12 at the default size, shared by the tests.
    fn population() -> &'static [SynthSequence] {
        static POPULATION: OnceLock<Vec<SynthSequence>> = OnceLock::new();
        POPULATION.get_or_init(|| (0..12).map(|s| creature(&seed(s), &small())).collect())
    }

    /// Number of connected components (over triangle edges) and whether they cover
    /// every vertex.
    fn components(mesh: &Mesh) -> (usize, bool) {
        let n = mesh.vertices.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn root(parent: &mut [usize], mut v: usize) -> usize {
            while parent[v] != v {
                parent[v] = parent[parent[v]];
                v = parent[v];
            }
            v
        }
        let mut used = vec![false; n];
        for t in &mesh.triangles {
            for k in 0..3 {
                used[t[k] as usize] = true;
                let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                parent[ra] = rb;
            }
        }
        let count = (0..n).filter(|&v| root(&mut parent, v) == v).count();
        (count, used.iter().all(|&u| u))
    }

    /// The largest distance a vertex moves between consecutive frames, over the diagonal.
    fn max_step(s: &SynthSequence) -> Real {
        let diagonal = s.mesh.bbox().diagonal();
        peak_step(&s.mesh.vertices, &s.truth.labels, &s.truth.transforms) / diagonal
    }

    #[test]
    fn every_creature_is_one_closed_connected_outward_surface() {
        for s in population() {
            let volume = closed_oriented_volume(&s.mesh.vertices, &s.mesh.triangles);
            assert!(volume > 0.0, "{}: volume {volume}", s.name);
            assert_eq!(components(&s.mesh), (1, true), "{}", s.name);
        }
    }

    #[test]
    fn labels_cover_every_vertex_and_every_part_has_vertices() {
        for s in population() {
            let t = &s.truth;
            let n = s.mesh.vertices.len();
            assert_eq!(t.labels.len(), n);
            assert_eq!(t.part_names.len(), t.part_count);
            assert_eq!(t.part_names[0], "body");
            let mut counts = vec![0usize; t.part_count];
            for &l in &t.labels {
                counts[l] += 1;
            }
            let least = MIN_PART_VERTICES.max((MIN_PART_FRACTION * n as Real).ceil() as usize);
            assert!(
                counts.iter().all(|&c| c >= least),
                "{}: {:?} {counts:?}",
                s.name,
                t.part_names
            );
            let mut names = t.part_names.clone();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), t.part_count, "{}: names repeat", s.name);
            assert!(s.frames.iter().all(|f| f.points.len() == 200));
        }
    }

    #[test]
    fn every_part_moves_rigidly_and_frame_zero_is_the_reference() {
        for s in population() {
            let t = &s.truth;
            assert_eq!(t.positions.len(), 60);
            assert_eq!(t.positions[0], s.mesh.vertices);
            assert!(
                t.transforms[0]
                    .iter()
                    .all(|x| *x == RigidTransform::identity())
            );
            for (f, pose) in t.positions.iter().enumerate() {
                for (v, p) in pose.iter().enumerate() {
                    let x = t.transforms[f][t.labels[v]].apply(&s.mesh.vertices[v]);
                    assert!((p - x).norm() < 1e-9, "{}: frame {f} vertex {v}", s.name);
                }
            }
            // Distances between a few vertices of each part are kept.
            for part in 0..t.part_count {
                let members: Vec<usize> = (0..t.labels.len())
                    .filter(|&v| t.labels[v] == part)
                    .collect();
                let pairs = [
                    (0, members.len() - 1),
                    (members.len() / 3, members.len() / 2),
                ];
                for (a, b) in pairs.map(|(i, j)| (members[i], members[j])) {
                    let d0 = (t.positions[0][a] - t.positions[0][b]).norm();
                    for pose in &t.positions {
                        assert!(((pose[a] - pose[b]).norm() - d0).abs() < 1e-9);
                    }
                }
            }
        }
    }

    #[test]
    fn same_seed_same_creature_other_seeds_differ() {
        let a = creature(&seed(3), &small());
        assert_eq!(a, population()[3]);
        assert_eq!(a.name, "creature-3");
        let meshes: Vec<&Mesh> = population().iter().map(|s| &s.mesh).collect();
        for (i, m) in meshes.iter().enumerate() {
            assert!(meshes[i + 1..].iter().all(|n| n != m), "seed {i} repeats");
        }
        let other = creature(&seed(3), &SynthOptions { seed: 1, ..small() });
        assert_eq!(other.mesh, a.mesh);
        assert_eq!(other.truth.labels, a.truth.labels);
        assert_eq!(other.truth.positions, a.truth.positions);
        assert_ne!(other.frames, a.frames);
    }

    #[test]
    fn part_counts_vary_within_bounds() {
        let counts: Vec<usize> = (0..40)
            .map(|s| {
                let shape = CreatureOptions {
                    frames: 2,
                    ..seed(s)
                };
                creature(&shape, &small()).truth.part_count
            })
            .collect();
        assert!(
            counts.iter().all(|c| (MIN_PARTS..=MAX_PARTS).contains(c)),
            "{counts:?}"
        );
        let (least, most) = (counts.iter().min(), counts.iter().max());
        assert!(least <= Some(&4) && most >= Some(&14), "{counts:?}");
    }

    #[test]
    fn vertex_count_meets_the_target() {
        for (s, target) in [(5, 1500), (7, 10_000)] {
            let shape = CreatureOptions {
                vertices: target,
                frames: 2,
                ..seed(s)
            };
            let n = creature(&shape, &small()).mesh.vertices.len();
            let ratio = n as Real / target as Real;
            assert!((0.75..=1.25).contains(&ratio), "seed {s}: {n} for {target}");
        }
        for s in population() {
            let ratio = s.mesh.vertices.len() as Real / 2000.0;
            assert!((0.75..=1.25).contains(&ratio), "{}", s.name);
        }
    }

    #[test]
    fn some_creatures_are_fast_and_some_slow() {
        let steps: Vec<Real> = population().iter().map(max_step).collect();
        assert!(steps.iter().any(|&s| s > 0.03), "{steps:?}");
        assert!(steps.iter().any(|&s| s < 0.025), "{steps:?}");
        assert!(steps.iter().all(|&s| s < 0.09), "{steps:?}");
    }

    #[test]
    fn options_default_and_round_trip_through_json() {
        let o: CreatureOptions = serde_json::from_str(r#"{"seed":4}"#).unwrap();
        assert_eq!(o, seed(4));
        assert_eq!((o.vertices, o.frames), (2000, 60));
        let back: CreatureOptions =
            serde_json::from_str(&serde_json::to_string(&o).unwrap()).unwrap();
        assert_eq!(back, o);
    }

    #[test]
    fn split_sheets_parts_two_solids_that_share_an_edge() {
        // Two tetrahedra on opposite sides of the x axis, sharing the edge 0-1.
        let vertices = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(0.0, 0.0, -1.0),
        ];
        let tetra =
            |[p0, p1, p2, p3]: [u32; 4]| [[p0, p2, p1], [p0, p1, p3], [p0, p3, p2], [p1, p2, p3]];
        let triangles = [tetra([0, 1, 2, 3]), tetra([0, 1, 4, 5])].concat();
        let mesh = Mesh {
            vertices,
            triangles,
        };
        assert!(!is_edge_manifold(&mesh));
        let split = split_sheets(mesh.clone());
        assert!(is_edge_manifold(&split));
        assert_eq!(split.vertices.len(), 8);
        assert_eq!(split.vertices[..6], mesh.vertices[..]);
        let volume = closed_oriented_volume(&split.vertices, &split.triangles);
        assert!((volume - 2.0 / 6.0).abs() < 1e-12, "{volume}");
        // A manifold mesh is left as it is.
        let one = Mesh {
            vertices: mesh.vertices[..4].to_vec(),
            triangles: mesh.triangles[..4].to_vec(),
        };
        assert_eq!(split_sheets(one.clone()), one);
    }

    #[test]
    fn tempo_is_fitted_to_the_step() {
        assert!((fit_multiplier(0.02, |m| 0.005 * m) - 4.0).abs() < 1e-9);
        let m = fit_multiplier(0.05, |m| 0.01 * m.powf(1.2));
        assert!((0.01 * m.powf(1.2) / 0.05 - 1.0).abs() < TEMPO_TOLERANCE);
    }
}
