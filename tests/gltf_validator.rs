//! The GLB files rigidity writes pass the Khronos glTF-Validator with no error and no
//! warning.
//!
//! Needs Node.js and npm: the validator package is installed on first use
//! (`npm ci --prefix tools/gltf-validator`). Without them these tests fail (they never pass
//! silently).

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "support/validator_tool.rs"]
mod validator_tool;

use rigidity::io::skinned::{write_mesh_glb, write_skinned_glb};
use rigidity::solver::{Silent, SolverOutput, SolverParams, solve};
use rigidity::synth::{SynthOptions, SynthSequence, cylinder};

const INSTALL: &str = "install it with `npm ci --prefix tools/gltf-validator` \
                       (Node.js 18 or newer required)";

fn tool_dir() -> PathBuf {
    validator_tool::validator_dir()
}

/// A fresh directory under the system temp dir, unique to this process and test.
fn scratch_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "rigidity-gltf-validator-{}-{test}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir)
        .unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
    dir
}

/// Runs `validate.mjs` on the files; returns whether it succeeded and what it printed.
fn run_validator(test: &str, files: &[(&str, Vec<u8>)]) -> (bool, String) {
    let tool = tool_dir();
    let dir = scratch_dir(test);
    let paths: Vec<PathBuf> = files
        .iter()
        .map(|(name, bytes)| {
            let path = dir.join(name);
            std::fs::write(&path, bytes)
                .unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
            path
        })
        .collect();
    let output = Command::new("node")
        .arg(tool.join("validate.mjs"))
        .args(&paths)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `node` ({e}): {INSTALL}"));
    let _ = std::fs::remove_dir_all(&dir);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    println!("{text}");
    (output.status.success(), text)
}

/// Asserts that every file passes with no error and no warning.
fn assert_valid(test: &str, files: &[(&str, Vec<u8>)]) {
    let (ok, text) = run_validator(test, files);
    assert!(ok, "the glTF validator found errors or warnings:\n{text}");
    for (name, _) in files {
        assert!(
            text.contains(&format!("{name}: 0 errors, 0 warnings")),
            "no clean summary for {name}:\n{text}"
        );
    }
}

fn solved(seq: &SynthSequence, clusters: usize) -> SolverOutput {
    let params = SolverParams {
        clusters: rigidity::solver::Clusters::Count(clusters),
        window: 3,
        ..Default::default()
    };
    solve(&seq.mesh, &seq.frames, &params, &mut Silent).expect("the cylinder solves")
}

#[test]
fn skinned_and_mesh_glbs_of_the_cylinder_are_valid() {
    let seq = cylinder(&SynthOptions::default());
    let out = solved(&seq, 3);
    assert_valid(
        "k3",
        &[
            ("skinned.glb", write_skinned_glb(&seq.mesh, &out)),
            ("mesh.glb", write_mesh_glb(&seq.mesh)),
        ],
    );
}

#[test]
fn skinned_glb_with_twenty_parts_is_valid() {
    let seq = cylinder(&SynthOptions::default());
    let out = solved(&seq, 20);
    assert_eq!(out.clusters, 20);
    assert_valid(
        "k20",
        &[("skinned-k20.glb", write_skinned_glb(&seq.mesh, &out))],
    );
}

#[test]
fn skinned_glb_with_non_uniform_frame_times_is_valid() {
    let mut seq = cylinder(&SynthOptions::default());
    // Accelerating: gaps of 10 ms, 20 ms, 30 ms, … starting at 0.25 s.
    for (i, frame) in seq.frames.iter_mut().enumerate() {
        let i = i as f64;
        frame.time = 0.25 + 0.005 * i * (i + 1.0);
    }
    let out = solved(&seq, 3);
    let times: Vec<f64> = out.frames.iter().map(|f| f.time).collect();
    assert!(times.windows(3).any(|w| (w[2] - w[1]) != (w[1] - w[0])));
    assert_valid(
        "times",
        &[("skinned-times.glb", write_skinned_glb(&seq.mesh, &out))],
    );
}

/// The check itself can fail: a truncated file is reported and the script exits non-zero.
#[test]
fn the_validator_reports_a_broken_file() {
    let seq = cylinder(&SynthOptions::default());
    let mut glb = write_mesh_glb(&seq.mesh);
    glb.truncate(glb.len() / 2);
    let (ok, text) = run_validator("broken", &[("broken.glb", glb)]);
    assert!(!ok, "a truncated GLB passed:\n{text}");
}

