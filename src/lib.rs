//! # rigidity
//!
//! Learns the rigid parts of a moving object and tracks them, after Franco & Boyer,
//! *Learning Temporally Consistent Rigidities* (CVPR 2011).
//!
//! A guided tour, in the order data flows:
//!
//! - [`geometry`] — the precision alias, meshes, frames of points, rigid transforms.
//! - [`synth`] — synthetic capture sessions with known answers (cylinder, dancer,
//!   arm, procedural creatures, any skinned glTF), observed at the vertices, on the surface
//!   or by a rig of depth sensors.
//! - [`solver`] — the EM that segments the reference mesh into rigid parts and tracks
//!   them through a sequence of point clouds. Pure: no I/O, deterministic for a seed.
//! - [`metrics`] — how results are judged against ground truth (adjusted Rand index,
//!   vertex and surface error, outlier precision and recall).
//! - [`evaluation`] — scores a solver run against a synthetic sequence's ground truth.
//! - [`suite`] — the accuracy suite (`rigidity bench accuracy`): a fixed matrix of cases,
//!   captures and seeds, solved and scored, folded into the tables of `docs/accuracy.md`.
//! - [`io`] — bytes ↔ types: glTF meshes in, frames in (JSON, PLY, raw), the skinned GLB
//!   and the result documents out. No file system, no network.
//! - [`service`] — `rigidity serve`: the HTTP API, the SQLite store, the job queue and its
//!   workers.

pub mod evaluation;
pub mod geometry;
pub mod io;
pub mod metrics;
pub mod service;
pub mod solver;
pub mod suite;
pub mod synth;
