//! Bytes ↔ types: reference meshes (glTF), observation frames (JSON, PLY, raw f32),
//! the skinned animated GLB, and the result documents the CLI writes and the service serves.
//!
//! Nothing here touches the file system or the network: every reader takes bytes and every
//! writer returns bytes, so the service and the command line share one implementation and
//! a user-supplied path is never opened on the user's behalf.
//!
//! - [`mesh`] — glTF 2.0 reference meshes (`.glb`, `.gltf` with embedded buffers).
//! - [`pose`] — posing a skinned, animated glTF with its own skin and animation.
//! - [`frames`] — observation frames: JSON sequences and frames, PLY, raw little-endian f32.
//! - [`skinned`] — the skinned, animated GLB of a solver result, and a plain mesh GLB.
//! - [`result`] — the result and per-frame documents (`result.json`, `/v1/jobs/{id}/result`).

mod accessor;
pub mod frames;
pub mod mesh;
pub mod pose;
pub mod result;
pub mod skinned;

use std::fmt;

/// Frames per second assumed when an observation frame carries no time: frame `i` is at
/// `i / DEFAULT_FPS` seconds.
pub const DEFAULT_FPS: f64 = 30.0;

/// Caps that protect the machine from oversized input. Each is checked before the
/// corresponding allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Vertices per reference mesh (all primitives together).
    pub max_vertices: usize,
    /// Points per observation frame.
    pub max_points_per_frame: usize,
    /// Frames per sequence.
    pub max_frames: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_vertices: 200_000,
            max_points_per_frame: 100_000,
            max_frames: 100_000,
        }
    }
}

/// Bad input: what is wrong and where.
///
/// `location` names the place in the input in words a user can act on: `"frame 3, point
/// 17"`, `"mesh 0 (\"Body\"), primitive 1, accessor 4 (POSITION)"`, `"frames[2].time"`.
/// `frame` is set when the problem is inside one observation frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputError {
    /// Where the problem is; empty for the input as a whole.
    pub location: String,
    /// What is wrong.
    pub message: String,
    /// The observation frame concerned, if any (0-based).
    pub frame: Option<usize>,
}

impl InputError {
    /// A problem with the input as a whole.
    pub fn whole(message: impl Into<String>) -> Self {
        Self {
            location: String::new(),
            message: message.into(),
            frame: None,
        }
    }

    /// A problem at a named place.
    pub fn at(location: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            location: location.into(),
            message: message.into(),
            frame: None,
        }
    }

    /// A problem inside observation frame `frame`; `detail` refines the place (`"point 17"`)
    /// and may be empty.
    pub fn in_frame(frame: usize, detail: &str, message: impl Into<String>) -> Self {
        let location = if detail.is_empty() {
            format!("frame {frame}")
        } else {
            format!("frame {frame}, {detail}")
        };
        Self {
            location,
            message: message.into(),
            frame: Some(frame),
        }
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.location.is_empty() {
            f.write_str(&self.message)
        } else {
            write!(f, "{}: {}", self.location, self.message)
        }
    }
}

impl std::error::Error for InputError {}