/// The validator checks the data, not only the JSON: one weight changed in the BIN chunk
/// is reported.
#[test]
fn the_validator_checks_the_skin_weights() {
    let seq = cylinder(&SynthOptions::default());
    let out = solved(&seq, 3);
    let mut glb = write_skinned_glb(&seq.mesh, &out);
    let gltf = gltf::Gltf::from_slice(&glb).expect("the gltf crate reads it");
    let primitive = gltf
        .meshes()
        .next()
        .and_then(|m| m.primitives().next())
        .expect("a primitive");
    let weights = primitive
        .get(&gltf::Semantic::Weights(0))
        .expect("WEIGHTS_0");
    let view = weights.view().expect("WEIGHTS_0 has a buffer view");
    // GLB: 12-byte header, JSON chunk (8-byte header + data), BIN chunk header (8 bytes).
    let json_length = u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize;
    let first_weight = 12 + 8 + json_length + 8 + view.offset() + weights.offset();
    glb[first_weight..first_weight + 4].copy_from_slice(&0.25f32.to_le_bytes());
    let (ok, text) = run_validator("weights", &[("bad-weights.glb", glb)]);
    assert!(!ok, "a non-normalised weight passed:\n{text}");
    assert!(text.contains("ACCESSOR_WEIGHTS_NON_NORMALIZED"), "{text}");
}

/// One processed frame: a one-key animation.
#[test]
fn skinned_glb_of_a_single_frame_is_valid() {
    let mut seq = cylinder(&SynthOptions::default());
    seq.frames.truncate(1);
    let out = solved(&seq, 3);
    assert_eq!(out.frames.len(), 1);
    assert_valid(
        "one-frame",
        &[("skinned-one-frame.glb", write_skinned_glb(&seq.mesh, &out))],
    );
}

/// More than 256 parts: unsigned-short joints. The K = 3 result spread over 300 parts:
/// part k of the original becomes part 297 + k, the others own nothing.
#[test]
fn skinned_glb_with_three_hundred_parts_is_valid() {
    let seq = cylinder(&SynthOptions::default());
    let mut out = solved(&seq, 3);
    let (from, to) = (out.clusters, 300);
    let offset = to - from;
    let mut beta = vec![0.0; out.vertex_count * to];
    for v in 0..out.vertex_count {
        beta[v * to + offset..(v + 1) * to].copy_from_slice(out.beta_row(v));
    }
    out.beta = beta;
    let mut parts = vec![out.parts[0].clone(); offset];
    parts.append(&mut out.parts);
    out.parts = parts;
    for frame in &mut out.frames {
        let mut transforms = vec![Default::default(); offset];
        transforms.append(&mut frame.transforms);
        frame.transforms = transforms;
    }
    out.clusters = to;
    assert_valid(
        "k300",
        &[("skinned-k300.glb", write_skinned_glb(&seq.mesh, &out))],
    );
}

/// Reads a skinned GLB back with [`SkinnedModel`] (the posing code `synth gltf` uses, an
/// implementation independent of the writer), evaluates linear blend skinning at every
/// key time from the file alone, and returns the largest distance to the solver's
/// deformed vertices as a fraction of the reference diagonal.
fn read_back_error(glb: &[u8], output: &SolverOutput, diagonal: f64) -> f64 {
    use rigidity::io::{Limits, pose::SkinnedModel};
    let model = SkinnedModel::from_bytes(glb, &Limits::default()).expect("the GLB reads back");
    assert_eq!(model.clips().len(), 1, "one animation");
    assert_eq!(model.vertex_count(), output.vertex_count);
    output
        .frames
        .iter()
        .map(|f| {
            // The key is the frame time in f32.
            let posed = model.pose(0, f.time as f32 as f64);
            posed
                .iter()
                .zip(&f.deformed)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max)
                / diagonal
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_cylinder_glb_reads_back_to_the_deformed_mesh() {
    let seq = cylinder(&SynthOptions::default());
    let output = solved(&seq, 3);
    let glb = write_skinned_glb(&seq.mesh, &output);
    let error = read_back_error(&glb, &output, seq.mesh.bbox().diagonal());
    assert!(error <= 1e-4, "read-back error {error:.2e} of the diagonal");
}

/// A real model end to end: a clip of a committed skinned model, posed with its own skin,
/// solved, exported; the export passes the validator and reads back to the solver's
/// deformed vertices (K ≤ 4, so the GLB's top-4 weights are all of β).
#[test]
fn real_models_export_valid_glbs_that_read_back() {
    use rigidity::io::{Limits, pose::SkinnedModel};
    use rigidity::synth::from_gltf;
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models");
    let mut files = Vec::new();
    for (name, clip, clusters) in [("RiggedSimple.glb", "#0", 2), ("Fox.glb", "Walk", 4)] {
        let bytes = std::fs::read(data.join(name)).expect("committed model");
        let model = SkinnedModel::from_bytes(&bytes, &Limits::default()).unwrap();
        let c = model.clip_index(clip).unwrap();
        let seq = from_gltf(&model, c, 30.0, &SynthOptions::default());
        let output = solved(&seq, clusters);
        let glb = write_skinned_glb(&seq.mesh, &output);
        let error = read_back_error(&glb, &output, seq.mesh.bbox().diagonal());
        assert!(
            error <= 1e-4,
            "{name}: read-back error {error:.2e} of the diagonal"
        );
        files.push((name, glb));
    }
    assert_valid("real-models", &files);
}
