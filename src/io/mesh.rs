//! glTF 2.0 reference meshes.

use crate::geometry::Mesh;
use crate::io::{InputError, Limits};

/// Reads a reference mesh from a `.glb` or a `.gltf` with embedded buffers.
///
/// Placeholder signature; the implementation lands with the reader.
pub fn read_mesh(bytes: &[u8], limits: &Limits) -> Result<Mesh, InputError> {
    let _ = (bytes, limits);
    Err(InputError::whole("glTF reader not implemented yet"))
}
