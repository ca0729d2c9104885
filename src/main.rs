//! The `rigidity` command line. Thin: parses arguments and calls into the library.
//!
//! ```text
//! rigidity evaluate cylinder --set clusters=3 --set window=3
//! rigidity evaluate cylinder --noise 0.005 --outliers 0.2 --keep 0.6
//! rigidity evaluate dancer --set clusters=13 --set window=2 --json out.json
//! rigidity synth cylinder --out data/ && rigidity run --mesh data/mesh.glb \
//!     --sequence data/sequence.json --set clusters=3 --set window=3 --out result/ \
//!     && rigidity eval --result result/ --truth data/truth.json
//! rigidity synth gltf --model Fox.glb --animation Run --out fox/
//! rigidity bench accuracy --quick
//! rigidity serve --bind 127.0.0.1:8080 --database rigidity.sqlite3
//! rigidity migrate --database postgres://rigidity@db/rigidity
//! rigidity serve --role worker --database postgres://rigidity@db/rigidity
//! ```

mod cli;

use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use rigidity::evaluation::evaluate;
use rigidity::solver::{PartStatus, Silent, solve};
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
    /// Apply the store's migrations and exit (`serve` also applies them at start).
    Migrate(rigidity::service::MigrateArgs),
    /// Print every solver parameter with its default (JSON: the service's `params`).
    Params,
}

/// Options of `rigidity evaluate` (solver defaults unless given).
#[derive(clap::Args, Debug)]
struct EvaluateArgs {
    /// `cylinder` (the paper's §6.1), `dancer` (a 13-part figure, 200 frames) or `arm` (a
    /// 5-part robot arm of boxes remeshed as one surface, 185 frames).
    dataset: String,
    /// How the poses are observed; `--seed` also seeds the solver.
    #[command(flatten)]
    observation: cli::synth::ObservationArgs,
    /// Only the first N frames.
    #[arg(long)]
    frames: Option<usize>,
    /// The solver's parameters over this command's own defaults: `clusters` 3, `window`
    /// 3, `seed` the observation's, and with `--capture vertices` `surface_spacing` 0.
    #[command(flatten)]
    solver: cli::params::ParamArgs,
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
        Some(Command::Migrate(a)) => rigidity::service::migrate_blocking(&a),
        Some(Command::Params) => cli::params::print_defaults(),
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
    let mut base = serde_json::Map::new();
    base.insert("clusters".into(), 3.into());
    base.insert("window".into(), 3.into());
    base.insert("seed".into(), a.observation.seed.into());
    if a.observation.capture == rigidity::synth::Capture::Vertices {
        // Points at the vertices want the paper's observation model.
        base.insert("surface_spacing".into(), 0.into());
    }
    let params = a.solver.resolve(base)?;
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
