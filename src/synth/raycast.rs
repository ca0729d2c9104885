//! Ray casting against a triangle mesh, for the `cameras` capture: which surface point a
//! virtual depth sensor sees.
//!
//! A [`Bvh`] (a bounding-volume hierarchy over the triangles, split at the median of the
//! longest axis) answers [`Bvh::occluded`]: does any triangle but one cross the segment
//! between two points? Triangle tests are Möller–Trumbore's. [`occluded_brute_force`]
//! answers the same question by testing every triangle; the tests check one against the
//! other.

use crate::geometry::{Aabb, Real, Vec3};

/// Triangles per leaf: below this a node is not split further.
const LEAF_SIZE: usize = 4;

/// Fraction of the segment at either end where a crossing does not count, so that the
/// triangles around the sampled point (and the sensor's own position) never occlude it.
const END_MARGIN: Real = 1e-7;

/// A bounding-volume hierarchy over a mesh's triangles.
#[derive(Debug, Clone)]
pub struct Bvh {
    /// The triangles' corner positions, in the order of `order`.
    corners: Vec<[Vec3; 3]>,
    /// The original index of every triangle in `corners`.
    order: Vec<u32>,
    nodes: Vec<Node>,
}

#[derive(Debug, Clone)]
struct Node {
    bounds: Aabb,
    /// Leaf: `corners[start..start + count]`; inner node: children at `start` and
    /// `start + 1` in `nodes`, `count == 0`.
    start: usize,
    count: usize,
}

impl Bvh {
    /// Builds the hierarchy over `triangles` (indices into `positions`).
    pub fn new(positions: &[Vec3], triangles: &[[u32; 3]]) -> Self {
        let mut items: Vec<(u32, [Vec3; 3])> = triangles
            .iter()
            .enumerate()
            .map(|(i, t)| (i as u32, t.map(|v| positions[v as usize])))
            .collect();
        let mut nodes = vec![Node {
            bounds: Aabb::empty(),
            start: 0,
            count: items.len(),
        }];
        let mut stack = vec![0];
        while let Some(n) = stack.pop() {
            let (start, count) = (nodes[n].start, nodes[n].count);
            let slice = &mut items[start..start + count];
            let bounds = slice
                .iter()
                .fold(Aabb::empty(), |b, (_, c)| b.union(&Aabb::from_points(c)));
            nodes[n].bounds = bounds;
            if count <= LEAF_SIZE {
                continue;
            }
            let extent = bounds.extent();
            let axis = (0..3)
                .max_by(|&a, &b| extent[a].total_cmp(&extent[b]))
                .expect("three axes");
            let centroid = |c: &[Vec3; 3]| c[0][axis] + c[1][axis] + c[2][axis];
            let half = count / 2;
            slice.select_nth_unstable_by(half, |a, b| centroid(&a.1).total_cmp(&centroid(&b.1)));
            let child = nodes.len();
            nodes.push(Node {
                bounds: Aabb::empty(),
                start,
                count: half,
            });
            nodes.push(Node {
                bounds: Aabb::empty(),
                start: start + half,
                count: count - half,
            });
            nodes[n].start = child;
            nodes[n].count = 0;
            stack.extend([child, child + 1]);
        }
        let (order, corners) = items.into_iter().unzip();
        Self {
            corners,
            order,
            nodes,
        }
    }

    /// Does a triangle other than `skip` cross the open segment from `from` to `to`
    /// (leaving out [`END_MARGIN`] of it at either end)?
    pub fn occluded(&self, from: &Vec3, to: &Vec3, skip: Option<u32>) -> bool {
        let dir = to - from;
        let inv = dir.map(|d| 1.0 / d);
        let mut stack = vec![0];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            if !slab_hit(&node.bounds, from, &inv) {
                continue;
            }
            if node.count == 0 {
                stack.extend([node.start, node.start + 1]);
                continue;
            }
            for i in node.start..node.start + node.count {
                if Some(self.order[i]) != skip && crosses(&self.corners[i], from, &dir) {
                    return true;
                }
            }
        }
        false
    }
}

