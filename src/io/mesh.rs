//! glTF 2.0 reference meshes.
//!
//! [`read_mesh`] reads a `.glb`, or a `.gltf` whose buffers are embedded as base64 `data:`
//! URIs, from bytes. It takes every triangle primitive of the default scene (the first
//! scene if none is marked default; every mesh, untransformed, if the file has no scene)
//! and places it in the scene's world frame:
//!
//! - an unskinned primitive by its node's world transform;
//! - a skinned primitive in its bind pose, `G_meshnode · POSITION` (for a well-formed skin
//!   this is also what linear blend skinning gives with every joint at `G_meshnode ·
//!   IBM⁻¹`); unskinned meshes hanging under a joint follow that joint's bind placement.
//!
//! **Vertex order is a contract**: vertex `i` of every result is the `i`-th POSITION of the
//! primitives taken in document order — meshes by index, then each mesh's instances (the
//! scene's nodes that use it, by node index), then its primitives in order. Points and lines
//! are skipped; triangle strips and fans become triangles; indices may be u8, u16 or u32
//! or absent. A node whose world transform mirrors (negative determinant) has its
//! triangles' winding reversed so that outward stays outward.
//!
//! Refused, with the mesh, primitive and accessor named: no triangle primitive; a missing
//! or non-float POSITION; non-finite coordinates; indices out of range; a zero-volume
//! bounding box (every vertex on a point or a line; a flat mesh is accepted); required extensions that change geometry (Draco, meshopt, quantisation);
//! more vertices than [`Limits::max_vertices`]; external URIs.

use std::collections::BTreeMap;

use gltf::mesh::Mode;
use gltf::{Document, Semantic};
use nalgebra::{Matrix4, Point3};

use crate::geometry::{Mesh, Vec3};
use crate::io::accessor::{self, Loaded};
use crate::io::{InputError, Limits};

/// Reads a reference mesh from a `.glb` or a `.gltf` with embedded buffers (see the
/// module documentation for what is taken, in which order, and what is refused).
pub fn read_mesh(bytes: &[u8], limits: &Limits) -> Result<Mesh, InputError> {
    let loaded = accessor::load(bytes)?;
    let geometry = gather(&loaded, limits, false)?;
    let scene = crate::io::pose::SceneGraph::new(&loaded)?;
    let mesh = geometry.bind_pose(&scene);
    check_extent(&mesh)?;
    Ok(mesh)
}

/// Refuses a mesh whose bounding box is degenerate: a point or a line (fewer than two
/// extents above 1e-9 of the diagonal). A flat mesh (a sheet, a planar strip such as
/// Khronos' SimpleSkin) is accepted: it has a zero-volume box but rigid parts all the same,
/// and the solver's covariance ridge keeps its Gaussians proper.
pub(crate) fn check_extent(mesh: &Mesh) -> Result<(), InputError> {
    let bbox = mesh.bbox();
    let e = bbox.extent();
    let diagonal = bbox.diagonal();
    let spread = e.iter().filter(|&&x| x > 1e-9 * diagonal).count();
    if !(diagonal > 0.0) || spread < 2 {
        return Err(InputError::whole(format!(
            "the mesh's bounding box is degenerate (extent {:.3e} × {:.3e} × {:.3e}): all its vertices lie on a point or a line",
            e.x, e.y, e.z
        )));
    }
    Ok(())
}

/// One use of a mesh primitive: where its vertices went and how they move.
#[derive(Debug, Clone)]
pub(crate) struct Instance {
    /// The node that places it (`None`: the file has no scene; identity).
    pub node: Option<usize>,
    /// The skin that deforms it, if skinned.
    pub skin: Option<usize>,
    /// First vertex in the gathered vertex array, and how many.
    pub first: usize,
    pub count: usize,
    /// First triangle in the gathered triangle array, and how many.
    pub first_triangle: usize,
    pub triangle_count: usize,
}

/// Every triangle primitive of the scene, in the contract's order, with the data needed
/// to place and pose it.
#[derive(Debug, Clone)]
pub(crate) struct Geometry {
    /// POSITION as stored, per gathered vertex (mesh space).
    pub local: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub instances: Vec<Instance>,
    /// Per vertex of skinned instances: (joint slot in its skin, weight) with weights
    /// renormalised to sum to 1; empty for unskinned vertices and when not asked for.
    pub influences: Vec<Vec<(u32, f64)>>,
}

impl Geometry {
    /// The mesh in its bind pose (see the module documentation).
    pub(crate) fn bind_pose(&self, scene: &crate::io::pose::SceneGraph) -> Mesh {
        let mut vertices = Vec::with_capacity(self.local.len());
        let mut triangles = self.triangles.clone();
        for inst in &self.instances {
            let m = match inst.node {
                None => Matrix4::identity(),
                Some(n) if inst.skin.is_some() => scene.static_world(n),
                Some(n) => scene.bind_world(n),
            };
            if m.fixed_view::<3, 3>(0, 0).determinant() < 0.0 {
                for t in &mut triangles[inst.first_triangle..inst.first_triangle + inst.triangle_count] {
                    t.swap(1, 2);
                }
            }
            vertices.extend(
                self.local[inst.first..inst.first + inst.count]
                    .iter()
                    .map(|p| transform_point(&m, p)),
            );
        }
        Mesh {
            vertices,
            triangles,
        }
    }
}

