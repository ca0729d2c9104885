//! glTF 2.0 reference meshes.
