//! Posing a skinned, animated glTF with its own skin and animation.
