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
                for t in
                    &mut triangles[inst.first_triangle..inst.first_triangle + inst.triangle_count]
                {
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
    let Some(scene) = document
        .default_scene()
        .or_else(|| document.scenes().next())
    else {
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

/// One use of a mesh: the node placing it (`None` without a scene) and its skin.
type Use = (Option<usize>, Option<usize>);

/// Gathers the scene's triangle primitives in the contract's order. With `skinning`, the
/// joints and weights of skinned primitives are read too.
pub(crate) fn gather(
    loaded: &Loaded,
    limits: &Limits,
    skinning: bool,
) -> Result<Geometry, InputError> {
    let document = &loaded.document;
    // mesh index → its uses (node, skin), by node index (BTreeMap keeps both sorted).
    let mut uses: BTreeMap<usize, Vec<Use>> = BTreeMap::new();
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
    let position = primitive
        .get(&Semantic::Positions)
        .ok_or_else(|| InputError::at(&place, "has no POSITION attribute"))?;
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
    geometry
        .triangles
        .extend(triangles.into_iter().map(|t| t.map(|i| i + first as u32)));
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
fn assemble_triangles(
    indices: &[u32],
    mode: Mode,
    place: &str,
) -> Result<Vec<[u32; 3]>, InputError> {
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
            return Ok(indices
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect());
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
        let jl = format!(
            "{place}, {}",
            accessor::describe(&j, &format!("JOINTS_{set}"))
        );
        let wl = format!(
            "{place}, {}",
            accessor::describe(&w, &format!("WEIGHTS_{set}"))
        );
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

#[cfg(test)]
pub(crate) mod tests {
    use base64::Engine;
    use serde_json::{Value, json};

    use super::*;

    /// A unit tetrahedron's positions and its four triangles.
    const TETRA: [[f32; 3]; 4] = [[0., 0., 0.], [1., 0., 0.], [0., 1., 0.], [0., 0., 1.]];
    const TETRA_TRIS: [u16; 12] = [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3];

    fn le_f32(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
        values.into_iter().flat_map(f32::to_le_bytes).collect()
    }

    /// A glTF (JSON) with one buffer holding `positions` then `indices` (u16), one mesh
    /// with one primitive, one node at `translation`, one scene.
    pub(crate) fn tetra_document() -> (Value, Vec<u8>) {
        let mut bin = le_f32(TETRA.iter().flatten().copied());
        let index_offset = bin.len();
        bin.extend(TETRA_TRIS.iter().flat_map(|i| i.to_le_bytes()));
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        let doc = json!({
            "asset": {"version": "2.0"},
            "scene": 0,
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0, "translation": [10.0, 0.0, 0.0]}],
            "meshes": [{"name": "Tetra", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                 "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]},
                {"bufferView": 1, "componentType": 5123, "count": 12, "type": "SCALAR"}
            ],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": index_offset},
                {"buffer": 0, "byteOffset": index_offset, "byteLength": 24}
            ],
            "buffers": [{"byteLength": bin.len()}]
        });
        (doc, bin)
    }

    /// The document as a .gltf with its buffer as a data: URI.
    pub(crate) fn embedded(mut doc: Value, bin: &[u8]) -> Vec<u8> {
        let uri = format!(
            "data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(bin)
        );
        doc["buffers"][0]["uri"] = json!(uri);
        serde_json::to_vec(&doc).unwrap()
    }

    /// The document as a .glb (JSON chunk + BIN chunk).
    pub(crate) fn glb(doc: &Value, bin: &[u8]) -> Vec<u8> {
        let mut json = serde_json::to_vec(doc).unwrap();
        while json.len() % 4 != 0 {
            json.push(b' ');
        }
        let mut bin = bin.to_vec();
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        let total = 12 + 8 + json.len() + 8 + bin.len();
        let mut out = Vec::with_capacity(total);
        out.extend(b"glTF");
        out.extend(2u32.to_le_bytes());
        out.extend((total as u32).to_le_bytes());
        out.extend((json.len() as u32).to_le_bytes());
        out.extend(b"JSON");
        out.extend(json);
        out.extend((bin.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(bin);
        out
    }

    fn read(bytes: &[u8]) -> Result<Mesh, InputError> {
        read_mesh(bytes, &Limits::default())
    }

    fn refused(bytes: &[u8], needles: &[&str]) {
        let err = read(bytes).expect_err("must be refused").to_string();
        for n in needles {
            assert!(err.contains(n), "{err:?} should mention {n:?}");
        }
    }

    #[test]
    fn embedded_gltf_and_glb_read_the_same_placed_mesh() {
        let (doc, bin) = tetra_document();
        let a = read(&embedded(doc.clone(), &bin)).unwrap();
        let b = read(&glb(&doc, &bin)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.vertices.len(), 4);
        assert_eq!(
            a.triangles,
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
        );
        assert_eq!(
            a.vertices[1],
            Vec3::new(11.0, 0.0, 0.0),
            "node translation applied"
        );
    }

    #[test]
    fn vertex_order_is_meshes_then_instances_then_primitives() {
        let (mut doc, bin) = tetra_document();
        // Mesh 0 gets a second primitive (the same data); mesh 1 reuses it too. Nodes:
        // node 0 → mesh 1, node 1 → mesh 0 at +10 x, node 2 → mesh 0 at +20 x.
        let prim = doc["meshes"][0]["primitives"][0].clone();
        doc["meshes"][0]["primitives"] = json!([prim.clone(), prim.clone()]);
        doc["meshes"] = json!([doc["meshes"][0].clone(), {"primitives": [prim]}]);
        doc["nodes"] = json!([
            {"mesh": 1, "translation": [0.0, 5.0, 0.0]},
            {"mesh": 0, "translation": [10.0, 0.0, 0.0]},
            {"mesh": 0, "translation": [20.0, 0.0, 0.0]}
        ]);
        doc["scenes"] = json!([{"nodes": [2, 0, 1]}]);
        let mesh = read(&embedded(doc, &bin)).unwrap();
        assert_eq!(mesh.vertices.len(), 4 * 5);
        let x_of_first = |block: usize| mesh.vertices[4 * block + 1].x;
        // mesh 0 × node 1 × 2 primitives, mesh 0 × node 2 × 2, then mesh 1 × node 0.
        assert_eq!(
            (0..5).map(x_of_first).collect::<Vec<_>>(),
            vec![11.0, 11.0, 21.0, 21.0, 1.0]
        );
        assert_eq!(mesh.vertices[17].y, 5.0);
        assert_eq!(mesh.triangles[4], [4, 6, 5], "indices offset per primitive");
    }

    #[test]
    fn a_mirroring_node_reverses_the_winding() {
        let (mut doc, bin) = tetra_document();
        doc["nodes"][0] = json!({"mesh": 0, "scale": [-1.0, 1.0, 1.0]});
        let mesh = read(&embedded(doc, &bin)).unwrap();
        assert_eq!(mesh.triangles[0], [0, 1, 2]);
        assert_eq!(mesh.vertices[1], Vec3::new(-1.0, 0.0, 0.0));
    }

    #[test]
    fn strips_fans_and_index_widths_become_triangles() {
        // Strip 0 1 2 3 → (0 1 2) (2 1 3); fan 0 1 2 3 → (0 1 2) (0 2 3).
        for (mode, want) in [
            (5, vec![[0, 1, 2], [2, 1, 3]]),
            (6, vec![[0, 1, 2], [0, 2, 3]]),
        ] {
            let (mut doc, bin) = tetra_document();
            doc["meshes"][0]["primitives"][0]["mode"] = json!(mode);
            doc["accessors"][1]["count"] = json!(4);
            let mut bin = bin;
            let at = 48;
            bin[at..at + 8].copy_from_slice(&[0, 0, 1, 0, 2, 0, 3, 0]);
            let mesh = read(&embedded(doc, &bin)).unwrap();
            assert_eq!(mesh.triangles, want, "mode {mode}");
        }
        // u8 and u32 indices, and no indices at all.
        for (component, width) in [(5121, 1), (5125, 4)] {
            let (mut doc, mut bin) = tetra_document();
            let idx: Vec<u8> = TETRA_TRIS
                .iter()
                .flat_map(|&i| (i as u32).to_le_bytes()[..width].to_vec())
                .collect();
            bin.truncate(48);
            bin.extend(&idx);
            while bin.len() % 4 != 0 {
                bin.push(0);
            }
            doc["accessors"][1]["componentType"] = json!(component);
            doc["bufferViews"][1]["byteLength"] = json!(idx.len());
            doc["buffers"][0]["byteLength"] = json!(bin.len());
            let mesh = read(&embedded(doc, &bin)).unwrap();
            assert_eq!(mesh.triangles.len(), 4, "component {component}");
            assert_eq!(mesh.triangles[3], [1, 2, 3]);
        }
        let (mut doc, bin) = tetra_document();
        doc["meshes"][0]["primitives"][0]
            .as_object_mut()
            .unwrap()
            .remove("indices");
        doc["accessors"][0]["count"] = json!(3);
        doc["accessors"][0]["max"] = json!([1.0, 1.0, 0.0]);
        doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(0);
        let mut with_z = doc.clone();
        // Three points of the xy-plane: flat but accepted.
        let mesh = read(&embedded(doc, &bin)).unwrap();
        assert_eq!(mesh.triangles, vec![[0, 1, 2]]);
        // Every vertex on one line: refused.
        with_z["accessors"][0]["byteOffset"] = json!(0);
        let mut line = bin.clone();
        line[..36].copy_from_slice(&le_f32([0., 0., 0., 1., 0., 0., 2., 0., 0.]));
        let err = read(&embedded(with_z, &line)).unwrap_err().to_string();
        assert!(err.contains("degenerate"), "{err}");
    }

    #[test]
    fn refusals_name_the_mesh_primitive_and_accessor() {
        let (doc, bin) = tetra_document();
        let with = |f: &dyn Fn(&mut Value)| {
            let mut d = doc.clone();
            f(&mut d);
            embedded(d, &bin)
        };
        refused(
            &with(&|d| d["meshes"][0]["primitives"][0]["mode"] = json!(0)),
            &["no triangle primitive"],
        );
        refused(
            &with(&|d| {
                d["meshes"][0]["primitives"][0]["attributes"] = json!({"NORMAL": 0});
            }),
            &[
                "meshes[0].primitives[0].attributes[\"POSITION\"]",
                "Missing",
            ],
        );
        refused(
            &with(&|d| d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(9)),
            &[
                "mesh 0, primitive 0, attribute POSITION",
                "names accessor 9",
            ],
        );
        refused(
            &with(&|d| d["accessors"][0]["componentType"] = json!(5123)),
            &["accessor 0 (POSITION)", "32-bit floats"],
        );
        refused(
            &with(&|d| d["accessors"][0]["count"] = json!(1_000_000_000u64)),
            &["accessor 0 (POSITION)", "limit"],
        );
        refused(
            &with(&|d| d["accessors"][0]["count"] = json!(100)),
            &["accessor 0 (POSITION)", "claims 100 elements"],
        );
        refused(
            &with(&|d| d["accessors"][1]["count"] = json!(400_000_000u64)),
            &["accessor 1 (indices)"],
        );
        refused(
            &with(&|d| d["extensionsRequired"] = json!(["KHR_draco_mesh_compression"])),
            &["KHR_draco_mesh_compression", "not supported"],
        );
        refused(
            &with(&|d| {
                d["extensionsUsed"] = json!(["EXT_meshopt_compression"]);
                d["extensionsRequired"] = json!(["EXT_meshopt_compression"]);
            }),
            &["EXT_meshopt_compression"],
        );
        let mut external = doc.clone();
        external["buffers"][0]["uri"] = json!("../../etc/passwd");
        refused(
            &serde_json::to_vec(&external).unwrap(),
            &["buffer 0", "external URI"],
        );
        // Index out of range.
        let mut bad = bin.clone();
        bad[48..50].copy_from_slice(&7u16.to_le_bytes());
        refused(
            &embedded(doc.clone(), &bad),
            &["accessor 1 (indices)", "index 0 is 7, out of range for 4"],
        );
        // A NaN coordinate.
        let mut nan = bin.clone();
        nan[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
        refused(
            &embedded(doc.clone(), &nan),
            &["accessor 0 (POSITION)", "element 1", "non-finite"],
        );
        // The vertex limit.
        let err = read_mesh(
            &embedded(doc.clone(), &bin),
            &Limits {
                max_vertices: 3,
                ..Limits::default()
            },
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("more than the limit of 3"), "{err}");
    }

    #[test]
    fn broken_bytes_are_refused_with_a_message() {
        let (doc, bin) = tetra_document();
        let good = glb(&doc, &bin);
        refused(&[], &["empty"]);
        refused(b"hello", &["not a valid glTF"]);
        refused(&good[..good.len() / 2], &["not a valid glTF"]);
        // Every single-byte corruption either reads or is refused: never a panic.
        for i in (0..good.len()).step_by(7) {
            let mut flipped = good.clone();
            flipped[i] ^= 0x5a;
            let _ = read(&flipped);
        }
    }
}
