//! The skinned, animated GLB of a solver result, and a plain mesh GLB.

use crate::geometry::Mesh;
use crate::solver::SolverOutput;

/// The skinned, animated GLB of a solver result. Placeholder signature.
pub fn write_skinned_glb(mesh: &Mesh, output: &SolverOutput) -> Vec<u8> {
    let _ = (mesh, output);
    Vec::new()
}

/// A plain (unskinned) GLB of a mesh. Placeholder signature.
pub fn write_mesh_glb(mesh: &Mesh) -> Vec<u8> {
    let _ = mesh;
    Vec::new()
}
