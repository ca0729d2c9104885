//! The skinned, animated GLB of a solver result, and a plain mesh GLB.
//!
//! Both are built with the typed glTF JSON model ([`gltf::json`]) and packed with
//! [`gltf::binary::Glb`]: one buffer (the GLB's BIN chunk), one buffer view per accessor,
//! every view offset 4-byte aligned, no `byteStride` (no view is shared).
//!
//! # The skinned GLB
//!
//! - The reference mesh: `POSITION` (f32, with min/max), `NORMAL` (area-weighted vertex
//!   normals), indices (u16 when every index fits, else u32), optionally `COLOR_0` (f32 RGB,
//!   the colour of each vertex's most likely part), `JOINTS_0` / `WEIGHTS_0`.
//! - One joint node per part `k` (joint index = part index; retired parts keep their
//!   joint), all children of one root node `"parts"` that has no transform and is the
//!   skin's skeleton. Joint `k` rests at the part centroid μ_k; its inverse bind matrix is
//!   the translation by −μ_k, so the rest pose is the reference mesh.
//! - `JOINTS_0` / `WEIGHTS_0`: the four largest β_v(k), renormalised to sum to 1 in f32.
//!   With K ≤ 4 parts this is the full β; with K > 4 it is the top-4 approximation of
//!   the blend `Y_v` that [`FrameResult::deformed`](crate::solver::FrameResult) holds.
//! - One animation: for every joint a translation and a rotation channel, LINEAR, one key
//!   per processed frame at its time. Joint `k` at frame `f` is `T ∘ translate(μ_k)` with
//!   `T = (R, t)` the part's transform, i.e. rotation `R` and translation `R μ_k + t`; the
//!   skinning matrix is then `[R | t]` and a skinned vertex is `Σ_k w_k (R_k X + t_k)`.
//!   Consecutive rotation keys lie in the same hemisphere, so interpolation takes the
//!   short way.
//!
//! Key times are the frame times as f32. glTF wants them non-negative and strictly
//! increasing: the frame readers guarantee increasing times, and a time that is not
//! greater than the previous key once rounded to f32 is moved to the next f32 after it;
//! if the first time is negative, every key is shifted by the same amount so the first
//! is at 0.

use std::collections::BTreeMap;

use gltf::binary::Glb;
use gltf::json::{
    self, Index,
    accessor::{ComponentType, GenericComponentType, Type},
    animation::{Channel, Interpolation, Property, Sampler, Target},
    buffer::{self, View},
    material::{PbrBaseColorFactor, PbrMetallicRoughness, StrengthFactor},
    mesh::{Mode, Primitive, Semantic},
    validation::{Checked, USize64},
};

use crate::geometry::{Mesh, Real, RigidTransform, Vec3};
use crate::solver::SolverOutput;

/// Joint influences per vertex (`JOINTS_0` / `WEIGHTS_0` hold four).
pub const INFLUENCES: usize = 4;

/// Choices for [`write_skinned_glb_with`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkinnedOptions {
    /// Write `COLOR_0`: every vertex in the colour of its most likely part, so a plain
    /// viewer shows the segmentation.
    pub part_colors: bool,
}

impl Default for SkinnedOptions {
    fn default() -> Self {
        Self { part_colors: true }
    }
}

/// The skinned, animated GLB of a solver result, with the default [`SkinnedOptions`].
///
/// `output` must come from solving `mesh`: a vertex without a β row (an output for a
/// smaller mesh) is bound to joint 0 alone. See the [module documentation](self) for
/// what the file holds.
pub fn write_skinned_glb(mesh: &Mesh, output: &SolverOutput) -> Vec<u8> {
    write_skinned_glb_with(mesh, output, &SkinnedOptions::default())
}

/// The skinned, animated GLB of a solver result. A result without parts gives the plain
/// mesh GLB of [`write_mesh_glb`].
pub fn write_skinned_glb_with(
    mesh: &Mesh,
    output: &SolverOutput,
    options: &SkinnedOptions,
) -> Vec<u8> {
    let parts = output.clusters;
    if parts == 0 || mesh.vertices.is_empty() {
        return write_mesh_glb(mesh);
    }
    let mut doc = Document::new();
    let material = doc.material("parts", [1.0, 1.0, 1.0, 1.0]);
    let mut attributes = doc.mesh_attributes(mesh);

    let influences: Vec<Influences> = (0..mesh.vertices.len())
        .map(|v| Influences::of(beta_row(output, v)))
        .collect();
    attributes.insert(
        Checked::Valid(Semantic::Joints(0)),
        doc.joints(&influences, parts),
    );
    let weights: Vec<[f32; 4]> = influences.iter().map(|i| i.weights).collect();
    attributes.insert(
        Checked::Valid(Semantic::Weights(0)),
        doc.f32_accessor(
            &weights,
            Type::Vec4,
            Some(buffer::Target::ArrayBuffer),
            false,
        ),
    );
    if options.part_colors {
        let colors: Vec<[f32; 3]> = (0..mesh.vertices.len())
            .map(|v| part_color(most_likely_part(beta_row(output, v))))
            .collect();
        attributes.insert(
            Checked::Valid(Semantic::Colors(0)),
            doc.f32_accessor(
                &colors,
                Type::Vec3,
                Some(buffer::Target::ArrayBuffer),
                false,
            ),
        );
    }
    let gltf_mesh = doc.mesh("reference", attributes, mesh, material);

    let means: Vec<Vec3> = (0..parts)
        .map(|k| output.parts.get(k).map_or_else(Vec3::zeros, |p| p.mean))
        .collect();
    let joints: Vec<Index<json::Node>> = means
        .iter()
        .enumerate()
        .map(|(k, mean)| {
            doc.root.push(json::Node {
                name: Some(format!("part {k}")),
                translation: Some(to_f32(mean)),
                ..Default::default()
            })
        })
        .collect();
    let skeleton = doc.root.push(json::Node {
        name: Some("parts".into()),
        children: Some(joints.clone()),
        ..Default::default()
    });
    let inverse_binds: Vec<[f32; 16]> = means.iter().map(translation_matrix_neg).collect();
    let inverse_bind_matrices = doc.f32_accessor(&inverse_binds, Type::Mat4, None, false);
    let skin = doc.root.push(json::Skin {
        extensions: None,
        extras: Default::default(),
        inverse_bind_matrices: Some(inverse_bind_matrices),
        joints: joints.clone(),
        name: Some("parts".into()),
        skeleton: Some(skeleton),
    });
    let mesh_node = doc.root.push(json::Node {
        name: Some("reference".into()),
        mesh: gltf_mesh,
        skin: Some(skin),
        ..Default::default()
    });
    doc.animation(output, &means, &joints);
    doc.scene(vec![mesh_node, skeleton]);
    doc.into_glb()
}