/// `m · (p, 1)`.
pub(crate) fn transform_point(m: &Matrix4<f64>, p: &Vec3) -> Vec3 {
    m.transform_point(&Point3::from(*p)).coords
}

fn mesh_label(mesh: &gltf::Mesh) -> String {
    match mesh.name() {
        Some(name) => format!("mesh {} ({name:?})", mesh.index()),
        None => format!("mesh {}", mesh.index()),
    }
}

/// The nodes of the default scene (depth first, cycle-safe), or `None` without a scene.
fn scene_nodes(document: &Document) -> Result<Option<Vec<usize>>, InputError> {
    let Some(scene) = document.default_scene().or_else(|| document.scenes().next()) else {
        return Ok(None);
    };
    let mut seen = vec![false; document.nodes().len()];
    let mut stack: Vec<gltf::Node> = scene.nodes().collect();
    stack.reverse();
    let mut order = Vec::new();
    while let Some(node) = stack.pop() {
        if std::mem::replace(&mut seen[node.index()], true) {
            return Err(InputError::at(
                format!("node {}", node.index()),
                "is reached twice in the scene (a cycle, or a node with two parents)",
            ));
        }
        order.push(node.index());
        let mut children: Vec<_> = node.children().collect();
        children.reverse();
        stack.extend(children);
    }
    Ok(Some(order))
}

/// Gathers the scene's triangle primitives in the contract's order. With `skinning`, the
/// joints and weights of skinned primitives are read too.
pub(crate) fn gather(
    loaded: &Loaded,
    limits: &Limits,
    skinning: bool,
) -> Result<Geometry, InputError> {
    let document = &loaded.document;
    // mesh index → the nodes using it, by node index (BTreeMap keeps both sorted).
    let mut uses: BTreeMap<usize, Vec<(Option<usize>, Option<usize>)>> = BTreeMap::new();
    match scene_nodes(document)? {
        Some(nodes) => {
            let mut nodes = nodes;
            nodes.sort_unstable();
            for n in nodes {
                let node = document.nodes().nth(n).expect("scene node index is valid");
                if let Some(mesh) = node.mesh() {
                    let skin = node.skin().map(|s| s.index());
                    uses.entry(mesh.index()).or_default().push((Some(n), skin));
                }
            }
        }
        None => {
            for mesh in document.meshes() {
                uses.entry(mesh.index()).or_default().push((None, None));
            }
        }
    }
    let mut geometry = Geometry {
        local: Vec::new(),
        triangles: Vec::new(),
        instances: Vec::new(),
        influences: Vec::new(),
    };
    for (mesh_index, instances) in uses {
        let mesh = document
            .meshes()
            .nth(mesh_index)
            .expect("mesh index is valid");
        for (node, skin) in instances {
            for primitive in mesh.primitives() {
                add_primitive(
                    &mut geometry,
                    loaded,
                    &mesh,
                    &primitive,
                    node,
                    skin,
                    limits,
                    skinning,
                )?;
            }
        }
    }
    if geometry.triangles.is_empty() {
        return Err(InputError::whole(
            "the file has no triangle primitive in its scene (points and lines cannot be segmented)",
        ));
    }
    Ok(geometry)
}

fn add_primitive(
    geometry: &mut Geometry,
    loaded: &Loaded,
    mesh: &gltf::Mesh,
    primitive: &gltf::Primitive,
    node: Option<usize>,
    skin: Option<usize>,
    limits: &Limits,
    skinning: bool,
) -> Result<(), InputError> {
    let place = format!("{}, primitive {}", mesh_label(mesh), primitive.index());
    if !matches!(
        primitive.mode(),
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    ) {
        return Ok(());
    }
    let position = primitive.get(&Semantic::Positions).ok_or_else(|| {
        InputError::at(&place, "has no POSITION attribute")
    })?;
    let location = format!("{place}, {}", accessor::describe(&position, "POSITION"));
    let room = limits.max_vertices.saturating_sub(geometry.local.len());
    if position.count() > room {
        return Err(InputError::at(
            &location,
            format!(
                "the mesh would have {} vertices, more than the limit of {}",
                geometry.local.len() + position.count(),
                limits.max_vertices
            ),
        ));
    }
    let positions = accessor::read_vec3(&position, &loaded.buffers, room, &location)?;
    let n = positions.len();
    let first = geometry.local.len();

    let indices: Vec<u32> = match primitive.indices() {
        Some(acc) => {
            let loc = format!("{place}, {}", accessor::describe(&acc, "indices"));
            accessor::expect(&acc, &[gltf::accessor::Dimensions::Scalar], &loc)?;
            let max = limits.max_vertices.saturating_mul(6).max(3);
            let idx = accessor::read_unsigned(&acc, &loaded.buffers, max, &loc)?;
            if let Some((at, &i)) = idx.iter().enumerate().find(|&(_, &i)| i as usize >= n) {
                return Err(InputError::at(
                    loc,
                    format!("index {at} is {i}, out of range for {n} vertices"),
                ));
            }
            idx
        }
        None => (0..n as u32).collect(),
    };
    let triangles = assemble_triangles(&indices, primitive.mode(), &place)?;

    if skinning && skin.is_some() {
        let influences = read_influences(loaded, primitive, n, &place)?;
        geometry.influences.resize(first, Vec::new());
        geometry.influences.extend(influences);
    }
    geometry
        .local
        .extend(positions.iter().map(|p| Vec3::new(p[0], p[1], p[2])));
    let first_triangle = geometry.triangles.len();
    let triangle_count = triangles.len();
    geometry.triangles.extend(
        triangles
            .into_iter()
            .map(|t| t.map(|i| i + first as u32)),
    );
    geometry.instances.push(Instance {
        node,
        skin,
        first,
        count: n,
        first_triangle,
        triangle_count,
    });
    Ok(())
}

