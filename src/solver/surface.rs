//! The observation model for surface samples: the mixture's points are the reference
//! vertices plus points spread over the triangles, so that a point sampled anywhere on
//! the surface has a mixture point near it.
//!
//! The paper's model says every observation is a noisy copy of a vertex. A sensor samples
//! the surface instead, and on a coarse mesh (game assets: the Fox's triangles span a
//! tenth of its size) a sample lies up to half an edge from every vertex: σ absorbs the
//! gap, each point's matches spread along the surface and parts slide along it. Every
//! triangle is therefore cut in two at the middle of its longest edge until no edge is
//! longer than `spacing` (a sliver gets points along its length only), each new point a
//! fixed mix of its triangle's corners. A rigid motion moves such a point exactly
//! as it moves the corners, so the whole solver runs unchanged on the refined mesh and
//! every stage (the window's EM, the start of a frame, the motion evidence, the passes
//! over the history, the final judging) matches points to the surface alike. The
//! original vertices come first and keep their indices: the output is theirs.

use std::collections::HashMap;

use crate::geometry::{Real, Vec3};

/// The deepest a triangle is cut, whatever its size: a guard against a single huge
/// triangle turning into millions of points (2^16 pieces at most).
const MAX_DEPTH: u32 = 16;

/// A mesh refined for surface samples.
#[derive(Debug, Clone)]
pub(crate) struct Refined {
    /// The original vertices, then the new points.
    pub vertices: Vec<Vec3>,
    /// The refined triangles, counter-clockwise as their parents.
    pub triangles: Vec<[u32; 3]>,
    /// For every point, the original vertex nearest to it in its triangle (itself for an
    /// original vertex): how a match to a new point is reported.
    pub parent: Vec<u32>,
}

/// Refines `triangles` over `x` by longest-edge bisection until no edge is longer than
/// `spacing` (absolute units). `None` when nothing needs cutting.
///
/// The middle of an edge shared by two triangles (by index, or by equal coordinates, as
/// in a triangle soup or at glTF seams) is one point when both cut it.
pub(crate) fn refine(x: &[Vec3], triangles: &[[u32; 3]], spacing: Real) -> Option<Refined> {
    if !(spacing > 0.0) {
        return None;
    }
    let long = |t: &[u32; 3]| {
        let [a, b, c] = t.map(|i| x[i as usize]);
        let area = (b - a).cross(&(c - a)).norm();
        area > 0.0 && (b - a).norm().max((c - b).norm()).max((a - c).norm()) > spacing
    };
    if !triangles.iter().any(long) {
        return None;
    }
    let (node, _) = super::state::weld(x);
    let mut r = Refiner {
        spacing,
        vertices: x.to_vec(),
        parent: (0..x.len() as u32).collect(),
        name: node,
        middles: HashMap::new(),
        triangles: Vec::with_capacity(triangles.len() * 4),
    };
    for t in triangles {
        if long(t) {
            r.cut(*t, *t, 0);
        } else {
            r.triangles.push(*t);
        }
    }
    Some(Refined {
        vertices: r.vertices,
        triangles: r.triangles,
        parent: r.parent,
    })
}

struct Refiner {
    spacing: Real,
    vertices: Vec<Vec3>,
    parent: Vec<u32>,
    /// Every point's name for sharing middles: a welded node for an original vertex,
    /// `u32::MAX − index` for a new point.
    name: Vec<u32>,
    middles: HashMap<(u32, u32), u32>,
    triangles: Vec<[u32; 3]>,
}

