//! Remeshing an implicit surface: the arm and the creatures are unions of simple solids,
//! turned into one closed surface by [`surface_nets`].

use crate::geometry::{Mesh, Real, Vec3};

/// Surface nets: the zero level set of `f` over the box `[lo, hi]` (padded by two cells),
/// on a grid of spacing `h`. One vertex per grid cell the surface crosses (the mean of
/// its edges' crossings), one quad per grid edge it crosses (the four cells around the
/// edge), wound so that the normals point to where `f > 0`. The grid is offset by a
/// fraction of a cell so that no grid point lies exactly on a box face.
pub(crate) fn surface_nets(f: impl Fn(&Vec3) -> Real, lo: Vec3, hi: Vec3, h: Real) -> Mesh {
    let origin = lo - Vec3::repeat(2.0 * h + 0.37 * h);
    let dims: [usize; 3] = std::array::from_fn(|a| ((hi[a] - origin[a]) / h).ceil() as usize + 3);
    let point =
        |i: usize, j: usize, k: usize| origin + h * Vec3::new(i as Real, j as Real, k as Real);
    let at = |i: usize, j: usize, k: usize| (k * dims[1] + j) * dims[0] + i;
    let mut value = vec![0.0; dims[0] * dims[1] * dims[2]];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                value[at(i, j, k)] = f(&point(i, j, k));
            }
        }
    }

    // One vertex per crossed cell; cell (i, j, k) spans grid points i..=i+1 on each axis.
    const CORNERS: [[usize; 3]; 8] = [
        [0, 0, 0],
        [1, 0, 0],
        [0, 1, 0],
        [1, 1, 0],
        [0, 0, 1],
        [1, 0, 1],
        [0, 1, 1],
        [1, 1, 1],
    ];
    let mut vertices = Vec::new();
    let mut cell_vertex = vec![u32::MAX; value.len()];
    for k in 0..dims[2] - 1 {
        for j in 0..dims[1] - 1 {
            for i in 0..dims[0] - 1 {
                let corner = |c: [usize; 3]| (i + c[0], j + c[1], k + c[2]);
                let mut sum = Vec3::zeros();
                let mut crossings = 0;
                for (a, ca) in CORNERS.iter().enumerate() {
                    for cb in &CORNERS[a + 1..] {
                        // Cube edges: corners differing in exactly one coordinate.
                        if (0..3).filter(|d| ca[*d] != cb[*d]).count() != 1 {
                            continue;
                        }
                        let (pa, pb) = (corner(*ca), corner(*cb));
                        let (va, vb) = (value[at(pa.0, pa.1, pa.2)], value[at(pb.0, pb.1, pb.2)]);
                        if (va < 0.0) != (vb < 0.0) {
                            let s = va / (va - vb);
                            let (xa, xb) = (point(pa.0, pa.1, pa.2), point(pb.0, pb.1, pb.2));
                            sum += xa + s * (xb - xa);
                            crossings += 1;
                        }
                    }
                }
                if crossings > 0 {
                    cell_vertex[at(i, j, k)] = vertices.len() as u32;
                    vertices.push(sum / crossings as Real);
                }
            }
        }
    }

    // One quad per crossed grid edge, from the four cells around it.
    let mut triangles = Vec::new();
    for k in 1..dims[2] - 1 {
        for j in 1..dims[1] - 1 {
            for i in 1..dims[0] - 1 {
                let p = [i, j, k];
                let inside = value[at(i, j, k)] < 0.0;
                for a in 0..3 {
                    let mut q = p;
                    q[a] += 1;
                    if (value[at(q[0], q[1], q[2])] < 0.0) == inside {
                        continue;
                    }
                    // (b, c) follow a cyclically, so that b × c = a: the cells in this
                    // order turn counter-clockwise seen from +a.
                    let (b, c) = ((a + 1) % 3, (a + 2) % 3);
                    let cell = |db: usize, dc: usize| {
                        let mut r = p;
                        r[b] -= 1 - db;
                        r[c] -= 1 - dc;
                        cell_vertex[at(r[0], r[1], r[2])]
                    };
                    let mut quad = [cell(0, 0), cell(1, 0), cell(1, 1), cell(0, 1)];
                    if !inside {
                        quad.reverse();
                    }
                    // Split along the shorter diagonal.
                    let x = |v: u32| vertices[v as usize];
                    let [q0, q1, q2, q3] = quad;
                    if (x(q0) - x(q2)).norm_squared() <= (x(q1) - x(q3)).norm_squared() {
                        triangles.push([q0, q1, q2]);
                        triangles.push([q0, q2, q3]);
                    } else {
                        triangles.push([q0, q1, q3]);
                        triangles.push([q1, q2, q3]);
                    }
                }
            }
        }
    }
    Mesh {
        vertices,
        triangles,
    }
}