/// Triangles from an index list of the given mode. TRIANGLES are kept as given (the
/// triangle count is part of what a user checks); the degenerate triangles of strips and
/// fans (a repeated index, as strips use for restarts) are dropped.
fn assemble_triangles(indices: &[u32], mode: Mode, place: &str) -> Result<Vec<[u32; 3]>, InputError> {
    let tris: Vec<[u32; 3]> = match mode {
        Mode::Triangles => {
            if indices.len() % 3 != 0 {
                return Err(InputError::at(
                    place,
                    format!(
                        "has {} indices, not a multiple of 3 for TRIANGLES",
                        indices.len()
                    ),
                ));
            }
            return Ok(indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect());
        }
        Mode::TriangleStrip => indices
            .windows(3)
            .enumerate()
            .map(|(i, w)| {
                if i % 2 == 0 {
                    [w[0], w[1], w[2]]
                } else {
                    [w[1], w[0], w[2]]
                }
            })
            .collect(),
        Mode::TriangleFan => (1..indices.len().saturating_sub(1))
            .map(|i| [indices[0], indices[i], indices[i + 1]])
            .collect(),
        _ => Vec::new(),
    };
    Ok(tris
        .into_iter()
        .filter(|[a, b, c]| a != b && b != c && a != c)
        .collect())
}

/// Every JOINTS_n/WEIGHTS_n set of a skinned primitive, per vertex, renormalised.
fn read_influences(
    loaded: &Loaded,
    primitive: &gltf::Primitive,
    n: usize,
    place: &str,
) -> Result<Vec<Vec<(u32, f64)>>, InputError> {
    let mut out = vec![Vec::new(); n];
    let mut set = 0;
    while let (Some(j), Some(w)) = (
        primitive.get(&Semantic::Joints(set)),
        primitive.get(&Semantic::Weights(set)),
    ) {
        let jl = format!("{place}, {}", accessor::describe(&j, &format!("JOINTS_{set}")));
        let wl = format!("{place}, {}", accessor::describe(&w, &format!("WEIGHTS_{set}")));
        accessor::expect(&j, &[gltf::accessor::Dimensions::Vec4], &jl)?;
        accessor::expect(&w, &[gltf::accessor::Dimensions::Vec4], &wl)?;
        if j.count() != n || w.count() != n {
            return Err(InputError::at(
                &jl,
                format!(
                    "JOINTS_{set} and WEIGHTS_{set} must have one element per vertex ({n}); found {} and {}",
                    j.count(),
                    w.count()
                ),
            ));
        }
        let joints = accessor::read_unsigned(&j, &loaded.buffers, n, &jl)?;
        let weights = accessor::read(&w, &loaded.buffers, n, &wl)?;
        for v in 0..n {
            for c in 0..4 {
                let weight = weights[4 * v + c];
                if weight < 0.0 {
                    return Err(InputError::at(
                        &wl,
                        format!("vertex {v} has a negative weight {weight}"),
                    ));
                }
                if weight > 0.0 {
                    out[v].push((joints[4 * v + c], weight));
                }
            }
        }
        set += 1;
    }
    if set == 0 {
        return Err(InputError::at(
            place,
            "is used by a skinned node but has no JOINTS_0/WEIGHTS_0",
        ));
    }
    for (v, row) in out.iter_mut().enumerate() {
        let sum: f64 = row.iter().map(|(_, w)| w).sum();
        if !(sum > 0.0) {
            return Err(InputError::at(
                place,
                format!("vertex {v} of a skinned primitive has no positive weight"),
            ));
        }
        for (_, w) in row.iter_mut() {
            *w /= sum;
        }
    }
    Ok(out)
}
