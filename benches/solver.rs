//! Solver benchmark with fixed seeds and sizes: milliseconds per EM iteration and per
//! frame, on 1 and 2 threads.
//!
//! ```text
//! cargo bench --bench solver            # both problems
//! cargo bench --bench solver -- dancer  # one of them
//! ```
//!
//! Problems (docs/algorithm.md, "How we judge an implementation"):
//! - `cylinder`: the paper's cylinder, ~1300 vertices, every vertex observed, K=3, W=3,
//!   all 22 frames.
//! - `dancer`: a ~3000-vertex articulated figure, 1000 observations per frame, K=15,
//!   W=2, the first 40 frames, observed at its vertices (the paper's model).
//! - `dancer-surface`: the same figure and sizes captured as a sensor makes it (1000
//!   surface samples, 0.3 % noise, 10 % outliers) and solved with the surface model, the
//!   service's default: what a user's solve costs.
//!
//! The time per iteration is the wall time of the whole run divided by the number of
//! EM iterations it ran (so it includes the per-frame overheads), the best of
//! `REPEATS` runs.

use std::time::Instant;

use rigidity::solver::{Clusters, Silent, SolverParams, solve};
use rigidity::synth::{Capture, SynthOptions, SynthSequence, cylinder, dancer};

/// Runs per problem and thread count (the best is reported); `RIGIDITY_BENCH_REPEATS`
/// overrides it.
const REPEATS: usize = 5;
const THREADS: [usize; 2] = [1, 2];

struct Case {
    name: &'static str,
    sequence: SynthSequence,
    params: SolverParams,
}

fn cases() -> Vec<Case> {
    let cyl = cylinder(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    });
    let mut dan = dancer(&SynthOptions {
        seed: 1,
        points_per_frame: Some(1000),
        ..SynthOptions::default()
    });
    dan.frames.truncate(40);
    let mut dan_surface = dancer(&SynthOptions {
        seed: 1,
        capture: Capture::Surface,
        noise: 0.003,
        outliers: 0.1,
        points_per_frame: Some(1000),
        ..SynthOptions::default()
    });
    dan_surface.frames.truncate(40);
    vec![
        Case {
            name: "cylinder",
            sequence: cyl,
            params: SolverParams {
                clusters: Clusters::Count(3),
                window: 3,
                seed: 1,
                // Observed at its vertices: the paper's observation model.
                surface_spacing: 0.0,
                ..SolverParams::default()
            },
        },
        Case {
            name: "dancer",
            sequence: dan,
            params: SolverParams {
                clusters: Clusters::Count(15),
                window: 2,
                seed: 1,
                surface_spacing: 0.0,
                ..SolverParams::default()
            },
        },
        Case {
            name: "dancer-surface",
            sequence: dan_surface,
            params: SolverParams {
                clusters: Clusters::Count(15),
                window: 2,
                seed: 1,
                ..SolverParams::default()
            },
        },
    ]
}

fn main() {
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    println!(
        "{:<14} {:>7} {:>8} {:>6} {:>6} {:>7} {:>11} {:>10}",
        "problem", "threads", "vertices", "obs/f", "frames", "iters", "ms/iter", "ms/frame"
    );
    let repeats = std::env::var("RIGIDITY_BENCH_REPEATS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(REPEATS);
    for case in cases() {
        if !filter.is_empty() && !filter.iter().any(|f| case.name.contains(f.as_str())) {
            continue;
        }
        for threads in THREADS {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            let mut best = f64::INFINITY;
            let mut iterations = 0;
            for _ in 0..repeats {
                let start = Instant::now();
                let out = pool
                    .install(|| {
                        solve(
                            &case.sequence.mesh,
                            &case.sequence.frames,
                            &case.params,
                            &mut Silent,
                        )
                    })
                    .expect("benchmark problem solves");
                best = best.min(start.elapsed().as_secs_f64());
                iterations = out.frames.iter().map(|f| f.iterations).sum::<usize>();
            }
            let frames = case.sequence.frames.len();
            let obs = case
                .sequence
                .frames
                .iter()
                .map(|f| f.points.len())
                .sum::<usize>()
                / frames;
            println!(
                "{:<14} {:>7} {:>8} {:>6} {:>6} {:>7} {:>11.3} {:>10.2}",
                case.name,
                threads,
                case.sequence.mesh.vertices.len(),
                obs,
                frames,
                iterations,
                1e3 * best / iterations as f64,
                1e3 * best / frames as f64
            );
        }
    }
}
