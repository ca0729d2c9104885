//! `rigidity eval --result DIR --truth FILE`: scores what `rigidity run` wrote against
//! what `rigidity synth` wrote, with the measures of the solver's evaluation: ARI of the
//! segmentation, per-frame vertex RMS (soft, hard, surface) as fractions of the diagonal,
//! outlier precision and recall.

use std::path::PathBuf;

use anyhow::bail;
use rigidity::evaluation::{SolvedFrame, evaluate_frames};
use rigidity::geometry::{RigidTransform, Vec3};
use rigidity::io::result::{FrameDocument, ResultDocument};
use rigidity::synth::TruthDocument;

/// Options of `rigidity eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// The directory `rigidity run` wrote (result.json and frames.json).
    #[arg(long)]
    pub result: PathBuf,
    /// The truth.json `rigidity synth` wrote.
    #[arg(long)]
    pub truth: PathBuf,
    /// Also write the scores as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Runs `rigidity eval`.
pub fn run(a: &EvalArgs) -> anyhow::Result<()> {
    let result: ResultDocument = super::read_json(&a.result.join("result.json"))?;
    let frames: Vec<FrameDocument> = super::read_json(&a.result.join("frames.json"))?;
    let truth: TruthDocument = super::read_json(&a.truth)?;
    let vertices = truth.reference.vertices.len();
    if result.vertex_count != vertices || result.labels.len() != vertices {
        bail!(
            "the result is for {} vertices, the truth for {vertices}: not the same mesh",
            result.vertex_count
        );
    }
    let known = truth.truth.positions.len();
    if let Some(f) = frames
        .iter()
        .find(|f| f.index >= known || f.vertices.len() != vertices)
    {
        bail!(
            "frame {} of the result does not match the truth ({known} frames of {vertices} vertices)",
            f.index
        );
    }
    let transforms: Vec<Vec<RigidTransform>> = result
        .frames
        .iter()
        .map(|f| f.transforms.iter().map(RigidTransform::from).collect())
        .collect();
    let deformed: Vec<Vec<Vec3>> = frames
        .iter()
        .map(|f| f.vertices.iter().map(|&p| p.into()).collect())
        .collect();
    if result.frames.len() != frames.len() {
        bail!("result.json and frames.json hold different frame counts");
    }
    let solved = result.frames.iter().enumerate().map(|(i, f)| SolvedFrame {
        index: f.index,
        transforms: &transforms[i],
        deformed: &deformed[i],
        outlier_probability: &frames[i].outlier_probability,
        rms: f.rms,
    });
    let evaluation = evaluate_frames(&truth.reference, &truth.truth, &result.labels, solved);
    print!("{}", evaluation.table());
    if let Some(path) = &a.json {
        super::write(
            path.parent().unwrap_or(std::path::Path::new(".")),
            &path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            &serde_json::to_vec_pretty(&evaluation)?,
        )?;
    }
    Ok(())
}
