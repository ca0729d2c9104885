//! Posing a skinned, animated glTF with its own skin and animation.
//!
//! [`SkinnedModel`] holds what posing needs, read once: the gathered vertices in the
//! contract's order (see [`crate::io::mesh`]), the node hierarchy with its static
//! transforms, the skins (joints and inverse bind matrices) and the animation clips.
//! [`SkinnedModel::pose`] samples a clip at a time — each channel clamped to its own key
//! range; STEP, LINEAR (slerp for rotations) and CUBICSPLINE samplers; nodes a clip does
//! not key keep their static transform — composes the hierarchy, and applies linear
//! blend skinning: a skinned vertex goes to `Σ_i w_i · G_joint(i) · IBM_i · POSITION`
//! (the skinned node's own transform is ignored, as the specification says), an
//! unskinned one to `G_node · POSITION`. Weights that do not sum to 1 are renormalised.
//! Morph-target weights are not applied.
//!
//! This is how `rigidity synth gltf` makes ground truth from a real model, and how the
//! tests read back the skinned GLB the solver's results are exported as.

use gltf::accessor::Dimensions;
use gltf::animation::{Interpolation, Property};
use nalgebra::{Matrix3, Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::geometry::{Mesh, Real, RigidTransform, Vec3};
use crate::io::accessor::{self, Loaded};
use crate::io::mesh::{self, Geometry, transform_point};
use crate::io::{InputError, Limits};

/// Most keys one animation channel may have.
const MAX_KEYS: usize = 1_000_000;

/// A node's local transform as translation, rotation, scale.
#[derive(Debug, Clone, Copy)]
struct Trs {
    translation: Vector3<Real>,
    rotation: UnitQuaternion<Real>,
    scale: Vector3<Real>,
}

impl Trs {
    fn matrix(&self) -> Matrix4<Real> {
        Translation3::from(self.translation).to_homogeneous()
            * self.rotation.to_homogeneous()
            * Matrix4::new_nonuniform_scaling(&self.scale)
    }
}

/// A skin: its joint nodes and their inverse bind matrices, by joint slot.
#[derive(Debug, Clone)]
struct Skin {
    joints: Vec<usize>,
    inverse_bind: Vec<Matrix4<Real>>,
}

/// The node hierarchy: parents, static transforms, skins and the bind placement of every
/// node.
#[derive(Debug, Clone)]
pub(crate) struct SceneGraph {
    parents: Vec<Option<usize>>,
    names: Vec<Option<String>>,
    /// Static local transforms: `(TRS, the node's own matrix if it gave one)`.
    rest: Vec<(Trs, Option<Matrix4<Real>>)>,
    /// Nodes, parents before children.
    order: Vec<usize>,
    static_world: Vec<Matrix4<Real>>,
    bind_world: Vec<Matrix4<Real>>,
    skins: Vec<Skin>,
    is_joint: Vec<bool>,
}

fn to_matrix(m: [[f32; 4]; 4]) -> Matrix4<Real> {
    // glTF matrices are column-major: m[column][row].
    Matrix4::from_fn(|r, c| m[c][r] as Real)
}

impl SceneGraph {
    /// Reads the hierarchy and the skins, and places every node in its bind pose.
    pub(crate) fn new(loaded: &Loaded) -> Result<Self, InputError> {
        let document = &loaded.document;
        let n = document.nodes().len();
        let mut parents = vec![None; n];
        let mut names = Vec::with_capacity(n);
        let mut rest = Vec::with_capacity(n);
        for node in document.nodes() {
            names.push(node.name().map(str::to_owned));
            for child in node.children() {
                if parents[child.index()].replace(node.index()).is_some() {
                    return Err(InputError::at(
                        format!("node {}", child.index()),
                        "has two parents",
                    ));
                }
            }
            let (t, r, s) = node.transform().decomposed();
            let trs = Trs {
                translation: Vector3::new(t[0], t[1], t[2]).cast(),
                rotation: UnitQuaternion::from_quaternion(
                    Quaternion::new(r[3], r[0], r[1], r[2]).cast(),
                ),
                scale: Vector3::new(s[0], s[1], s[2]).cast(),
            };
            let own = match node.transform() {
                gltf::scene::Transform::Matrix { matrix } => Some(to_matrix(matrix)),
                gltf::scene::Transform::Decomposed { .. } => None,
            };
            rest.push((trs, own));
        }
        let order = topological_order(&parents)?;
        let locals: Vec<Matrix4<Real>> = rest
            .iter()
            .map(|(trs, own)| own.unwrap_or_else(|| trs.matrix()))
            .collect();
        let static_world = compose(&order, &parents, &locals);

        let mut skins = Vec::new();
        let mut is_joint = vec![false; n];
        for skin in document.skins() {
            let location = format!("skin {}", skin.index());
            let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
            let inverse_bind = match skin.inverse_bind_matrices() {
                Some(acc) => {
                    let loc = format!(
                        "{location}, {}",
                        accessor::describe(&acc, "inverseBindMatrices")
                    );
                    accessor::expect(&acc, &[Dimensions::Mat4], &loc)?;
                    if acc.count() != joints.len() {
                        return Err(InputError::at(
                            loc,
                            format!("has {} matrices for {} joints", acc.count(), joints.len()),
                        ));
                    }
                    let flat = accessor::read(&acc, &loaded.buffers, joints.len(), &loc)?;
                    flat.chunks_exact(16)
                        .map(Matrix4::from_column_slice)
                        .collect()
                }
                None => vec![Matrix4::identity(); joints.len()],
            };
            for &j in &joints {
                is_joint[j] = true;
            }
            skins.push(Skin {
                joints,
                inverse_bind,
            });
        }

        // The bind placement: a joint at G_meshnode · IBM⁻¹, every other node below its
        // parent's bind placement by its static local transform.
        let mut bind_joint: Vec<Option<Matrix4<Real>>> = vec![None; n];
        for (s, skin) in skins.iter().enumerate() {
            let mesh_node = document
                .nodes()
                .find(|node| node.skin().map(|k| k.index()) == Some(s))
                .map(|node| static_world[node.index()])
                .unwrap_or_else(Matrix4::identity);
            for (slot, &j) in skin.joints.iter().enumerate() {
                if bind_joint[j].is_some() {
                    continue;
                }
                let inverse = skin.inverse_bind[slot].try_inverse().ok_or_else(|| {
                    InputError::at(
                        format!("skin {s}, joint {slot} (node {j})"),
                        "its inverse bind matrix is singular",
                    )
                })?;
                bind_joint[j] = Some(mesh_node * inverse);
            }
        }
        let mut bind_world = vec![Matrix4::identity(); n];
        for &i in &order {
            bind_world[i] = match (bind_joint[i], parents[i]) {
                (Some(m), _) => m,
                (None, Some(p)) => bind_world[p] * locals[i],
                (None, None) => locals[i],
            };
        }
        Ok(Self {
            parents,
            names,
            rest,
            order,
            static_world,
            bind_world,
            skins,
            is_joint,
        })
    }

    /// World transform of node `n` from the file's static transforms.
    pub(crate) fn static_world(&self, n: usize) -> Matrix4<Real> {
        self.static_world[n]
    }

    /// World transform of node `n` in the bind pose.
    pub(crate) fn bind_world(&self, n: usize) -> Matrix4<Real> {
        self.bind_world[n]
    }

    /// Node `n`, or its nearest ancestor, that is a joint of some skin.
    fn joint_ancestor(&self, mut n: usize) -> Option<usize> {
        loop {
            if self.is_joint[n] {
                return Some(n);
            }
            n = self.parents[n]?;
        }
    }
}

/// Parents before children; refuses cycles.
fn topological_order(parents: &[Option<usize>]) -> Result<Vec<usize>, InputError> {
    let n = parents.len();
    let mut depth = vec![usize::MAX; n];
    for start in 0..n {
        let mut chain = Vec::new();
        let mut i = start;
        while depth[i] == usize::MAX {
            if chain.len() > n {
                return Err(InputError::at(
                    format!("node {start}"),
                    "the node hierarchy has a cycle",
                ));
            }
            chain.push(i);
            match parents[i] {
                Some(p) => i = p,
                None => break,
            }
        }
        let mut d = if depth[i] == usize::MAX {
            0
        } else {
            depth[i] + 1
        };
        for &c in chain.iter().rev() {
            if depth[c] == usize::MAX {
                depth[c] = d;
                d += 1;
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| (depth[i], i));
    Ok(order)
}

/// World matrices from local ones, parents first.
fn compose(
    order: &[usize],
    parents: &[Option<usize>],
    locals: &[Matrix4<Real>],
) -> Vec<Matrix4<Real>> {
    let mut world = vec![Matrix4::identity(); locals.len()];
    for &i in order {
        world[i] = match parents[i] {
            Some(p) => world[p] * locals[i],
            None => locals[i],
        };
    }
    world
}

/// Which part of a node an animation channel drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    Translation,
    Rotation,
    Scale,
}

/// One animation channel, decoded.
#[derive(Debug, Clone)]
struct Channel {
    node: usize,
    path: Path,
    interpolation: Interpolation,
    times: Vec<Real>,
    /// Flat values: 3 (T, S) or 4 (R, `[x, y, z, w]`) per key; ×3 for CUBICSPLINE
    /// (in-tangent, value, out-tangent).
    values: Vec<Real>,
}

impl Channel {
    fn width(&self) -> usize {
        if self.path == Path::Rotation { 4 } else { 3 }
    }

    /// The value of key `k` (the middle one of a CUBICSPLINE triple).
    fn key(&self, k: usize) -> &[Real] {
        let w = self.width();
        let at = if self.interpolation == Interpolation::CubicSpline {
            (3 * k + 1) * w
        } else {
            k * w
        };
        &self.values[at..at + w]
    }

    /// The channel's value at time `t`, clamped to its key range.
    fn sample(&self, t: Real) -> Vec<Real> {
        let last = self.times.len() - 1;
        if t <= self.times[0] {
            return self.key(0).to_vec();
        }
        if t >= self.times[last] {
            return self.key(last).to_vec();
        }
        let k = self.times.partition_point(|&x| x <= t) - 1;
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let s = (t - t0) / (t1 - t0);
        let (a, b) = (self.key(k), self.key(k + 1));
        match self.interpolation {
            Interpolation::Step => a.to_vec(),
            Interpolation::Linear if self.path == Path::Rotation => {
                let qa = quaternion(a);
                let qb = quaternion(b);
                let q = qa.try_slerp(&qb, s, 1e-12).unwrap_or(qb);
                let q = q.quaternion();
                vec![q.i, q.j, q.k, q.w]
            }
            Interpolation::Linear => a.iter().zip(b).map(|(x, y)| x + s * (y - x)).collect(),
            Interpolation::CubicSpline => {
                let w = self.width();
                let dt = t1 - t0;
                let out_a = &self.values[(3 * k + 2) * w..(3 * k + 3) * w];
                let in_b = &self.values[(3 * (k + 1)) * w..(3 * (k + 1) + 1) * w];
                let (s2, s3) = (s * s, s * s * s);
                let v: Vec<Real> = (0..w)
                    .map(|c| {
                        (2.0 * s3 - 3.0 * s2 + 1.0) * a[c]
                            + (s3 - 2.0 * s2 + s) * dt * out_a[c]
                            + (-2.0 * s3 + 3.0 * s2) * b[c]
                            + (s3 - s2) * dt * in_b[c]
                    })
                    .collect();
                if self.path == Path::Rotation {
                    let q = quaternion(&v).into_inner();
                    vec![q.i, q.j, q.k, q.w]
                } else {
                    v
                }
            }
        }
    }
}

/// `[x, y, z, w]` → a unit quaternion (normalised; the identity for a zero vector).
fn quaternion(v: &[Real]) -> UnitQuaternion<Real> {
    let q = Quaternion::new(v[3], v[0], v[1], v[2]);
    if q.norm() > 0.0 {
        UnitQuaternion::from_quaternion(q)
    } else {
        UnitQuaternion::identity()
    }
}

/// An animation clip.
#[derive(Debug, Clone)]
pub struct Clip {
    /// Its name in the file, if any.
    pub name: Option<String>,
    /// The earliest key time of its channels, seconds.
    pub start: Real,
    /// The latest key time of its channels, seconds.
    pub end: Real,
    channels: Vec<Channel>,
}

/// A glTF model ready to be posed: see the module documentation.
#[derive(Debug, Clone)]
pub struct SkinnedModel {
    geometry: Geometry,
    scene: SceneGraph,
    clips: Vec<Clip>,
}

impl SkinnedModel {
    /// Reads a `.glb` or `.gltf` with embedded buffers: geometry, hierarchy, skins and
    /// animations. Refuses what [`crate::io::mesh::read_mesh`] refuses, and malformed skins
    /// or animations, naming the skin, animation, channel or accessor.
    pub fn from_bytes(bytes: &[u8], limits: &Limits) -> Result<Self, InputError> {
        let loaded = accessor::load(bytes)?;
        let geometry = mesh::gather(&loaded, limits, true)?;
        let scene = SceneGraph::new(&loaded)?;
        for inst in &geometry.instances {
            if let Some(s) = inst.skin {
                let joints = scene.skins[s].joints.len();
                for v in inst.first..inst.first + inst.count {
                    if let Some(&(j, _)) = geometry.influences[v]
                        .iter()
                        .find(|(j, _)| *j as usize >= joints)
                    {
                        return Err(InputError::at(
                            format!("skin {s}"),
                            format!("vertex {v} uses joint {j}, but the skin has {joints} joints"),
                        ));
                    }
                }
            }
        }
        let clips = read_clips(&loaded)?;
        let model = Self {
            geometry,
            scene,
            clips,
        };
        mesh::check_extent(&model.bind_pose())?;
        Ok(model)
    }

    /// The animation clips, in file order.
    pub fn clips(&self) -> &[Clip] {
        &self.clips
    }

    /// The clip called `name`; `"#i"` or a bare index selects clip `i` (clips may be
    /// unnamed).
    pub fn clip_index(&self, name: &str) -> Option<usize> {
        if let Some(i) = self
            .clips
            .iter()
            .position(|c| c.name.as_deref() == Some(name))
        {
            return Some(i);
        }
        let index: usize = name.strip_prefix('#').unwrap_or(name).parse().ok()?;
        (index < self.clips.len()).then_some(index)
    }

    /// Number of vertices (all primitives).
    pub fn vertex_count(&self) -> usize {
        self.geometry.local.len()
    }

    /// The triangles, indexing the vertices in the contract's order.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.geometry.triangles
    }

    /// The reference mesh in its bind pose: exactly what `read_mesh` returns.
    pub fn bind_pose(&self) -> Mesh {
        self.geometry.bind_pose(&self.scene)
    }

    /// World transform of every node with clip `clip` sampled at `time` seconds.
    fn node_worlds(&self, clip: usize, time: Real) -> Vec<Matrix4<Real>> {
        let mut trs: Vec<Trs> = self.scene.rest.iter().map(|(t, _)| *t).collect();
        let mut animated = vec![false; trs.len()];
        for ch in &self.clips[clip].channels {
            let v = ch.sample(time);
            let node = &mut trs[ch.node];
            match ch.path {
                Path::Translation => node.translation = Vector3::new(v[0], v[1], v[2]),
                Path::Rotation => node.rotation = quaternion(&v),
                Path::Scale => node.scale = Vector3::new(v[0], v[1], v[2]),
            }
            animated[ch.node] = true;
        }
        let locals: Vec<Matrix4<Real>> = trs
            .iter()
            .zip(&self.scene.rest)
            .zip(&animated)
            .map(|((t, (_, own)), &anim)| match own {
                Some(m) if !anim => *m,
                _ => t.matrix(),
            })
            .collect();
        compose(&self.scene.order, &self.scene.parents, &locals)
    }

    /// Every vertex posed by clip `clip` at `time` seconds (linear blend skinning).
    ///
    /// # Panics
    ///
    /// If `clip` is not a clip index.
    pub fn pose(&self, clip: usize, time: Real) -> Vec<Vec3> {
        let world = self.node_worlds(clip, time);
        let mut out = Vec::with_capacity(self.vertex_count());
        for inst in &self.geometry.instances {
            let range = inst.first..inst.first + inst.count;
            match (inst.skin, inst.node) {
                (Some(s), _) => {
                    let skin = &self.scene.skins[s];
                    let joint_matrices: Vec<Matrix4<Real>> = skin
                        .joints
                        .iter()
                        .zip(&skin.inverse_bind)
                        .map(|(&j, ibm)| world[j] * ibm)
                        .collect();
                    for v in range {
                        let mut m = Matrix4::zeros();
                        for &(slot, w) in &self.geometry.influences[v] {
                            m += joint_matrices[slot as usize] * w;
                        }
                        out.push(transform_point(&m, &self.geometry.local[v]));
                    }
                }
                (None, Some(n)) => {
                    out.extend(range.map(|v| transform_point(&world[n], &self.geometry.local[v])))
                }
                (None, None) => out.extend_from_slice(&self.geometry.local[range]),
            }
        }
        out
    }

    /// The node that moves each vertex most, and its share of the vertex's weight: for a
    /// skinned vertex the joint node with the largest summed weight (ties: the lower node
    /// index), for an unskinned one its node's nearest joint ancestor — or its own node when
    /// it hangs under no joint — with weight 1. `None` only for a file without a scene.
    pub fn dominant_nodes(&self) -> Vec<Option<(usize, Real)>> {
        let mut out = Vec::with_capacity(self.vertex_count());
        for inst in &self.geometry.instances {
            match (inst.skin, inst.node) {
                (Some(s), _) => {
                    let skin = &self.scene.skins[s];
                    for v in inst.first..inst.first + inst.count {
                        let mut sums: Vec<(usize, Real)> = Vec::new();
                        for &(slot, w) in &self.geometry.influences[v] {
                            let node = skin.joints[slot as usize];
                            match sums.iter_mut().find(|(n, _)| *n == node) {
                                Some(e) => e.1 += w,
                                None => sums.push((node, w)),
                            }
                        }
                        out.push(
                            sums.into_iter()
                                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0))),
                        );
                    }
                }
                (None, Some(n)) => {
                    let label = self.scene.joint_ancestor(n).unwrap_or(n);
                    out.extend(std::iter::repeat_n(Some((label, 1.0)), inst.count));
                }
                (None, None) => out.extend(std::iter::repeat_n(None, inst.count)),
            }
        }
        out
    }

    /// A node's name, or `node N` when it has none.
    pub fn node_name(&self, node: usize) -> String {
        match self.scene.names.get(node).cloned().flatten() {
            Some(name) => name,
            None => format!("node {node}"),
        }
    }

    /// The rigid motion of each of `nodes` between two poses of clip `clip`: its world
    /// transform at `to` composed with the inverse at `from`, with any scale or shear
    /// removed (the closest rotation, by SVD). The hierarchy is composed once per pose.
    pub fn node_motions(
        &self,
        clip: usize,
        nodes: &[usize],
        from: Real,
        to: Real,
    ) -> Vec<RigidTransform> {
        let before = self.node_worlds(clip, from);
        let after = self.node_worlds(clip, to);
        nodes
            .iter()
            .map(|&n| {
                closest_rigid(
                    &(after[n] * before[n].try_inverse().unwrap_or_else(Matrix4::identity)),
                )
            })
            .collect()
    }
}

