//! Loading a glTF document from bytes, and reading its accessors with every bound checked
//! before anything is allocated.
//!
//! The `gltf` crate's own accessor iterators trust the file (an accessor of count 0
//! underflows, a count of 10⁹ is multiplied without a check); hostile uploads must not
//! reach them, so accessors are read here.

use base64::Engine;
use gltf::accessor::{DataType, Dimensions};
use gltf::buffer::Source;
use gltf::{Accessor, Document, Gltf};

use crate::io::InputError;

/// Extensions a file may require without changing its geometry: materials and textures
/// only. Everything else (Draco, meshopt, quantisation, …) is refused.
const GEOMETRY_NEUTRAL_EXTENSIONS: &[&str] = &[
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_pbrSpecularGlossiness",
    "KHR_materials_specular",
    "KHR_materials_transmission",
    "KHR_materials_unlit",
    "KHR_materials_volume",
    "KHR_texture_transform",
];

/// A parsed document and the bytes of each of its buffers, by buffer index.
#[derive(Debug)]
pub(crate) struct Loaded {
    pub document: Document,
    pub buffers: Vec<Vec<u8>>,
}

/// Parses a `.glb` or a `.gltf` (JSON) and resolves its buffers: the GLB's BIN chunk and
/// `data:` URIs. External URIs are refused: an upload is one file.
pub(crate) fn load(bytes: &[u8]) -> Result<Loaded, InputError> {
    if bytes.is_empty() {
        return Err(InputError::whole(
            "the body is empty; expected a .glb or a .gltf",
        ));
    }
    let invalid = |e: gltf::Error| InputError::whole(format!("not a valid glTF 2.0 file: {e}"));
    check_glb_header(bytes)?;
    let Gltf { document, blob } = Gltf::from_slice_without_validation(bytes).map_err(invalid)?;
    let root = document.into_json();
    check_position_indices(&root)?;
    check_animation_targets(&root)?;
    for ext in &root.extensions_required {
        if !GEOMETRY_NEUTRAL_EXTENSIONS.contains(&ext.as_str()) {
            return Err(InputError::at(
                "extensionsRequired",
                format!(
                    "the required extension {ext} is not supported (compressed or quantised geometry cannot be read; export without it)"
                ),
            ));
        }
    }
    let document = Document::from_json(root).map_err(invalid)?;
    let mut blob = blob;
    let mut buffers = Vec::with_capacity(document.buffers().len());
    for buffer in document.buffers() {
        let location = format!("buffer {}", buffer.index());
        let data = match buffer.source() {
            Source::Bin => blob.take().ok_or_else(|| {
                InputError::at(&location, "refers to the GLB's BIN chunk, but the file has none")
            })?,
            Source::Uri(uri) => decode_data_uri(uri).ok_or_else(|| {
                InputError::at(
                    &location,
                    format!(
                        "external URI {:?} refused: upload one file (a .glb, or a .gltf whose buffers are embedded as base64 data: URIs)",
                        truncate(uri, 80)
                    ),
                )
            })??,
        };
        if data.len() < buffer.length() {
            return Err(InputError::at(
                location,
                format!(
                    "declares byteLength {} but holds {} bytes",
                    buffer.length(),
                    data.len()
                ),
            ));
        }
        buffers.push(data);
    }
    Ok(Loaded { document, buffers })
}

