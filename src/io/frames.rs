//! Observation frames: JSON sequences and frames, PLY, raw little-endian f32.

use crate::geometry::Frame;
use crate::io::{InputError, Limits};

/// A sequence document: `{"name"?, "frames": [{"time"?, "points": [[x, y, z], ...]}, ...]}`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// Optional name.
    pub name: Option<String>,
    /// The frames, in order.
    pub frames: Vec<Frame>,
}

/// Reads a JSON sequence document. Placeholder signature.
pub fn read_sequence_json(bytes: &[u8], limits: &Limits) -> Result<Sequence, InputError> {
    let _ = (bytes, limits);
    Err(InputError::whole("not implemented yet"))
}

/// Reads one JSON frame `{"time"?, "points"}` that will be frame `index`. Placeholder.
pub fn read_frame_json(bytes: &[u8], index: usize, limits: &Limits) -> Result<Frame, InputError> {
    let _ = (bytes, index, limits);
    Err(InputError::whole("not implemented yet"))
}

/// Reads one PLY frame (x/y/z of its `vertex` element). Placeholder.
pub fn read_ply(
    bytes: &[u8],
    index: usize,
    time: Option<f64>,
    limits: &Limits,
) -> Result<Frame, InputError> {
    let _ = (bytes, index, time, limits);
    Err(InputError::whole("not implemented yet"))
}

/// Reads one raw little-endian f32 `xyzxyz…` frame. Placeholder.
pub fn read_raw_f32(
    bytes: &[u8],
    index: usize,
    time: Option<f64>,
    limits: &Limits,
) -> Result<Frame, InputError> {
    let _ = (bytes, index, time, limits);
    Err(InputError::whole("not implemented yet"))
}