/// A plain (unskinned) GLB of a mesh: positions, area-weighted normals, indices, one
/// material, one node, one scene. Used by `rigidity synth` for `mesh.glb`.
///
/// A mesh without triangles is written as points; a mesh without vertices as a scene
/// with one empty node.
pub fn write_mesh_glb(mesh: &Mesh) -> Vec<u8> {
    let mut doc = Document::new();
    let gltf_mesh = if mesh.vertices.is_empty() {
        None
    } else {
        let material = doc.material("surface", [0.8, 0.8, 0.8, 1.0]);
        let attributes = doc.mesh_attributes(mesh);
        doc.mesh("mesh", attributes, mesh, material)
    };
    let node = doc.root.push(json::Node {
        name: Some("mesh".into()),
        mesh: gltf_mesh,
        ..Default::default()
    });
    doc.scene(vec![node]);
    doc.into_glb()
}

/// Area-weighted vertex normals, unit length; a vertex on no (non-degenerate) triangle
/// gets +Y. Triangles with an index out of range are skipped.
pub fn vertex_normals(mesh: &Mesh) -> Vec<Vec3> {
    let mut sums = vec![Vec3::zeros(); mesh.vertices.len()];
    for tri in &mesh.triangles {
        let [a, b, c] = tri.map(|i| i as usize);
        let (Some(pa), Some(pb), Some(pc)) = (
            mesh.vertices.get(a),
            mesh.vertices.get(b),
            mesh.vertices.get(c),
        ) else {
            continue;
        };
        // |cross| is twice the area: the sum is area-weighted.
        let n = (pb - pa).cross(&(pc - pa));
        for i in [a, b, c] {
            sums[i] += n;
        }
    }
    sums.into_iter()
        .map(|n| {
            let len = n.norm();
            if len.is_finite() && len > Real::MIN_POSITIVE {
                n / len
            } else {
                Vec3::y()
            }
        })
        .collect()
}

/// The four strongest joint influences of one vertex.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Influences {
    /// Part indices, strongest first; unused slots hold 0.
    joints: [u32; INFLUENCES],
    /// Their weights, summing to 1 in f32; unused slots hold 0.
    weights: [f32; INFLUENCES],
}

impl Influences {
    /// The top four of a β row, renormalised. Negative and non-finite entries count as 0;
    /// a row with no positive entry (or no row) binds to joint 0 alone.
    fn of(row: Option<&[Real]>) -> Self {
        let clean = |w: Real| if w.is_finite() && w > 0.0 { w } else { 0.0 };
        let mut order: Vec<(usize, Real)> = row
            .unwrap_or(&[])
            .iter()
            .map(|&w| clean(w))
            .enumerate()
            .collect();
        // Strongest first; ties keep the lower part index first.
        order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        order.truncate(INFLUENCES);
        let total: Real = order.iter().map(|&(_, w)| w).sum();
        let mut joints = [0u32; INFLUENCES];
        let mut weights = [0f32; INFLUENCES];
        if !(total > 0.0) {
            weights[0] = 1.0;
            return Self { joints, weights };
        }
        for (slot, &(k, w)) in order.iter().enumerate() {
            let w = (w / total) as f32;
            if w > 0.0 {
                joints[slot] = u32::try_from(k).unwrap_or(0);
                weights[slot] = w;
            }
        }
        weights[0] = closest_completion(&weights);
        Self { joints, weights }
    }
}

/// The value of `weights[0]` (the largest) that brings the f32 sum of `weights` closest
/// to 1, ties broken by the exact (f64) sum.
fn closest_completion(weights: &[f32; INFLUENCES]) -> f32 {
    let rest: f32 = weights[1..].iter().sum();
    let start = 1.0f32 - rest;
    let error = |w0: f32| {
        let mut candidate = *weights;
        candidate[0] = w0;
        let f32_sum: f32 = candidate.iter().sum();
        let f64_sum: f64 = candidate.iter().map(|&w| f64::from(w)).sum();
        ((f32_sum - 1.0).abs(), (f64_sum - 1.0).abs())
    };
    let mut best = start;
    let mut best_error = error(start);
    let mut down = start;
    let mut up = start;
    for _ in 0..4 {
        down = f32::from_bits(down.to_bits().saturating_sub(1));
        up = f32::from_bits(up.to_bits() + 1);
        for candidate in [down, up] {
            let e = error(candidate);
            if e.0 < best_error.0 || (e.0 == best_error.0 && e.1 < best_error.1) {
                best = candidate;
                best_error = e;
            }
        }
    }
    best
}

/// β row of vertex `v`, if the output has one.
fn beta_row(output: &SolverOutput, v: usize) -> Option<&[Real]> {
    let k = output.clusters;
    output.beta.get(v * k..(v + 1) * k)
}

/// `argmax_k β_v(k)` (the lowest index among ties; 0 for no row).
fn most_likely_part(row: Option<&[Real]>) -> usize {
    row.unwrap_or(&[])
        .iter()
        .enumerate()
        .fold((0, Real::NEG_INFINITY), |best, (k, &w)| {
            if w > best.1 { (k, w) } else { best }
        })
        .0
}

/// A colour per part, linear RGB: hues a golden angle apart (no two parts share one),
/// with alternating lightness so neighbours in hue differ more.
pub fn part_color(part: usize) -> [f32; 3] {
    const GOLDEN: f64 = 0.618_033_988_749_894_9;
    let hue = (part as f64 * GOLDEN).fract();
    let value = if part % 2 == 0 { 0.95 } else { 0.75 };
    let [r, g, b] = hsv_to_rgb(hue, 0.75, value);
    // sRGB-looking colours to the linear values glTF vertex colours hold.
    [r, g, b].map(|c| c.powf(2.2) as f32)
}

