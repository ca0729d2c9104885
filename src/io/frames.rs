//! Observation frames: JSON sequences and frames, PLY, raw little-endian f32.