/// gltf-json's validation indexes the accessor array with a primitive's POSITION index
/// unchecked (and panics on a bad one): check it first.
fn check_position_indices(root: &gltf::json::Root) -> Result<(), InputError> {
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let position = gltf::json::validation::Checked::Valid(gltf::Semantic::Positions);
            if let Some(index) = primitive.attributes.get(&position) {
                if index.value() >= root.accessors.len() {
                    return Err(InputError::at(
                        format!("mesh {m}, primitive {p}, attribute POSITION"),
                        format!(
                            "names accessor {}, but the file has {} accessors",
                            index.value(),
                            root.accessors.len()
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// The gltf crate subtracts the header size from a GLB's declared length unchecked (an
/// overflow panic under debug assertions): refuse a declared length below the header.
fn check_glb_header(bytes: &[u8]) -> Result<(), InputError> {
    if !bytes.starts_with(b"glTF") {
        return Ok(());
    }
    let declared = bytes
        .get(8..12)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    match declared {
        Some(length) if length >= 20 => Ok(()),
        Some(length) => Err(InputError::at(
            "GLB header",
            format!(
                "declares a total length of {length} bytes, less than a header and one chunk header (20)"
            ),
        )),
        None => Err(InputError::at(
            "GLB header",
            "the file ends inside the 12-byte header",
        )),
    }
}

/// gltf-json's validation does not check animation channel targets, and the crate's
/// accessors then unwrap them: a target node out of range or an unknown path would panic.
fn check_animation_targets(root: &gltf::json::Root) -> Result<(), InputError> {
    for (a, animation) in root.animations.iter().enumerate() {
        for (c, channel) in animation.channels.iter().enumerate() {
            let location = format!("animation {a}, channel {c}");
            if channel.target.node.value() >= root.nodes.len() {
                return Err(InputError::at(
                    location,
                    format!(
                        "targets node {}, but the file has {} nodes",
                        channel.target.node.value(),
                        root.nodes.len()
                    ),
                ));
            }
            if matches!(
                channel.target.path,
                gltf::json::validation::Checked::Invalid
            ) {
                return Err(InputError::at(
                    location,
                    "has an unknown target path (expected translation, rotation, scale or weights)",
                ));
            }
            if channel.sampler.value() >= animation.samplers.len() {
                return Err(InputError::at(
                    location,
                    format!(
                        "uses sampler {}, but the animation has {} samplers",
                        channel.sampler.value(),
                        animation.samplers.len()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// `Some(decoded)` for a `data:` URI, `None` for anything else.
fn decode_data_uri(uri: &str) -> Option<Result<Vec<u8>, InputError>> {
    let rest = uri.strip_prefix("data:")?;
    let Some((header, payload)) = rest.split_once(',') else {
        return Some(Err(InputError::whole(
            "a data: URI has no ',' before its payload",
        )));
    };
    if !header.ends_with(";base64") {
        return Some(Err(InputError::whole(
            "a data: URI is not base64-encoded (expected ';base64,')",
        )));
    }
    Some(
        base64::engine::general_purpose::STANDARD
            .decode(payload)
            .map_err(|e| InputError::whole(format!("a data: URI holds invalid base64: {e}"))),
    )
}

fn truncate(s: &str, max: usize) -> &str {
    match s.char_indices().nth(max) {
        Some((i, _)) => &s[..i],
        None => s,
    }
}

/// Describes an accessor for messages: `"accessor 4 (POSITION)"`.
pub(crate) fn describe(accessor: &Accessor, role: &str) -> String {
    format!("accessor {} ({role})", accessor.index())
}

/// How many components an element of `dimensions` has.
fn components(dimensions: Dimensions) -> usize {
    match dimensions {
        Dimensions::Scalar => 1,
        Dimensions::Vec2 => 2,
        Dimensions::Vec3 => 3,
        Dimensions::Vec4 => 4,
        Dimensions::Mat2 => 4,
        Dimensions::Mat3 => 9,
        Dimensions::Mat4 => 16,
    }
}

fn component_size(data_type: DataType) -> usize {
    match data_type {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

/// Reads one component at `bytes[at..]` as f64 (normalised integers mapped to [0, 1] or
/// [-1, 1] when `normalized`).
fn component(bytes: &[u8], at: usize, data_type: DataType, normalized: bool) -> f64 {
    let b = |n: usize| &bytes[at..at + n];
    match data_type {
        DataType::F32 => f32::from_le_bytes(b(4).try_into().unwrap_or_default()) as f64,
        DataType::U32 => u32::from_le_bytes(b(4).try_into().unwrap_or_default()) as f64,
        DataType::U8 => {
            let v = b(1)[0] as f64;
            if normalized { v / 255.0 } else { v }
        }
        DataType::I8 => {
            let v = b(1)[0] as i8 as f64;
            if normalized { (v / 127.0).max(-1.0) } else { v }
        }
        DataType::U16 => {
            let v = u16::from_le_bytes([b(2)[0], b(2)[1]]) as f64;
            if normalized { v / 65535.0 } else { v }
        }
        DataType::I16 => {
            let v = i16::from_le_bytes([b(2)[0], b(2)[1]]) as f64;
            if normalized {
                (v / 32767.0).max(-1.0)
            } else {
                v
            }
        }
    }
}

/// The bytes a buffer view covers, checked against its buffer.
fn view_bytes<'b>(
    view: &gltf::buffer::View,
    buffers: &'b [Vec<u8>],
    location: &str,
) -> Result<&'b [u8], InputError> {
    let buffer = buffers
        .get(view.buffer().index())
        .ok_or_else(|| InputError::at(location, "its buffer view names a missing buffer"))?;
    view.offset()
        .checked_add(view.length())
        .and_then(|end| buffer.get(view.offset()..end))
        .ok_or_else(|| {
            InputError::at(
                location,
                format!(
                    "buffer view {} (offset {}, length {}) runs past the end of buffer {} ({} bytes)",
                    view.index(),
                    view.offset(),
                    view.length(),
                    view.buffer().index(),
                    buffer.len()
                ),
            )
        })
}

/// Reads `count` elements of `comps` components starting at `offset` of `bytes` with the
/// given stride, after checking they fit.
fn read_elements(
    bytes: &[u8],
    offset: usize,
    stride: usize,
    count: usize,
    comps: usize,
    data_type: DataType,
    normalized: bool,
    location: &str,
) -> Result<Vec<f64>, InputError> {
    let element = comps * component_size(data_type);
    let needed = count
        .checked_sub(1)
        .and_then(|n| n.checked_mul(stride))
        .and_then(|n| n.checked_add(element))
        .and_then(|n| n.checked_add(offset));
    match needed {
        Some(end) if end <= bytes.len() => {}
        _ => {
            return Err(InputError::at(
                location,
                format!(
                    "claims {count} elements of {element} bytes (stride {stride}, offset {offset}) but its buffer view holds {} bytes",
                    bytes.len()
                ),
            ));
        }
    }
    let size = component_size(data_type);
    let mut out = Vec::with_capacity(count * comps);
    for i in 0..count {
        let base = offset + i * stride;
        for c in 0..comps {
            out.push(component(bytes, base + c * size, data_type, normalized));
        }
    }
    Ok(out)
}

/// Reads an accessor as flat f64 components (`count × components`), sparse substitution
/// included. Refuses more than `max_count` elements before allocating, and non-finite
/// values.
pub(crate) fn read(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    max_count: usize,
    location: &str,
) -> Result<Vec<f64>, InputError> {
    let count = accessor.count();
    if count == 0 {
        return Err(InputError::at(location, "has count 0"));
    }
    if count > max_count {
        return Err(InputError::at(
            location,
            format!("has {count} elements, more than the limit of {max_count}"),
        ));
    }
    let comps = components(accessor.dimensions());
    let data_type = accessor.data_type();
    if comps > 4 && component_size(data_type) < 4 {
        return Err(InputError::at(
            location,
            "matrices of 8- or 16-bit components are not supported",
        ));
    }
    let element = comps * component_size(data_type);
    let normalized = accessor.normalized();
    let mut values = match accessor.view() {
        Some(view) => {
            let bytes = view_bytes(&view, buffers, location)?;
            let stride = view.stride().unwrap_or(element);
            if stride < element {
                return Err(InputError::at(
                    location,
                    format!("byteStride {stride} is smaller than an element ({element} bytes)"),
                ));
            }
            read_elements(
                bytes,
                accessor.offset(),
                stride,
                count,
                comps,
                data_type,
                normalized,
                location,
            )?
        }
        None => vec![0.0; count * comps],
    };
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        if n == 0 || n > count {
            return Err(InputError::at(
                location,
                format!("sparse count {n} is not in 1..={count}"),
            ));
        }
        let indices = sparse.indices();
        let index_type = match indices.index_type() {
            gltf::accessor::sparse::IndexType::U8 => DataType::U8,
            gltf::accessor::sparse::IndexType::U16 => DataType::U16,
            gltf::accessor::sparse::IndexType::U32 => DataType::U32,
        };
        let index_bytes = view_bytes(&indices.view(), buffers, location)?;
        let index_size = component_size(index_type);
        let idx = read_elements(
            index_bytes,
            indices.offset(),
            index_size,
            n,
            1,
            index_type,
            false,
            location,
        )?;
        let value_view = sparse.values().view();
        let value_bytes = view_bytes(&value_view, buffers, location)?;
        let vals = read_elements(
            value_bytes,
            sparse.values().offset(),
            element,
            n,
            comps,
            data_type,
            normalized,
            location,
        )?;
        for (j, &i) in idx.iter().enumerate() {
            let i = i as usize;
            if i >= count {
                return Err(InputError::at(
                    location,
                    format!("sparse index {i} is out of range (count {count})"),
                ));
            }
            values[i * comps..(i + 1) * comps].copy_from_slice(&vals[j * comps..(j + 1) * comps]);
        }
    }
    if let Some(at) = values.iter().position(|v| !v.is_finite()) {
        return Err(InputError::at(
            location,
            format!("element {} holds a non-finite value", at / comps),
        ));
    }
    Ok(values)
}

/// Reads an accessor of float VEC3 (POSITION-like) as points.
pub(crate) fn read_vec3(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    max_count: usize,
    location: &str,
) -> Result<Vec<[f64; 3]>, InputError> {
    expect(accessor, &[Dimensions::Vec3], location)?;
    if accessor.data_type() != DataType::F32 {
        return Err(InputError::at(
            location,
            format!(
                "must hold 32-bit floats, found {:?} (quantised geometry needs KHR_mesh_quantization, which is not supported)",
                accessor.data_type()
            ),
        ));
    }
    let flat = read(accessor, buffers, max_count, location)?;
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Reads an accessor of unsigned integers (indices, joints) without normalisation.
pub(crate) fn read_unsigned(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    max_count: usize,
    location: &str,
) -> Result<Vec<u32>, InputError> {
    if !matches!(
        accessor.data_type(),
        DataType::U8 | DataType::U16 | DataType::U32
    ) || accessor.normalized()
    {
        return Err(InputError::at(
            location,
            format!(
                "must hold unsigned integers, found {:?}{}",
                accessor.data_type(),
                if accessor.normalized() {
                    " (normalized)"
                } else {
                    ""
                }
            ),
        ));
    }
    let flat = read(accessor, buffers, max_count, location)?;
    Ok(flat.into_iter().map(|v| v as u32).collect())
}

/// Refuses an accessor whose type is not one of `allowed`.
pub(crate) fn expect(
    accessor: &Accessor,
    allowed: &[Dimensions],
    location: &str,
) -> Result<(), InputError> {
    if allowed.contains(&accessor.dimensions()) {
        Ok(())
    } else {
        Err(InputError::at(
            location,
            format!(
                "has type {:?}, expected {}",
                accessor.dimensions(),
                allowed
                    .iter()
                    .map(|d| format!("{d:?}"))
                    .collect::<Vec<_>>()
                    .join(" or ")
            ),
        ))
    }
}