fn hsv_to_rgb(hue: f64, saturation: f64, value: f64) -> [f64; 3] {
    let h = hue * 6.0;
    let sector = h.floor();
    let f = h - sector;
    let p = value * (1.0 - saturation);
    let q = value * (1.0 - saturation * f);
    let t = value * (1.0 - saturation * (1.0 - f));
    match sector as i64 % 6 {
        0 => [value, t, p],
        1 => [q, value, p],
        2 => [p, value, t],
        3 => [p, q, value],
        4 => [t, p, value],
        _ => [value, p, q],
    }
}

fn to_f32(v: &Vec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// The column-major 4×4 translation by `−mean`.
fn translation_matrix_neg(mean: &Vec3) -> [f32; 16] {
    let [x, y, z] = to_f32(&-mean);
    [
        1.0, 0.0, 0.0, 0.0, //
        0.0, 1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, 0.0, //
        x, y, z, 1.0,
    ]
}

/// The animation keys of one joint: rotation `R` and translation `R μ + t` of the part
/// transform at every frame, rotations sign-continuous.
fn joint_keys(transforms: &[RigidTransform], mean: &Vec3) -> (Vec<[f32; 3]>, Vec<[f32; 4]>) {
    let mut translations = Vec::with_capacity(transforms.len());
    let mut rotations = Vec::with_capacity(transforms.len());
    let mut previous: Option<[Real; 4]> = None;
    for transform in transforms {
        translations.push(to_f32(&transform.apply(mean)));
        let mut q = transform.quaternion_xyzw();
        let len = q.iter().map(|c| c * c).sum::<Real>().sqrt();
        q = if len.is_finite() && len > 0.0 {
            q.map(|c| c / len)
        } else {
            [0.0, 0.0, 0.0, 1.0]
        };
        if let Some(p) = previous {
            let dot: Real = p.iter().zip(&q).map(|(a, b)| a * b).sum();
            if dot < 0.0 {
                q = q.map(|c| -c);
            }
        }
        previous = Some(q);
        rotations.push(q.map(|c| c as f32));
    }
    (translations, rotations)
}

/// Key times as f32: non-negative and strictly increasing (see the module
/// documentation).
fn key_times(times: impl Iterator<Item = Real>) -> Vec<f32> {
    let times: Vec<Real> = times.collect();
    let shift = times
        .first()
        .map_or(0.0, |&t| if t < 0.0 { -t } else { 0.0 });
    let mut keys: Vec<f32> = Vec::with_capacity(times.len());
    for t in times {
        let t = t + shift;
        let mut key = if t.is_finite() && t > 0.0 {
            t as f32
        } else {
            0.0
        };
        if let Some(&last) = keys.last() {
            if !(key > last) {
                // The next f32 after `last` (non-negative, so one more in its bits).
                key = f32::from_bits(last.to_bits() + 1);
            }
        }
        keys.push(key);
    }
    keys
}

/// A glTF document under construction and its binary buffer.
struct Document {
    root: json::Root,
    bin: Vec<u8>,
}

impl Document {
    fn new() -> Self {
        let root = json::Root {
            asset: json::Asset {
                generator: Some(format!("rigidity {}", env!("CARGO_PKG_VERSION"))),
                ..Default::default()
            },
            ..Default::default()
        };
        Self {
            root,
            bin: Vec::new(),
        }
    }

    /// Appends a buffer view over `bytes`, 4-byte aligned.
    fn view(&mut self, bytes: &[u8], target: Option<buffer::Target>) -> Index<View> {
        pad_to_four(&mut self.bin);
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(View {
            buffer: Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    /// An accessor over its own view.
    fn accessor(
        &mut self,
        bytes: &[u8],
        count: usize,
        component: ComponentType,
        type_: Type,
        target: Option<buffer::Target>,
        bounds: Option<(json::Value, json::Value)>,
    ) -> Index<json::Accessor> {
        let view = self.view(bytes, target);
        let (min, max) = bounds.unzip();
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Checked::Valid(GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(type_),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    /// An f32 accessor of `N`-component elements; with `bounds`, its min and max.
    fn f32_accessor<const N: usize>(
        &mut self,
        elements: &[[f32; N]],
        type_: Type,
        target: Option<buffer::Target>,
        bounds: bool,
    ) -> Index<json::Accessor> {
        let bytes: Vec<u8> = elements
            .iter()
            .flatten()
            .flat_map(|c| c.to_le_bytes())
            .collect();
        let bounds = bounds.then(|| f32_bounds(elements));
        self.accessor(
            &bytes,
            elements.len(),
            ComponentType::F32,
            type_,
            target,
            bounds,
        )
    }

    /// `JOINTS_0`: unsigned bytes when every part index fits, else unsigned shorts.
    fn joints(&mut self, influences: &[Influences], parts: usize) -> Index<json::Accessor> {
        let (component, bytes): (ComponentType, Vec<u8>) = if parts <= 256 {
            let bytes = influences
                .iter()
                .flat_map(|i| i.joints.map(|j| u8::try_from(j).unwrap_or(0)))
                .collect();
            (ComponentType::U8, bytes)
        } else {
            let bytes = influences
                .iter()
                .flat_map(|i| i.joints)
                .flat_map(|j| u16::try_from(j).unwrap_or(0).to_le_bytes())
                .collect();
            (ComponentType::U16, bytes)
        };
        self.accessor(
            &bytes,
            influences.len(),
            component,
            Type::Vec4,
            Some(buffer::Target::ArrayBuffer),
            None,
        )
    }

    /// `POSITION` and `NORMAL` of a mesh with at least one vertex.
    fn mesh_attributes(
        &mut self,
        mesh: &Mesh,
    ) -> BTreeMap<Checked<Semantic>, Index<json::Accessor>> {
        let positions: Vec<[f32; 3]> = mesh.vertices.iter().map(to_f32).collect();
        let normals: Vec<[f32; 3]> = vertex_normals(mesh).iter().map(to_f32).collect();
        let target = Some(buffer::Target::ArrayBuffer);
        BTreeMap::from([
            (
                Checked::Valid(Semantic::Positions),
                self.f32_accessor(&positions, Type::Vec3, target, true),
            ),
            (
                Checked::Valid(Semantic::Normals),
                self.f32_accessor(&normals, Type::Vec3, target, false),
            ),
        ])
    }

    /// The indices of a mesh: u16 when every index fits (65535 is the primitive-restart
    /// value, so up to 65535 vertices), else u32. `None` without triangles.
    fn indices(&mut self, mesh: &Mesh) -> Option<Index<json::Accessor>> {
        if mesh.triangles.is_empty() {
            return None;
        }
        let flat = mesh.triangles.iter().flatten();
        let count = mesh.triangles.len() * 3;
        let target = Some(buffer::Target::ElementArrayBuffer);
        let accessor = if mesh.vertices.len() <= usize::from(u16::MAX) {
            let bytes: Vec<u8> = flat
                .flat_map(|&i| u16::try_from(i).unwrap_or(u16::MAX).to_le_bytes())
                .collect();
            self.accessor(
                &bytes,
                count,
                ComponentType::U16,
                Type::Scalar,
                target,
                None,
            )
        } else {
            let bytes: Vec<u8> = flat.flat_map(|i| i.to_le_bytes()).collect();
            self.accessor(
                &bytes,
                count,
                ComponentType::U32,
                Type::Scalar,
                target,
                None,
            )
        };
        Some(accessor)
    }

    /// A one-primitive mesh: triangles, or points when the mesh has none.
    fn mesh(
        &mut self,
        name: &str,
        attributes: BTreeMap<Checked<Semantic>, Index<json::Accessor>>,
        mesh: &Mesh,
        material: Index<json::Material>,
    ) -> Option<Index<json::Mesh>> {
        let indices = self.indices(mesh);
        let mode = if indices.is_some() {
            Mode::Triangles
        } else {
            Mode::Points
        };
        Some(self.root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(name.into()),
            primitives: vec![Primitive {
                attributes,
                extensions: None,
                extras: Default::default(),
                indices,
                material: Some(material),
                mode: Checked::Valid(mode),
                targets: None,
            }],
            weights: None,
        }))
    }

    /// A simple, matte, double-sided PBR material.
    fn material(&mut self, name: &str, base_color: [f32; 4]) -> Index<json::Material> {
        self.root.push(json::Material {
            name: Some(name.into()),
            double_sided: true,
            pbr_metallic_roughness: PbrMetallicRoughness {
                base_color_factor: PbrBaseColorFactor(base_color),
                metallic_factor: StrengthFactor(0.0),
                roughness_factor: StrengthFactor(0.8),
                ..Default::default()
            },
            ..Default::default()
        })
    }

    /// The animation of the joints: translation and rotation keys at every processed
    /// frame. Nothing without frames.
    fn animation(&mut self, output: &SolverOutput, means: &[Vec3], joints: &[Index<json::Node>]) {
        if output.frames.is_empty() {
            return;
        }
        let times: Vec<[f32; 1]> = key_times(output.frames.iter().map(|f| f.time))
            .into_iter()
            .map(|t| [t])
            .collect();
        let input = self.f32_accessor(&times, Type::Scalar, None, true);
        let mut samplers = Vec::with_capacity(2 * joints.len());
        let mut channels = Vec::with_capacity(2 * joints.len());
        for (k, (&joint, mean)) in joints.iter().zip(means).enumerate() {
            let transforms: Vec<RigidTransform> = output
                .frames
                .iter()
                .map(|f| f.transforms.get(k).copied().unwrap_or_default())
                .collect();
            let (translations, rotations) = joint_keys(&transforms, mean);
            let outputs = [
                (
                    Property::Translation,
                    self.f32_accessor(&translations, Type::Vec3, None, false),
                ),
                (
                    Property::Rotation,
                    self.f32_accessor(&rotations, Type::Vec4, None, false),
                ),
            ];
            for (property, output) in outputs {
                let sampler = Index::push(
                    &mut samplers,
                    Sampler {
                        extensions: None,
                        extras: Default::default(),
                        input,
                        interpolation: Checked::Valid(Interpolation::Linear),
                        output,
                    },
                );
                channels.push(Channel {
                    sampler,
                    target: Target {
                        extensions: None,
                        extras: Default::default(),
                        node: joint,
                        path: Checked::Valid(property),
                    },
                    extensions: None,
                    extras: Default::default(),
                });
            }
        }
        self.root.push(json::Animation {
            extensions: None,
            extras: Default::default(),
            channels,
            name: Some("parts".into()),
            samplers,
        });
    }

    /// The default scene, with these root nodes.
    fn scene(&mut self, nodes: Vec<Index<json::Node>>) {
        let scene = self.root.push(json::Scene {
            extensions: None,
            extras: Default::default(),
            name: Some("scene".into()),
            nodes,
        });
        self.root.scene = Some(scene);
    }

    /// The GLB: the JSON chunk and the buffer as the BIN chunk.
    fn into_glb(mut self) -> Vec<u8> {
        pad_to_four(&mut self.bin);
        if !self.bin.is_empty() {
            self.root.push(json::Buffer {
                byte_length: USize64::from(self.bin.len()),
                name: None,
                uri: None,
                extensions: None,
                extras: Default::default(),
            });
        }
        // Serialising this model cannot fail: every `Checked` is `Valid`, every map key a
        // string, and serde_json writes non-finite floats as null rather than failing.
        let json = self
            .root
            .to_vec()
            .expect("the glTF JSON model always serialises");
        let glb = Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                // Glb::to_vec computes the length itself.
                length: 0,
            },
            json: json.into(),
            bin: (!self.bin.is_empty()).then_some(self.bin.into()),
        };
        glb.to_vec().expect("writing a GLB into memory cannot fail")
    }
}

fn pad_to_four(bytes: &mut Vec<u8>) {
    while bytes.len() % 4 != 0 {
        bytes.push(0);
    }
}

/// Component-wise min and max of f32 elements, as JSON arrays.
fn f32_bounds<const N: usize>(elements: &[[f32; N]]) -> (json::Value, json::Value) {
    let mut min = [f32::INFINITY; N];
    let mut max = [f32::NEG_INFINITY; N];
    for e in elements {
        for c in 0..N {
            min[c] = min[c].min(e[c]);
            max[c] = max[c].max(e[c]);
        }
    }
    let to_json =
        |a: [f32; N]| json::Value::from(a.iter().map(|&c| f64::from(c)).collect::<Vec<_>>());
    (to_json(min), to_json(max))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::sync::OnceLock;

    use gltf::animation::util::ReadOutputs;
    use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector4};

    use super::*;
    use crate::solver::{Silent, SolverParams, solve};
    use crate::synth::{SynthOptions, SynthSequence, cylinder};

    /// A solved cylinder sequence.
    struct Run {
        seq: SynthSequence,
        out: SolverOutput,
    }

    fn solved(clusters: usize) -> Run {
        let seq = cylinder(&SynthOptions::default());
        let params = SolverParams {
            clusters: crate::solver::Clusters::Count(clusters),
            window: 3,
            ..Default::default()
        };
        let out = solve(&seq.mesh, &seq.frames, &params, &mut Silent).expect("the cylinder solves");
        Run { seq, out }
    }

    /// K = 3: the cylinder's true part count, so the top four are all of β.
    fn run_k3() -> &'static Run {
        static RUN: OnceLock<Run> = OnceLock::new();
        RUN.get_or_init(|| solved(3))
    }

    /// K = 20: more parts than influences, so the top-4 selection matters.
    fn run_k20() -> &'static Run {
        static RUN: OnceLock<Run> = OnceLock::new();
        RUN.get_or_init(|| solved(20))
    }

    /// One animation channel read back: the keys of one property of one node.
    #[derive(Debug)]
    struct Track {
        times: Vec<f32>,
        values: Vec<[f32; 4]>,
    }

    /// What the tests read back from a GLB, through the `gltf` crate's own readers.
    #[derive(Debug)]
    struct Readback {
        positions: Vec<[f32; 3]>,
        normals: Vec<[f32; 3]>,
        indices: Vec<u32>,
        joints: Vec<[u16; 4]>,
        weights: Vec<[f32; 4]>,
        colors: Option<Vec<[f32; 3]>>,
        /// Skin joint j → node index.
        joint_nodes: Vec<usize>,
        inverse_binds: Vec<Matrix4<f64>>,
        /// Node → parent.
        parents: Vec<Option<usize>>,
        /// Node → rest (translation, rotation xyzw, scale).
        rest: Vec<([f32; 3], [f32; 4], [f32; 3])>,
        /// (node, "translation" | "rotation") → keys.
        tracks: BTreeMap<(usize, &'static str), Track>,
        channel_count: usize,
        scene_roots: Vec<usize>,
        skinned_node: usize,
    }

    fn matrix(m: [[f32; 4]; 4]) -> Matrix4<f64> {
        // gltf gives columns.
        Matrix4::from_fn(|r, c| f64::from(m[c][r]))
    }

    fn trs(t: [f32; 3], r: [f32; 4], s: [f32; 3]) -> Matrix4<f64> {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(r[3]),
            f64::from(r[0]),
            f64::from(r[1]),
            f64::from(r[2]),
        ));
        let mut m = q.to_homogeneous();
        for c in 0..3 {
            for row in 0..3 {
                m[(row, c)] *= f64::from(s[c]);
            }
            m[(c, 3)] = f64::from(t[c]);
        }
        m
    }

    fn read_back(glb: &[u8]) -> Readback {
        let gltf = gltf::Gltf::from_slice(glb).expect("the gltf crate reads and validates it");
        let blob = gltf.blob.as_deref();
        let buffers = |_: gltf::Buffer| blob;
        let node = gltf
            .nodes()
            .find(|n| n.skin().is_some())
            .expect("a skinned node");
        let primitive = node
            .mesh()
            .expect("the skinned node has a mesh")
            .primitives()
            .next()
            .expect("one primitive");
        let reader = primitive.reader(buffers);
        let skin = node.skin().expect("a skin");
        let mut parents = vec![None; gltf.nodes().len()];
        for n in gltf.nodes() {
            for c in n.children() {
                parents[c.index()] = Some(n.index());
            }
        }
        let mut tracks = BTreeMap::new();
        let mut channel_count = 0;
        for animation in gltf.animations() {
            for channel in animation.channels() {
                channel_count += 1;
                let r = channel.reader(buffers);
                let times: Vec<f32> = r.read_inputs().expect("inputs").collect();
                let (path, values): (&'static str, Vec<[f32; 4]>) =
                    match r.read_outputs().expect("outputs") {
                        ReadOutputs::Translations(t) => {
                            ("translation", t.map(|[x, y, z]| [x, y, z, 0.0]).collect())
                        }
                        ReadOutputs::Rotations(q) => ("rotation", q.into_f32().collect()),
                        _ => panic!("only translation and rotation channels are written"),
                    };
                tracks.insert(
                    (channel.target().node().index(), path),
                    Track { times, values },
                );
            }
        }
        Readback {
            positions: reader.read_positions().expect("POSITION").collect(),
            normals: reader.read_normals().expect("NORMAL").collect(),
            indices: reader.read_indices().expect("indices").into_u32().collect(),
            joints: reader
                .read_joints(0)
                .expect("JOINTS_0")
                .into_u16()
                .collect(),
            weights: reader
                .read_weights(0)
                .expect("WEIGHTS_0")
                .into_f32()
                .collect(),
            colors: reader.read_colors(0).map(|c| c.into_rgb_f32().collect()),
            joint_nodes: skin.joints().map(|j| j.index()).collect(),
            inverse_binds: skin
                .reader(buffers)
                .read_inverse_bind_matrices()
                .expect("inverse bind matrices")
                .map(matrix)
                .collect(),
            parents,
            rest: gltf.nodes().map(|n| n.transform().decomposed()).collect(),
            tracks,
            channel_count,
            scene_roots: gltf
                .default_scene()
                .expect("a default scene")
                .nodes()
                .map(|n| n.index())
                .collect(),
            skinned_node: node.index(),
        }
    }

    impl Readback {
        /// Local matrix of `node` at key `f` (its rest TRS where it is not animated).
        fn local(&self, node: usize, f: usize) -> Matrix4<f64> {
            let (mut t, mut r, s) = self.rest[node];
            if let Some(track) = self.tracks.get(&(node, "translation")) {
                let [x, y, z, _] = track.values[f];
                t = [x, y, z];
            }
            if let Some(track) = self.tracks.get(&(node, "rotation")) {
                r = track.values[f];
            }
            trs(t, r, s)
        }

        fn world(&self, node: usize, f: usize) -> Matrix4<f64> {
            let local = self.local(node, f);
            match self.parents[node] {
                Some(parent) => self.world(parent, f) * local,
                None => local,
            }
        }

        /// Linear-blend skinning of every vertex at key `f`, as a viewer does it.
        fn skinned(&self, f: usize) -> Vec<Vec3> {
            let joint_matrices: Vec<Matrix4<f64>> = self
                .joint_nodes
                .iter()
                .zip(&self.inverse_binds)
                .map(|(&node, ibm)| self.world(node, f) * ibm)
                .collect();
            self.positions
                .iter()
                .zip(self.joints.iter().zip(&self.weights))
                .map(|(p, (j, w))| {
                    let x = Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
                    let y: Vector4<f64> = (0..4)
                        .map(|i| joint_matrices[usize::from(j[i])] * x * f64::from(w[i]))
                        .sum();
                    Vec3::new(y.x, y.y, y.z)
                })
                .collect()
        }
    }

    fn max_distance(a: &[Vec3], b: &[Vec3]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).norm())
            .fold(0.0, f64::max)
    }

    /// `Σ_{top 4} ŵ_k (R_k X + t_k)` straight from the solver output, in f64.
    fn top_four_blend(run: &Run, f: usize) -> Vec<Vec3> {
        let frame = &run.out.frames[f];
        run.seq
            .mesh
            .vertices
            .iter()
            .enumerate()
            .map(|(v, x)| {
                let row = run.out.beta_row(v);
                let mut order: Vec<usize> = (0..row.len()).collect();
                order.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
                order.truncate(INFLUENCES);
                let total: f64 = order.iter().map(|&k| row[k]).sum();
                order
                    .iter()
                    .map(|&k| frame.transforms[k].apply(x) * (row[k] / total))
                    .sum()
            })
            .collect()
    }

    #[test]
    fn skinned_glb_has_the_structure_of_the_result() {
        let run = run_k3();
        let (mesh, out) = (&run.seq.mesh, &run.out);
        let back = read_back(&write_skinned_glb(mesh, out));
        let vertices = mesh.vertices.len();
        assert_eq!(back.positions.len(), vertices);
        assert_eq!(back.normals.len(), vertices);
        assert_eq!(back.joints.len(), vertices);
        assert_eq!(back.weights.len(), vertices);
        assert_eq!(back.colors.as_ref().map(Vec::len), Some(vertices));
        assert_eq!(back.indices.len(), 3 * mesh.triangles.len());
        let flat: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        assert_eq!(back.indices, flat);
        for (p, x) in back.positions.iter().zip(&mesh.vertices) {
            assert_eq!(*p, to_f32(x));
        }

        // One joint per part, at the part centroid, with the inverse translation bound.
        assert_eq!(back.joint_nodes.len(), out.clusters);
        for (k, &node) in back.joint_nodes.iter().enumerate() {
            let mean = out.parts[k].mean;
            assert_eq!(
                back.rest[node].0,
                to_f32(&mean),
                "joint {k} rest translation"
            );
            let ibm = back.inverse_binds[k];
            let expected = Matrix4::new_translation(&-mean);
            assert!((ibm - expected).abs().max() < 1e-5, "joint {k} IBM {ibm}");
        }

        // The skinned node has no transform and is a scene root beside the skeleton root.
        let skinned = back.skinned_node;
        assert_eq!(back.parents[skinned], None);
        assert_eq!(
            back.rest[skinned],
            ([0.0; 3], [0.0, 0.0, 0.0, 1.0], [1.0; 3])
        );
        assert!(back.scene_roots.contains(&skinned));
        let skeleton = back.parents[back.joint_nodes[0]].expect("joints have a parent");
        assert!(
            back.joint_nodes
                .iter()
                .all(|&j| back.parents[j] == Some(skeleton))
        );
        assert!(back.scene_roots.contains(&skeleton));
        assert_eq!(
            back.rest[skeleton],
            ([0.0; 3], [0.0, 0.0, 0.0, 1.0], [1.0; 3])
        );

        // 2K channels, one key per frame, at the frame times.
        assert_eq!(back.channel_count, 2 * out.clusters);
        let times: Vec<f32> = out.frames.iter().map(|f| f.time as f32).collect();
        for &node in &back.joint_nodes {
            for path in ["translation", "rotation"] {
                let track = &back.tracks[&(node, path)];
                assert_eq!(track.times, times, "node {node} {path}");
                assert_eq!(track.values.len(), out.frames.len());
            }
        }
    }

    #[test]
    fn skinning_at_key_times_reproduces_the_deformed_mesh() {
        let run = run_k3();
        let back = read_back(&write_skinned_glb(&run.seq.mesh, &run.out));
        let diagonal = run.seq.mesh.bbox().diagonal();
        let mut worst: f64 = 0.0;
        for (f, frame) in run.out.frames.iter().enumerate() {
            let error = max_distance(&back.skinned(f), &frame.deformed) / diagonal;
            assert!(error <= 1e-4, "frame {f}: {error:e} of the diagonal");
            worst = worst.max(error);
        }
        println!("K=3: max |LBS(GLB) − deformed| = {worst:e} of the bbox diagonal");
    }

    #[test]
    fn with_twenty_parts_the_glb_is_the_top_four_blend() {
        let run = run_k20();
        let back = read_back(&write_skinned_glb(&run.seq.mesh, &run.out));
        assert_eq!(back.joint_nodes.len(), 20);
        assert_eq!(back.channel_count, 40);
        let diagonal = run.seq.mesh.bbox().diagonal();
        let (mut to_top_four, mut to_deformed): (f64, f64) = (0.0, 0.0);
        for (f, frame) in run.out.frames.iter().enumerate() {
            let skinned = back.skinned(f);
            let error = max_distance(&skinned, &top_four_blend(run, f)) / diagonal;
            assert!(error <= 1e-4, "frame {f}: {error:e} of the diagonal");
            to_top_four = to_top_four.max(error);
            to_deformed = to_deformed.max(max_distance(&skinned, &frame.deformed) / diagonal);
        }
        let left_out = (0..run.out.vertex_count)
            .map(|v| {
                let mut row = run.out.beta_row(v).to_vec();
                row.sort_by(|a, b| b.total_cmp(a));
                row[INFLUENCES..].iter().sum::<f64>()
            })
            .fold(0.0, f64::max);
        let active = run
            .out
            .parts
            .iter()
            .filter(|p| p.status == crate::solver::PartStatus::Active)
            .count();
        println!(
            "K=20 ({active} parts active): max |LBS(GLB) − top-4 blend| = {to_top_four:e}, \
             max |LBS(GLB) − deformed (full β)| = {to_deformed:e} of the bbox diagonal; \
             largest β mass outside a vertex's top 4: {left_out:e}"
        );
    }

    #[test]
    fn weights_are_the_renormalised_top_four_of_beta() {
        let run = run_k20();
        let back = read_back(&write_skinned_glb(&run.seq.mesh, &run.out));
        for (v, (joints, weights)) in back.joints.iter().zip(&back.weights).enumerate() {
            let sum: f32 = weights.iter().sum();
            assert!(
                (sum - 1.0).abs() <= 1e-6,
                "vertex {v}: weights sum to {sum}"
            );
            let row = run.out.beta_row(v);
            let used: Vec<usize> = (0..4)
                .filter(|&i| weights[i] > 0.0)
                .map(|i| usize::from(joints[i]))
                .collect();
            let total: f64 = used.iter().map(|&k| row[k]).sum();
            for i in 0..4 {
                let k = usize::from(joints[i]);
                if weights[i] == 0.0 {
                    assert_eq!(joints[i], 0, "vertex {v}: unused slot {i} names a joint");
                    continue;
                }
                // Every chosen part outweighs every part left out.
                let weakest_chosen = row[k];
                for (other, &b) in row.iter().enumerate() {
                    if !used.contains(&other) {
                        assert!(
                            b <= weakest_chosen,
                            "vertex {v}: part {other} ({b}) left out"
                        );
                    }
                }
                let expected = row[k] / total;
                assert!(
                    (f64::from(weights[i]) - expected).abs() <= 1e-6,
                    "vertex {v} slot {i}: weight {} ≠ {expected}",
                    weights[i]
                );
            }
            // Strongest first.
            assert!(
                weights.windows(2).all(|w| w[0] >= w[1]),
                "vertex {v}: {weights:?}"
            );
        }
    }

    #[test]
    fn colours_follow_the_most_likely_part() {
        let run = run_k3();
        let back = read_back(&write_skinned_glb(&run.seq.mesh, &run.out));
        let colors = back.colors.expect("COLOR_0 by default");
        for (v, (color, label)) in colors.iter().zip(run.out.labels()).enumerate() {
            assert_eq!(*color, part_color(label), "vertex {v}");
        }
        let plain = write_skinned_glb_with(
            &run.seq.mesh,
            &run.out,
            &SkinnedOptions { part_colors: false },
        );
        assert!(read_back(&plain).colors.is_none());
    }

    #[test]
    fn part_colours_are_distinct() {
        let colors: Vec<[f32; 3]> = (0..300).map(part_color).collect();
        for (a, ca) in colors.iter().enumerate() {
            assert!(
                ca.iter().all(|c| (0.0..=1.0).contains(c)),
                "part {a}: {ca:?}"
            );
            for (b, cb) in colors.iter().enumerate().skip(a + 1) {
                assert_ne!(ca, cb, "parts {a} and {b}");
            }
        }
    }

    #[test]
    fn normals_are_area_weighted_and_unit() {
        // Two triangles in z = 0 and a big one in x = 0 sharing vertex 0; vertex 5 is on
        // no triangle.
        let mesh = Mesh {
            vertices: vec![
                Vec3::zeros(),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
                Vec3::new(0.0, 3.0, 0.0),
                Vec3::new(0.0, 0.0, 3.0),
                Vec3::new(5.0, 5.0, 5.0),
            ],
            triangles: vec![[0, 1, 2], [0, 3, 4], [0, 1, 9]],
        };
        let normals = vertex_normals(&mesh);
        assert!((normals[1] - Vec3::z()).norm() < 1e-12);
        assert!((normals[3] - Vec3::x()).norm() < 1e-12);
        // Vertex 0: area 0.5 along +z, area 4.5 along +x.
        let expected = Vec3::new(9.0, 0.0, 1.0).normalize();
        assert!((normals[0] - expected).norm() < 1e-12, "{}", normals[0]);
        assert_eq!(normals[5], Vec3::y());
        assert!(normals.iter().all(|n| (n.norm() - 1.0).abs() < 1e-12));
    }

    #[test]
    fn influences_of_odd_rows() {
        let none = Influences::of(None);
        assert_eq!((none.joints, none.weights), ([0; 4], [1.0, 0.0, 0.0, 0.0]));
        let zero = Influences::of(Some(&[0.0, -1.0, f64::NAN]));
        assert_eq!(zero.weights, [1.0, 0.0, 0.0, 0.0]);
        let two = Influences::of(Some(&[0.0, 0.25, f64::NAN, 0.75, -0.5]));
        assert_eq!(two.joints, [3, 1, 0, 0]);
        assert_eq!(two.weights, [0.75, 0.25, 0.0, 0.0]);
        let ties = Influences::of(Some(&[0.2; 5]));
        assert_eq!(ties.joints, [0, 1, 2, 3]);
        assert_eq!(ties.weights.iter().sum::<f32>(), 1.0);
        // Thirds do not sum to 1 in f32 without the fix on the largest.
        let thirds = Influences::of(Some(&[1.0, 1.0, 1.0]));
        assert_eq!(
            thirds.weights.iter().sum::<f32>(),
            1.0,
            "{:?}",
            thirds.weights
        );
        let sevenths = Influences::of(Some(&[3.0, 2.0, 1.0, 1.0, 0.0]));
        assert_eq!(
            sevenths.weights.iter().sum::<f32>(),
            1.0,
            "{:?}",
            sevenths.weights
        );
    }

    #[test]
    fn key_times_are_non_negative_and_strictly_increasing() {
        assert_eq!(key_times([0.0, 0.5, 1.25].into_iter()), [0.0, 0.5, 1.25]);
        assert_eq!(key_times([-1.0, 0.0, 2.0].into_iter()), [0.0, 1.0, 3.0]);
        let equal = key_times([1.0, 1.0, 1.0].into_iter());
        assert!(equal.windows(2).all(|w| w[0] < w[1]), "{equal:?}");
        // Distinct in f64, equal once rounded to f32.
        let big = key_times([1e7, 1e7 + 0.01, 1e7 + 0.02].into_iter());
        assert!(big.windows(2).all(|w| w[0] < w[1]), "{big:?}");
    }

    #[test]
    fn rotation_keys_stay_in_one_hemisphere() {
        let half_turns: Vec<RigidTransform> = (0..12)
            .map(|i| RigidTransform {
                rotation: UnitQuaternion::from_axis_angle(&Vec3::z_axis(), 0.6 * f64::from(i)),
                translation: Vec3::new(f64::from(i), 0.0, 0.0),
            })
            .collect();
        let mean = Vec3::new(1.0, 2.0, 3.0);
        let (translations, rotations) = joint_keys(&half_turns, &mean);
        for (i, (t, transform)) in translations.iter().zip(&half_turns).enumerate() {
            let expected = to_f32(&transform.apply(&mean));
            assert_eq!(*t, expected, "key {i}");
        }
        for (i, pair) in rotations.windows(2).enumerate() {
            let dot: f32 = pair[0].iter().zip(&pair[1]).map(|(a, b)| a * b).sum();
            assert!(dot >= 0.0, "keys {i} and {}: dot {dot}", i + 1);
        }
        for q in &rotations {
            let len: f32 = q.iter().map(|c| c * c).sum::<f32>().sqrt();
            assert!((len - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn mesh_glb_holds_the_mesh() {
        let mesh = &run_k3().seq.mesh;
        let glb = write_mesh_glb(mesh);
        let gltf = gltf::Gltf::from_slice(&glb).expect("the gltf crate reads it");
        assert_eq!(gltf.nodes().len(), 1);
        assert_eq!(gltf.scenes().len(), 1);
        assert_eq!(gltf.skins().len() + gltf.animations().len(), 0);
        let blob = gltf.blob.as_deref();
        let primitive = gltf
            .meshes()
            .next()
            .expect("a mesh")
            .primitives()
            .next()
            .expect("a primitive");
        let reader = primitive.reader(|_| blob);
        let positions: Vec<[f32; 3]> = reader.read_positions().expect("POSITION").collect();
        assert_eq!(positions.len(), mesh.vertices.len());
        assert_eq!(
            reader.read_normals().expect("NORMAL").count(),
            mesh.vertices.len()
        );
        let indices = primitive.indices().expect("indices");
        assert_eq!(indices.data_type(), gltf::accessor::DataType::U16);
        assert_eq!(indices.count(), 3 * mesh.triangles.len());
        let bounds = primitive.bounding_box();
        let bbox = mesh.bbox();
        assert_eq!(bounds.min, to_f32(&bbox.min));
        assert_eq!(bounds.max, to_f32(&bbox.max));
        assert!(String::from_utf8_lossy(&glb).contains(&format!(
            "\"generator\":\"rigidity {}\"",
            env!("CARGO_PKG_VERSION")
        )));
    }

    #[test]
    fn large_meshes_get_u32_indices_and_many_parts_u16_joints() {
        let vertices: Vec<Vec3> = (0..70_000)
            .map(|i| Vec3::new(f64::from(i), 0.0, 0.0))
            .collect();
        let mesh = Mesh {
            triangles: vec![[0, 1, 69_999]],
            vertices,
        };
        let gltf = gltf::Gltf::from_slice(&write_mesh_glb(&mesh)).expect("readable");
        let primitive = gltf
            .meshes()
            .next()
            .and_then(|m| m.primitives().next())
            .expect("a primitive");
        assert_eq!(
            primitive.indices().map(|i| i.data_type()),
            Some(gltf::accessor::DataType::U32)
        );

        let parts = 300;
        let output = synthetic_output(&run_k3().seq.mesh, parts, &[0.0, 0.1]);
        let back = read_back(&write_skinned_glb(&run_k3().seq.mesh, &output));
        assert_eq!(back.joint_nodes.len(), parts);
        assert!(back.joints.iter().flatten().any(|&j| j >= 256));
    }

    /// A result with `parts` parts on `mesh`: vertex v owned by part v mod parts, shared
    /// with part (v + 1) mod parts; every part translated by its index along x per second.
    fn synthetic_output(mesh: &Mesh, parts: usize, times: &[f64]) -> SolverOutput {
        let run = run_k3();
        let template = &run.out;
        let vertex_count = mesh.vertices.len();
        let mut beta = vec![0.0; vertex_count * parts];
        for v in 0..vertex_count {
            beta[v * parts + v % parts] = 0.7;
            beta[v * parts + (v + 1) % parts] += 0.3;
        }
        let frames = times
            .iter()
            .enumerate()
            .map(|(i, &time)| crate::solver::FrameResult {
                index: i,
                time,
                transforms: (0..parts)
                    .map(|k| RigidTransform {
                        rotation: UnitQuaternion::identity(),
                        translation: Vec3::new(time * k as f64, 0.0, 0.0),
                    })
                    .collect(),
                ..template.frames[0].clone()
            })
            .collect();
        SolverOutput {
            vertex_count,
            clusters: parts,
            parts: (0..parts).map(|_| template.parts[0].clone()).collect(),
            beta,
            frames,
            events: Vec::new(),
            seed: 0,
            restarts: Vec::new(),
        }
    }

    #[test]
    fn degenerate_inputs_still_give_readable_files() {
        let empty = Mesh {
            vertices: Vec::new(),
            triangles: Vec::new(),
        };
        assert!(gltf::Gltf::from_slice(&write_mesh_glb(&empty)).is_ok());
        let points = Mesh {
            vertices: vec![Vec3::zeros(), Vec3::x()],
            triangles: Vec::new(),
        };
        assert!(gltf::Gltf::from_slice(&write_mesh_glb(&points)).is_ok());
        // A result for a smaller mesh, and one without frames.
        let mesh = &run_k3().seq.mesh;
        let mut short = synthetic_output(mesh, 2, &[0.0, 1.0]);
        short.beta.truncate(10);
        let back = read_back(&write_skinned_glb(mesh, &short));
        assert_eq!(back.weights[100], [1.0, 0.0, 0.0, 0.0]);
        let still = synthetic_output(mesh, 2, &[]);
        assert!(gltf::Gltf::from_slice(&write_skinned_glb(mesh, &still)).is_ok());
    }
}
