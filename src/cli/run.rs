//! `rigidity run --mesh FILE --sequence FILE --out DIR`: solves a capture session from
//! files and writes `result.json` (the document the service serves at
//! `/v1/jobs/{id}/result`), `frames.json` (every frame's document, as
//! `/v1/jobs/{id}/frames/{index}` serves them), `skinned.glb` and `summary.txt`.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rigidity::geometry::Frame;
use rigidity::io::frames::{read_ply, read_sequence_json};
use rigidity::io::mesh::read_mesh;
use rigidity::io::result::{FrameDocument, ResultDocument};
use rigidity::io::skinned::write_skinned_glb;
use rigidity::io::{InputError, Limits};
use rigidity::solver::{Control, FnObserver, Progress, SolverOutput, solve};

/// Options of `rigidity run`: the inputs, the output directory, and the solver's
/// parameters (its defaults unless given; `--params` reads them from a JSON object with
/// the field names of the service's `params`, and `--set` overrides it).
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The reference mesh (.glb, or .gltf with embedded buffers).
    #[arg(long)]
    pub mesh: PathBuf,
    /// The observations: a sequence JSON file, or a directory of .ply files (one per
    /// frame, in file-name order, frame i at i/30 s).
    #[arg(long)]
    pub sequence: PathBuf,
    /// Directory to write the results into (created).
    #[arg(long)]
    pub out: PathBuf,
    /// The solver's parameters.
    #[command(flatten)]
    pub solver: super::params::ParamArgs,
}

/// Runs `rigidity run`.
pub fn run(a: &RunArgs) -> anyhow::Result<()> {
    let limits = Limits::default();
    let mesh = read_mesh(&super::read(&a.mesh)?, &limits).map_err(|e| input_error(&a.mesh, e))?;
    let frames = read_frames(&a.sequence, &limits)?;
    let params = a.solver.resolve(Default::default())?;
    params
        .validate(mesh.vertices.len())
        .context("invalid solver parameters")?;

    let bar = progress_bar(frames.len().div_ceil(params.frame_step.max(1)));
    let start = Instant::now();
    let mut observer = FnObserver(|p: &Progress| {
        if let Some(bar) = &bar {
            bar.set_position(p.frames_done as u64);
            bar.set_message(format!("frame {} iteration {}", p.frame_index, p.iteration));
        }
        Control::Continue
    });
    let output = solve(&mesh, &frames, &params, &mut observer)?;
    let seconds = start.elapsed().as_secs_f64();
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }

    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let result = ResultDocument::new(&output, None);
    super::write(&a.out, "result.json", &serde_json::to_vec(&result)?)?;
    let documents: Vec<FrameDocument> = output.frames.iter().map(FrameDocument::new).collect();
    super::write(&a.out, "frames.json", &serde_json::to_vec(&documents)?)?;
    super::write(&a.out, "skinned.glb", &write_skinned_glb(&mesh, &output))?;
    let summary = summary(&output, seconds);
    super::write(&a.out, "summary.txt", summary.as_bytes())?;
    print!("{summary}");
    println!(
        "wrote result.json, frames.json, skinned.glb, summary.txt → {}",
        a.out.display()
    );
    Ok(())
}

/// An input error with the file it came from.
fn input_error(path: &Path, e: InputError) -> anyhow::Error {
    anyhow::anyhow!("{}: {e}", path.display())
}

/// A sequence JSON file, or a directory of PLY frames in file-name order.
fn read_frames(path: &Path, limits: &Limits) -> anyhow::Result<Vec<Frame>> {
    if !path.is_dir() {
        let sequence =
            read_sequence_json(&super::read(path)?, limits).map_err(|e| input_error(path, e))?;
        return Ok(sequence.frames);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("listing {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("ply")))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{} holds no .ply file", path.display());
    }
    files
        .iter()
        .enumerate()
        .map(|(i, file)| {
            read_ply(&super::read(file)?, i, None, limits).map_err(|e| input_error(file, e))
        })
        .collect()
}

/// A progress bar on a terminal; `None` otherwise (logs and pipes stay clean).
fn progress_bar(frames: usize) -> Option<ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = ProgressBar::new(frames as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} frames {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    Some(bar)
}

/// One line per processed frame, and the totals.
fn summary(output: &SolverOutput, seconds: f64) -> String {
    let mut s = String::from("frame     time  iterations        sigma          rms  outliers\n");
    for f in &output.frames {
        let _ = writeln!(
            s,
            "{:>5} {:>8.3} {:>11} {:>12.4e} {:>12.4e} {:>8.1}%",
            f.index,
            f.time,
            f.iterations,
            f.sigma,
            f.rms,
            100.0 * f.outlier_rate
        );
    }
    let iterations: usize = output.frames.iter().map(|f| f.iterations).sum();
    let _ = writeln!(
        s,
        "{} vertices, {} parts, {} frames, {iterations} iterations in {seconds:.2} s; part events: {}",
        output.vertex_count,
        output.clusters,
        output.frames.len(),
        output.events.len()
    );
    for r in &output.restarts {
        let _ = writeln!(
            s,
            "restart seed {}: mean rms {:.3} % + roughness {:.3} % of the diagonal = {:.3} %{}",
            r.seed,
            100.0 * r.mean_rms,
            100.0 * r.roughness,
            100.0 * r.score,
            if r.seed == output.seed { " (kept)" } else { "" }
        );
    }
    s
}