/// [`Bvh::occluded`] by testing every triangle: the reference the hierarchy is checked
/// against.
#[cfg(test)]
pub fn occluded_brute_force(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    from: &Vec3,
    to: &Vec3,
    skip: Option<u32>,
) -> bool {
    let dir = to - from;
    triangles.iter().enumerate().any(|(i, t)| {
        Some(i as u32) != skip && crosses(&t.map(|v| positions[v as usize]), from, &dir)
    })
}

/// Does the segment `from + s * dir`, `s` in `(END_MARGIN, 1 - END_MARGIN)`, cross the
/// triangle (Möller–Trumbore; a segment in the triangle's plane does not)?
fn crosses(corners: &[Vec3; 3], from: &Vec3, dir: &Vec3) -> bool {
    let [a, b, c] = corners;
    let (e1, e2) = (b - a, c - a);
    let p = dir.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-300 {
        return false;
    }
    let inv = 1.0 / det;
    let s = from - a;
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let q = s.cross(&e1);
    let v = dir.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return false;
    }
    let t = e2.dot(&q) * inv;
    t > END_MARGIN && t < 1.0 - END_MARGIN
}

/// Does the segment `from + s * dir`, `s` in `[0, 1]`, touch the box? (`inv` = 1 / dir,
/// per axis; infinite where the segment is parallel to an axis plane.)
fn slab_hit(bounds: &Aabb, from: &Vec3, inv: &Vec3) -> bool {
    let (mut lo, mut hi): (Real, Real) = (0.0, 1.0);
    for a in 0..3 {
        let t0 = (bounds.min[a] - from[a]) * inv[a];
        let t1 = (bounds.max[a] - from[a]) * inv[a];
        let (near, far) = if t0 <= t1 { (t0, t1) } else { (t1, t0) };
        // NaN (0 × ∞: the segment lies in a slab's plane) keeps the bound as it was.
        if near > lo {
            lo = near;
        }
        if far < hi {
            hi = far;
        }
        if lo > hi {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthOptions, arm};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn hierarchy_agrees_with_every_triangle_tested() {
        // The arm bent in a late frame: concave, thin plates, parts in front of others.
        let s = arm(&SynthOptions {
            points_per_frame: Some(10),
            ..SynthOptions::default()
        });
        let pose = &s.truth.positions[70];
        let tris = &s.mesh.triangles;
        let bvh = Bvh::new(pose, tris);
        let bounds = Aabb::from_points(pose).expanded(0.3);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut in_box = || {
            bounds.min
                + bounds.extent().component_mul(&Vec3::new(
                    rng.random(),
                    rng.random(),
                    rng.random(),
                ))
        };
        let (mut blocked, mut clear) = (0, 0);
        for i in 0..3000 {
            let from = in_box();
            // Half the segments end on a vertex, skipping one of its triangles, as the
            // cameras capture asks.
            let (to, skip) = if i % 2 == 0 {
                let t = (i / 2) % tris.len();
                (pose[tris[t][0] as usize], Some(t as u32))
            } else {
                (in_box(), None)
            };
            let expected = occluded_brute_force(pose, tris, &from, &to, skip);
            assert_eq!(bvh.occluded(&from, &to, skip), expected, "segment {i}");
            if expected {
                blocked += 1;
            } else {
                clear += 1;
            }
        }
        assert!(
            blocked > 300 && clear > 300,
            "{blocked} blocked, {clear} clear"
        );
    }

    #[test]
    fn a_triangle_between_the_ends_occludes_and_its_own_does_not() {
        let pos = [
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
        ];
        let tris = [[0, 1, 2]];
        let bvh = Bvh::new(&pos, &tris);
        let (above, below) = (Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 0.0, -1.0));
        assert!(bvh.occluded(&above, &below, None));
        assert!(!bvh.occluded(&above, &below, Some(0)));
        // A segment ending on the triangle is not crossed by it.
        assert!(!bvh.occluded(&above, &Vec3::zeros(), None));
        // Beside it.
        assert!(!bvh.occluded(&Vec3::new(3.0, 0.0, 1.0), &Vec3::new(3.0, 0.0, -1.0), None));
    }
}
