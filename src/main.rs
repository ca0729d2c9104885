//! The `rigidity` command line. Thin: parses arguments and calls into the library.
//!
//! ```text
//! rigidity evaluate cylinder --clusters 3 --window 3
//! rigidity evaluate cylinder --noise 0.005 --outliers 0.2 --keep 0.6
//! rigidity evaluate dancer --clusters 13 --window 2 --json out.json
//! rigidity synth cylinder --out data/ && rigidity run --mesh data/mesh.glb \
//!     --sequence data/sequence.json --clusters 3 --window 3 --out result/ \
//!     && rigidity eval --result result/ --truth data/truth.json
//! rigidity synth gltf --model Fox.glb --animation Run --out fox/
//! rigidity bench accuracy --quick
//! rigidity serve --bind 127.0.0.1:8080 --database rigidity.sqlite3
//! ```

mod cli;

use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use rigidity::evaluation::evaluate;
use rigidity::solver::{PartStatus, Silent, SolverParams, solve};
use rigidity::synth::{arm, cylinder, dancer};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Learns the rigid parts of a moving object and tracks them"
)]
struct Cli {
    /// Without a subcommand: `serve` with its defaults and environment variables.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Solve a synthetic sequence and score the result against its ground truth.
    Evaluate(EvaluateArgs),
    /// Write a capture session with known answers: mesh.glb, sequence.json, truth.json.
    Synth(cli::synth::SynthArgs),
    /// Solve a capture session from files: result.json, frames.json, skinned.glb.
    Run(cli::run::RunArgs),
    /// Score what `run` wrote against what `synth` wrote.
    Eval(cli::eval::EvalArgs),
    /// Run the accuracy suite: many shapes, captures and seeds, against ground truth.
    Bench(cli::bench::BenchArgs),
    /// Run the HTTP service (also what plain `rigidity` does).
    Serve(rigidity::service::ServeArgs),
}

/// Options of `rigidity evaluate` (solver defaults unless given).
#[derive(clap::Args, Debug)]
struct EvaluateArgs {
    /// `cylinder` (the paper's §6.1), `dancer` (a 13-part figure, 200 frames) or `arm` (a
    /// 5-part robot arm of boxes remeshed as one surface, 185 frames).
    dataset: String,
    /// Number of parts K.
    #[arg(long, default_value_t = 3)]
    clusters: usize,
    /// Sliding window W.
    #[arg(long, default_value_t = 3)]
    window: usize,
    /// How the poses are observed; `--seed` also seeds the solver.
    #[command(flatten)]
    observation: cli::synth::ObservationArgs,
    /// Only the first N frames.
    #[arg(long)]
    frames: Option<usize>,
    /// Pairs kept per observation.
    #[arg(long)]
    neighbors: Option<usize>,
    /// Pairs fetched from the k-d tree per observation.
    #[arg(long)]
    fetch: Option<usize>,
    /// Starving-part ratio (0 disables the rule).
    #[arg(long)]
    starving: Option<f64>,
    /// σ reset on frame entry, fraction of the diagonal.
    #[arg(long)]
    sigma_reset: Option<f64>,
    /// Covariance ridge, fraction of the diagonal.
    #[arg(long)]
    ridge: Option<f64>,
    /// EM iterations per frame, at most.
    #[arg(long)]
    max_iterations: Option<usize>,
    /// σ annealing factor per iteration on frame entry (0: off).
    #[arg(long)]
    annealing: Option<f64>,
    /// β below which a (part, vertex) pair is not indexed for the search.
    #[arg(long)]
    beta_threshold: Option<f64>,
    /// Relative log-likelihood change that ends a frame's EM.
    #[arg(long)]
    tolerance: Option<f64>,
    /// Weight of the per-vertex motion evidence in the segmentation (0: off).
    #[arg(long)]
    evidence: Option<f64>,
    /// Distance scale of the motion evidence, fraction of the diagonal.
    #[arg(long)]
    evidence_scale: Option<f64>,
    /// Weight of the surface smoothness (Potts) term on β (0: off).
    #[arg(long)]
    smoothness: Option<f64>,
    /// Split a part whose RMS residual exceeds this multiple of the median part's (0: off).
    #[arg(long)]
    split_ratio: Option<f64>,
    /// Parts that never moved further apart than this fraction of the diagonal may merge.
    #[arg(long)]
    merge_distance: Option<f64>,
    /// Weight of the spatial Gaussians in the segmentation (1: the paper's model).
    #[arg(long)]
    spatial_weight: Option<f64>,
    /// Weight of the prior on each part's motion towards the previous frame's (0: off).
    #[arg(long)]
    motion_prior: Option<f64>,
    /// Start each frame from a constant-velocity prediction.
    #[arg(long)]
    predict: bool,
    /// Vertex prior by surface area instead of 1/|V|.
    #[arg(long)]
    area_prior: bool,
    /// Learn the number of parts: --clusters is an upper bound.
    #[arg(long)]
    learn_parts: bool,
    /// After the last frame, refit every part's motion over the whole history and split
    /// parts that two motions explain.
    #[arg(long)]
    history_refit: bool,
    /// With --history-refit: refits also start from the touching parts' motions, and the
    /// observations a motion leaves unexplained count against it.
    #[arg(long)]
    coverage_refit: bool,
    /// Register each part's start on a new frame's points when it is off them.
    #[arg(long)]
    registered_start: bool,
    /// Parts in use at the start (0: all of --clusters); the others are free slots.
    #[arg(long, default_value_t = 0)]
    initial_parts: usize,
    /// Whole solves run, each from its own seed; the one with the least mean rms plus
    /// roughness is kept.
    #[arg(long, default_value_t = 1)]
    restarts: usize,
    /// One σ per part instead of a shared one.
    #[arg(long)]
    per_part_sigma: bool,
    /// The longest edge of the mixture's mesh, fraction of the diagonal (0: the vertices
    /// alone, the paper's model).
    #[arg(long)]
    surface_spacing: Option<f64>,
    /// Also write the scores as JSON to this file.
    #[arg(long)]
    json: Option<std::path::PathBuf>,
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Some(Command::Evaluate(a)) => run_evaluate(&a),
        Some(Command::Synth(a)) => cli::synth::run(&a),
        Some(Command::Run(a)) => cli::run::run(&a),
        Some(Command::Eval(a)) => cli::eval::run(&a),
        Some(Command::Bench(a)) => cli::bench::run(&a),
        Some(Command::Serve(a)) => rigidity::service::serve_blocking(a),
        None => rigidity::service::serve_blocking(rigidity::service::ServeArgs::from_env()),
    }
}