impl Refiner {
    /// Cuts `t` (a piece of original triangle `corners`) at the middle of its longest
    /// edge, and each half again, until every edge is at most the spacing.
    fn cut(&mut self, t: [u32; 3], corners: [u32; 3], depth: u32) {
        let p = t.map(|i| self.vertices[i as usize]);
        let len = [
            (p[1] - p[0]).norm(),
            (p[2] - p[1]).norm(),
            (p[0] - p[2]).norm(),
        ];
        let e = (0..3)
            .max_by(|&a, &b| len[a].total_cmp(&len[b]).then(b.cmp(&a)))
            .expect("three edges");
        if len[e] <= self.spacing || depth >= MAX_DEPTH {
            self.triangles.push(t);
            return;
        }
        // Edge e runs from corner e to corner e + 1; corner e + 2 is opposite.
        let (a, b, c) = (t[e], t[(e + 1) % 3], t[(e + 2) % 3]);
        let m = self.middle(a, b, corners);
        self.cut([a, m, c], corners, depth + 1);
        self.cut([m, b, c], corners, depth + 1);
    }

    /// The middle of edge (a, b), made once per edge; its parent is the corner of the
    /// original triangle nearest to it.
    fn middle(&mut self, a: u32, b: u32, corners: [u32; 3]) -> u32 {
        let (na, nb) = (self.name[a as usize], self.name[b as usize]);
        let key = (na.min(nb), na.max(nb));
        if let Some(&m) = self.middles.get(&key) {
            return m;
        }
        let p = (self.vertices[a as usize] + self.vertices[b as usize]) * 0.5;
        let nearest = corners
            .into_iter()
            .min_by(|&u, &v| {
                let du = (self.vertices[u as usize] - p).norm_squared();
                let dv = (self.vertices[v as usize] - p).norm_squared();
                du.total_cmp(&dv).then(u.cmp(&v))
            })
            .expect("three corners");
        let m = self.vertices.len() as u32;
        self.vertices.push(p);
        self.parent.push(nearest);
        self.name.push(u32::MAX - m);
        self.middles.insert(key, m);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let x = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
        ];
        (x, vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn short_edges_are_left_alone() {
        let (x, t) = square();
        assert!(refine(&x, &t, 2.0).is_none());
        assert!(refine(&x, &t, 0.0).is_none());
    }

    #[test]
    fn a_refined_square_keeps_its_vertices_area_and_orientation() {
        let (x, t) = square();
        let r = refine(&x, &t, 0.5).expect("refined");
        assert_eq!(&r.vertices[..4], &x[..]);
        // Each half of the square: hypotenuse √2, then 1, √2/2, 1/2: 2³ pieces.
        assert_eq!(r.triangles.len(), 16);
        let mut area = 0.0;
        for tri in &r.triangles {
            let [a, b, c] = tri.map(|i| r.vertices[i as usize]);
            let n = (b - a).cross(&(c - a));
            assert!(n.z > 0.0, "every piece faces +z as its parent");
            area += n.norm() / 2.0;
            for (p, q) in [(a, b), (b, c), (c, a)] {
                assert!((q - p).norm() <= 0.5 + 1e-12);
            }
        }
        assert!((area - 1.0).abs() < 1e-12);
        for (v, p) in r.vertices.iter().enumerate() {
            let parent = x[r.parent[v] as usize];
            let nearest = x
                .iter()
                .map(|c| (c - p).norm())
                .fold(Real::INFINITY, Real::min);
            assert!((parent - p).norm() <= nearest + 1e-12, "point {v}");
        }
        // No two points at one place: the diagonal's middles are shared.
        for (i, p) in r.vertices.iter().enumerate() {
            assert!(
                r.vertices[..i].iter().all(|q| (q - p).norm() > 1e-9),
                "point {i}"
            );
        }
    }

    #[test]
    fn a_triangle_soup_shares_the_middles_of_edges_at_equal_positions() {
        let (x, t) = square();
        let indexed = refine(&x, &t, 0.5).expect("refined");
        let soup: Vec<Vec3> = [0, 1, 2, 0, 2, 3].iter().map(|&i| x[i]).collect();
        let r = refine(&soup, &[[0, 1, 2], [3, 4, 5]], 0.5).expect("refined");
        // The soup's two extra copies of the diagonal's ends, and no more.
        assert_eq!(r.vertices.len(), indexed.vertices.len() + 2);
    }
}
