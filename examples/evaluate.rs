//! Runs the solver on a synthetic sequence and prints the per-frame scores against
//! ground truth.
//!
//! ```text
//! cargo run --release --example evaluate -- cylinder --clusters 3 --window 3
//! cargo run --release --example evaluate -- cylinder --noise 0.005 --outliers 0.2 --keep 0.6
//! cargo run --release --example evaluate -- dancer --clusters 13 --window 2
//! ```

use std::time::Instant;

use clap::Parser;
use rigidity::evaluation::evaluate;
use rigidity::solver::{Silent, SolverParams, solve};
use rigidity::synth::{SynthOptions, cylinder, dancer};

#[derive(Parser, Debug)]
struct Args {
    /// `cylinder` or `dancer`.
    dataset: String,
    #[arg(long, default_value_t = 3)]
    clusters: usize,
    #[arg(long, default_value_t = 3)]
    window: usize,
    #[arg(long, default_value_t = 0.0)]
    noise: f64,
    #[arg(long, default_value_t = 0.0)]
    outliers: f64,
    #[arg(long, default_value_t = 1.0)]
    keep: f64,
    #[arg(long)]
    points: Option<usize>,
    #[arg(long)]
    surface: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    neighbors: Option<usize>,
    #[arg(long)]
    fetch: Option<usize>,
    #[arg(long)]
    starving: Option<f64>,
    #[arg(long)]
    sigma_reset: Option<f64>,
    #[arg(long)]
    max_iterations: Option<usize>,
    #[arg(long)]
    frames: Option<usize>,
    #[arg(long)]
    per_part_sigma: bool,
    #[arg(long)]
    ridge: Option<f64>,
}

fn main() {
    let a = Args::parse();
    let opts = SynthOptions {
        noise: a.noise,
        outliers: a.outliers,
        keep: a.keep,
        points_per_frame: a.points,
        surface_sampling: a.surface,
        seed: a.seed,
        ..SynthOptions::default()
    };
    let mut seq = match a.dataset.as_str() {
        "cylinder" => cylinder(&opts),
        "dancer" => dancer(&opts),
        other => panic!("unknown dataset {other}"),
    };
    if let Some(n) = a.frames {
        seq.frames.truncate(n);
    }
    let d = SolverParams::default();
    let params = SolverParams {
        clusters: a.clusters,
        window: a.window,
        seed: a.seed,
        neighbors: a.neighbors.unwrap_or(d.neighbors),
        fetch: a.fetch.unwrap_or(d.fetch),
        starving_ratio: a.starving.unwrap_or(d.starving_ratio),
        sigma_reset: a.sigma_reset.unwrap_or(d.sigma_reset),
        max_iterations: a.max_iterations.unwrap_or(d.max_iterations),
        shared_variance: !a.per_part_sigma,
        covariance_ridge: a.ridge.unwrap_or(d.covariance_ridge),
        ..d
    };
    let start = Instant::now();
    let out = solve(&seq.mesh, &seq.frames, &params, &mut Silent).expect("solve");
    let secs = start.elapsed().as_secs_f64();
    let eval = evaluate(&seq, &out);
    print!("{}", eval.table());
    let iters: usize = out.frames.iter().map(|f| f.iterations).sum();
    println!(
        "{} vertices, {} frames, {iters} iterations, {:.2} s ({:.2} ms/iter); first failure: {:?}; events: {}",
        seq.mesh.vertices.len(),
        out.frames.len(),
        secs,
        1e3 * secs / iters as f64,
        eval.first_failure(),
        out.events.len()
    );
    println!(
        "purity: {:?}",
        eval.purity
            .iter()
            .map(|(l, p)| format!("{l}:{p:.3}"))
            .collect::<Vec<_>>()
    );
}