/// The rigid transform closest to an affine one: the rotation nearest its linear part
/// (by SVD, reflection-safe) and its translation.
fn closest_rigid(m: &Matrix4<Real>) -> RigidTransform {
    let linear: Matrix3<Real> = m.fixed_view::<3, 3>(0, 0).into();
    let svd = linear.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return RigidTransform::identity();
    };
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut u = u;
        u.column_mut(2).neg_mut();
        r = u * v_t;
    }
    RigidTransform::from_matrix(&r, m.fixed_view::<3, 1>(0, 3).into())
}

/// Decodes every animation's channels (morph-target weights skipped).
fn read_clips(loaded: &Loaded) -> Result<Vec<Clip>, InputError> {
    let mut clips = Vec::new();
    for animation in loaded.document.animations() {
        let mut channels = Vec::new();
        for channel in animation.channels() {
            let location = format!(
                "animation {}, channel {}",
                animation.index(),
                channel.index()
            );
            let path = match channel.target().property() {
                Property::Translation => Path::Translation,
                Property::Rotation => Path::Rotation,
                Property::Scale => Path::Scale,
                Property::MorphTargetWeights => continue,
            };
            let sampler = channel.sampler();
            let input = sampler.input();
            let output = sampler.output();
            let in_loc = format!("{location}, {}", accessor::describe(&input, "input"));
            let out_loc = format!("{location}, {}", accessor::describe(&output, "output"));
            accessor::expect(&input, &[Dimensions::Scalar], &in_loc)?;
            let width = if path == Path::Rotation { 4 } else { 3 };
            let want = if width == 4 {
                Dimensions::Vec4
            } else {
                Dimensions::Vec3
            };
            accessor::expect(&output, &[want], &out_loc)?;
            let times = accessor::read(&input, &loaded.buffers, MAX_KEYS, &in_loc)?;
            if times.windows(2).any(|w| !(w[1] > w[0])) {
                return Err(InputError::at(
                    in_loc,
                    "key times are not strictly increasing",
                ));
            }
            let interpolation = sampler.interpolation();
            let per_key = if interpolation == Interpolation::CubicSpline {
                3
            } else {
                1
            };
            if output.count() != times.len() * per_key {
                return Err(InputError::at(
                    out_loc,
                    format!(
                        "has {} values for {} keys ({} expected)",
                        output.count(),
                        times.len(),
                        times.len() * per_key
                    ),
                ));
            }
            let values = accessor::read(&output, &loaded.buffers, MAX_KEYS * 3, &out_loc)?;
            channels.push(Channel {
                node: channel.target().node().index(),
                path,
                interpolation,
                times,
                values,
            });
        }
        let start = channels
            .iter()
            .map(|c| c.times[0])
            .fold(Real::INFINITY, Real::min);
        let end = channels
            .iter()
            .map(|c| c.times[c.times.len() - 1])
            .fold(Real::NEG_INFINITY, Real::max);
        let (start, end) = if channels.is_empty() {
            (0.0, 0.0)
        } else {
            (start, end)
        };
        clips.push(Clip {
            name: animation.name().map(str::to_owned),
            start,
            end,
            channels,
        });
    }
    Ok(clips)
}
