//! The offline subcommands: `synth` (make a capture session with known answers), `run`
//! (solve one from files), `eval` (score a run against the truth), `bench` (the accuracy
//! suite). Each reads and writes
//! files and calls into the library; nothing here computes.

pub mod bench;
pub mod eval;
pub mod params;
pub mod run;
pub mod synth;

use std::path::Path;

use anyhow::Context;

/// Writes `bytes` to `dir/name`, naming the file in any error.
fn write(dir: &Path, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Reads a whole file, naming it in any error.
fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("reading {}", path.display()))
}

/// Reads and parses a JSON file.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    serde_json::from_slice(&read(path)?).with_context(|| format!("parsing {}", path.display()))
}