fn run_evaluate(a: &EvaluateArgs) -> anyhow::Result<()> {
    let opts = a.observation.options()?;
    let mut seq = match a.dataset.as_str() {
        "cylinder" => cylinder(&opts),
        "dancer" => dancer(&opts),
        "arm" => arm(&opts),
        other => bail!("unknown dataset `{other}` (expected `cylinder`, `dancer` or `arm`)"),
    };
    if let Some(n) = a.frames {
        seq.frames.truncate(n.max(1));
    }
    let d = SolverParams::default();
    let params = SolverParams {
        clusters: a.clusters,
        window: a.window,
        seed: a.observation.seed,
        neighbors: a.neighbors.unwrap_or(d.neighbors),
        fetch: a.fetch.unwrap_or(d.fetch),
        starving_ratio: a.starving.unwrap_or(d.starving_ratio),
        sigma_reset: a.sigma_reset.unwrap_or(d.sigma_reset),
        covariance_ridge: a.ridge.unwrap_or(d.covariance_ridge),
        max_iterations: a.max_iterations.unwrap_or(d.max_iterations),
        shared_variance: !a.per_part_sigma,
        sigma_annealing: a.annealing.unwrap_or(d.sigma_annealing),
        motion_prediction: a.predict,
        beta_threshold: a.beta_threshold.unwrap_or(d.beta_threshold),
        tolerance: a.tolerance.unwrap_or(d.tolerance),
        motion_evidence: a.evidence.unwrap_or(d.motion_evidence),
        evidence_scale: a.evidence_scale.unwrap_or(d.evidence_scale),
        smoothness: a.smoothness.unwrap_or(d.smoothness),
        split_ratio: a.split_ratio.unwrap_or(d.split_ratio),
        merge_distance: a.merge_distance.unwrap_or(d.merge_distance),
        spatial_weight: a.spatial_weight.unwrap_or(d.spatial_weight),
        motion_prior: a.motion_prior.unwrap_or(d.motion_prior),
        area_prior: a.area_prior,
        learn_parts: a.learn_parts,
        history_refit: a.history_refit,
        coverage_refit: a.coverage_refit,
        registered_start: a.registered_start,
        initial_parts: a.initial_parts,
        restarts: a.restarts,
        surface_spacing: a.surface_spacing.unwrap_or(d.surface_spacing),
        ..d
    };
    let start = Instant::now();
    let out = solve(&seq.mesh, &seq.frames, &params, &mut Silent)?;
    let secs = start.elapsed().as_secs_f64();
    let eval = evaluate(&seq, &out);
    print!("{}", eval.table());
    let iterations: usize = out.frames.iter().map(|f| f.iterations).sum();
    println!(
        "{} vertices, {} frames, {iterations} iterations, {secs:.2} s ({:.2} ms/iteration); first tracking failure: {:?}; part events: {}",
        seq.mesh.vertices.len(),
        out.frames.len(),
        1e3 * secs / iterations.max(1) as f64,
        eval.first_failure(),
        out.events.len()
    );
    let counts: Vec<usize> = out.frames.iter().map(|f| f.parts).collect();
    println!(
        "parts in use: first frame {}, last frame {}, fewest {}, most {}; in the result {}",
        counts.first().copied().unwrap_or(0),
        counts.last().copied().unwrap_or(0),
        counts.iter().min().copied().unwrap_or(0),
        counts.iter().max().copied().unwrap_or(0),
        out.parts
            .iter()
            .filter(|p| p.status == PartStatus::Active)
            .count()
    );
    for e in &out.events {
        println!("frame {:>4}: part {:>2} {:?}", e.frame, e.part, e.kind);
    }
    let purity: Vec<String> = eval
        .purity
        .iter()
        .map(|(l, p)| format!("{l}:{p:.3}"))
        .collect();
    println!("purity of each learned part: {}", purity.join(" "));
    for (part, counts) in &eval.composition {
        let counts: Vec<String> = counts.iter().map(|(t, n)| format!("{n}×{t}")).collect();
        println!(
            "  part {part:>2}: {} (vertices × true part)",
            counts.join(" ")
        );
    }
    if let Some(path) = &a.json {
        let json = serde_json::to_string_pretty(&eval)?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
