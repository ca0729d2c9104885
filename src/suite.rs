//! The accuracy suite: the yardstick every change to the solver is judged by.
//!
//! A fixed matrix of solves — [`Case`]s (the real models' clips, the synthetic datasets,
//! procedural creatures) × [`Capture`]s × [`ClusterChoice`]s × seeds — each generated,
//! solved and scored against its ground truth with [`crate::evaluation`]. Each solve gives
//! a [`SolveScore`]; [`summarise`] folds the seeds of a case into a [`CaseSummary`] (median
//! and worst) and the cases of a family into an [`Aggregate`] (failure rate, median of the
//! soft means, 90th percentile of the worst frames). [`markdown`] renders the tables that
//! `docs/accuracy.md` holds.
//!
//! Every capture but `vertices` is a sensor's: [`POINTS`] inliers per frame with
//! [`NOISE`] and [`OUTLIERS`]; `vertices` is exact, the paper's setting, as the control.
//! Seed `s` seeds both the data (the observations; a creature's shape is its case) and
//! the solver, so that the seeds vary both.
//!
//! Pure but for the clock and its threads: the models come in parsed, and the runner
//! reports progress through a callback.

use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use crate::evaluation::{FAILURE_THRESHOLD, evaluate};
use crate::geometry::Real;
use crate::io::pose::SkinnedModel;
use crate::solver::{Silent, SolverParams, solve};
use crate::synth::{
    Capture, CreatureOptions, SynthOptions, SynthSequence, arm, creature, cylinder, dancer,
    from_gltf,
};

/// Inlier points per frame of every capture.
pub const POINTS: usize = 1000;
/// Noise of the sensor captures, as a fraction of the diagonal: about a depth camera's at
/// a couple of metres from a person.
pub const NOISE: Real = 0.003;
/// Fraction of outliers in the sensor captures' frames.
pub const OUTLIERS: Real = 0.1;
/// Frame rate the real models' clips are sampled at.
pub const MODEL_FPS: Real = 30.0;

/// Where a case comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    /// A skinned, animated glTF model, posed with its own skin.
    Real,
    /// The hand-built synthetic datasets: the cylinder, the dancer, the arm.
    Synthetic,
    /// A procedural creature ([`crate::synth::creature`]).
    Creature,
}

impl Family {
    /// Every family, in table order.
    pub const ALL: [Family; 3] = [Family::Real, Family::Synthetic, Family::Creature];

    /// The family's name in tables.
    pub fn name(&self) -> &'static str {
        match self {
            Family::Real => "real",
            Family::Synthetic => "synthetic",
            Family::Creature => "creatures",
        }
    }
}

/// The sequence of a case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// [`cylinder`].
    Cylinder,
    /// [`dancer`].
    Dancer,
    /// [`arm`].
    Arm,
    /// [`creature`] with these options.
    Creature(CreatureOptions),
    /// A clip of a model file (by file name, as the caller's models map holds it).
    Model {
        /// File name, e.g. `Fox.glb`.
        file: String,
        /// The clip's name, or `#i` for the i-th.
        clip: String,
    },
}

/// One sequence of the matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Case {
    /// Short name, e.g. `fox-run`, `creature-7`.
    pub name: String,
    /// Which family's aggregates it counts in.
    pub family: Family,
    /// What it is.
    pub source: Source,
    /// The first frames solved (the sequence is generated whole, so the outlier volume
    /// and the sensors are those of the whole clip).
    pub frames: usize,
}

/// How many parts the solver is told to find.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClusterChoice {
    /// `"clusters": "auto"`: the parts are learnt, as a user who does not know the count
    /// asks.
    Auto,
    /// `"clusters"` = the true number of parts.
    True,
}

impl ClusterChoice {
    /// The choice's name in tables.
    pub fn name(self) -> &'static str {
        match self {
            ClusterChoice::Auto => "auto",
            ClusterChoice::True => "true",
        }
    }
}

/// One solve of the matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Solve {
    /// Index into the matrix's cases.
    pub case: usize,
    /// How the sequence is observed.
    pub capture: Capture,
    /// How many parts the solver is told of.
    pub clusters: ClusterChoice,
    /// Seed of the observations and of the solver.
    pub seed: u64,
}

/// What the suite runs: the cases, and every solve of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Matrix {
    /// Every case.
    pub cases: Vec<Case>,
    /// Every solve, in the order they are listed (not run).
    pub solves: Vec<Solve>,
    /// Solver parameters set over every solve's (none in the suite itself: a way to
    /// measure a change of parameter without a change of code).
    #[serde(default)]
    pub params: serde_json::Map<String, serde_json::Value>,
}

/// Creatures of the full suite, seeds `0..FULL_CREATURES`.
pub const FULL_CREATURES: u64 = 20;
/// Frames of a creature's sequence (one second at 30 fps): with [`FULL_FRAMES`], what
/// keeps the full suite to about an hour on two cores.
pub const CREATURE_FRAMES: usize = 30;
/// The longest stretch of a real model's clip solved in the full suite (one second at
/// 30 fps; the Fox's *Walk* is 22 frames, the robot's *Running* and *Walking* 29).
pub const FULL_FRAMES: usize = 30;
/// Solver and data seeds of the full suite.
pub const FULL_SEEDS: [u64; 3] = [1, 2, 3];

/// The matrix: the full suite, or the `quick` subset CI runs (a few small cases, one
/// seed, a few minutes on two cores).
///
/// The full suite solves every case under every capture with `auto` at every seed of
/// [`FULL_SEEDS`], and with the true count under the `surface` capture only (the count
/// matters less than the capture, and the true-count solves would double the time).
/// Creatures alternate in size: every tenth is fine ([`FINE_VERTICES`]), the others
/// coarse (1–1.5 k vertices, as game assets are). The dancer keeps 40 frames and the arm
/// 60, which its four joints need to have all started.
pub fn matrix(quick: bool) -> Matrix {
    let model = |name: &str, file: &str, clip: &str, frames: usize| Case {
        name: name.to_owned(),
        family: Family::Real,
        source: Source::Model {
            file: file.to_owned(),
            clip: clip.to_owned(),
        },
        frames,
    };
    let synthetic = |name: &str, source: Source, frames: usize| Case {
        name: name.to_owned(),
        family: Family::Synthetic,
        source,
        frames,
    };
    let beast = |seed: u64, vertices: usize, frames: usize| Case {
        name: format!("creature-{seed}"),
        family: Family::Creature,
        source: Source::Creature(CreatureOptions {
            seed,
            vertices,
            frames,
        }),
        frames,
    };
    if quick {
        let cases = vec![
            synthetic("cylinder", Source::Cylinder, 22),
            model("fox-walk", "Fox.glb", "Walk", 22),
            beast(0, 1200, 20),
            beast(1, 1200, 20),
        ];
        let mut solves = Vec::new();
        for case in 0..cases.len() {
            for capture in Capture::ALL {
                solves.push(Solve {
                    case,
                    capture,
                    clusters: ClusterChoice::Auto,
                    seed: 1,
                });
            }
        }
        solves.push(Solve {
            case: 0,
            capture: Capture::Surface,
            clusters: ClusterChoice::True,
            seed: 1,
        });
        return Matrix {
            cases,
            solves,
            params: Default::default(),
        };
    }

    let f = FULL_FRAMES;
    let mut cases = vec![
        model("fox-run", "Fox.glb", "Run", f),
        model("fox-walk", "Fox.glb", "Walk", f),
        model("fox-survey", "Fox.glb", "Survey", f),
        model("robot-running", "RobotExpressive.glb", "Running", f),
        model("robot-walking", "RobotExpressive.glb", "Walking", f),
        model("robot-dance", "RobotExpressive.glb", "Dance", f),
        model("cesiumman", "CesiumMan.glb", "#0", f),
        model("riggedfigure", "RiggedFigure.glb", "#0", f),
        synthetic("cylinder", Source::Cylinder, 22),
        synthetic("dancer", Source::Dancer, 40),
        synthetic("arm", Source::Arm, 60),
    ];
    cases.extend(
        (0..FULL_CREATURES)
            .map(|seed| beast(seed, creature_vertices(seed), CREATURE_FRAMES))
            .collect::<Vec<_>>(),
    );
    let mut solves = Vec::new();
    for case in 0..cases.len() {
        for capture in Capture::ALL {
            for seed in FULL_SEEDS {
                solves.push(Solve {
                    case,
                    capture,
                    clusters: ClusterChoice::Auto,
                    seed,
                });
                if capture == Capture::Surface {
                    solves.push(Solve {
                        case,
                        capture,
                        clusters: ClusterChoice::True,
                        seed,
                    });
                }
            }
        }
    }
    Matrix {
        cases,
        solves,
        params: Default::default(),
    }
}

/// Vertices of the fine creatures.
pub const FINE_VERTICES: usize = 10_000;

/// A creature's vertex count in the full suite: every tenth fine, the others coarse,
/// 1 k or 1.5 k.
fn creature_vertices(seed: u64) -> usize {
    if seed % 10 == 9 {
        FINE_VERTICES
    } else {
        1000 + 500 * (seed % 2) as usize
    }
}

/// The observation options of a capture at a seed.
pub fn synth_options(capture: Capture, seed: u64) -> SynthOptions {
    let sensor = capture != Capture::Vertices;
    SynthOptions {
        capture,
        noise: if sensor { NOISE } else { 0.0 },
        outliers: if sensor { OUTLIERS } else { 0.0 },
        points_per_frame: Some(POINTS),
        seed,
        ..SynthOptions::default()
    }
}

/// The case's sequence as `capture` observes it at `seed`, cut to the case's frames.
///
/// # Errors
///
/// A model file the map lacks, or a clip the model lacks.
pub fn sequence(
    case: &Case,
    capture: Capture,
    seed: u64,
    models: &HashMap<String, SkinnedModel>,
) -> Result<SynthSequence, String> {
    let opts = synth_options(capture, seed);
    let mut s = match &case.source {
        Source::Cylinder => cylinder(&opts),
        Source::Dancer => dancer(&opts),
        Source::Arm => arm(&opts),
        Source::Creature(shape) => creature(shape, &opts),
        Source::Model { file, clip } => {
            let model = models
                .get(file)
                .ok_or_else(|| format!("{}: model {file} not loaded", case.name))?;
            let index = model
                .clip_index(clip)
                .ok_or_else(|| format!("{}: {file} has no clip {clip}", case.name))?;
            from_gltf(model, index, MODEL_FPS, &opts)
        }
    };
    s.frames.truncate(case.frames.max(1));
    Ok(s)
}

/// The solver's parameters for a solve: a user's job with `clusters` and `seed` and
/// nothing else, then `overrides`. Under the `vertices` capture, whose points are the
/// vertices themselves, the job also asks for the paper's observation model
/// (`"surface_spacing": 0`), as a client who knows that would: the mixture of surface
/// points is for surface samples.
///
/// # Errors
///
/// `overrides` that are no valid parameters.
pub fn params(
    clusters: ClusterChoice,
    true_parts: usize,
    seed: u64,
    capture: Capture,
    overrides: &serde_json::Map<String, serde_json::Value>,
) -> Result<SolverParams, String> {
    let mut json = match clusters {
        ClusterChoice::Auto => serde_json::json!({"clusters": "auto", "seed": seed}),
        ClusterChoice::True => serde_json::json!({"clusters": true_parts, "seed": seed}),
    };
    let object = json.as_object_mut().expect("an object");
    if capture == Capture::Vertices {
        object.insert("surface_spacing".into(), 0.into());
    }
    for (k, v) in overrides {
        object.insert(k.clone(), v.clone());
    }
    serde_json::from_value(json).map_err(|e| e.to_string())
}

/// The scores of one solve (errors as fractions of the reference diagonal).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveScore {
    /// What was solved.
    pub solve: Solve,
    /// Adjusted Rand index of the segmentation against the true parts.
    pub ari: f64,
    /// Mean over frames of the soft (β-blended) vertex error.
    pub soft_mean: Real,
    /// The worst frame's soft error.
    pub soft_worst: Real,
    /// The index of that frame.
    pub worst_frame: usize,
    /// The true part worst tracked in that frame (by the soft error of its vertices), and
    /// that error.
    pub worst_part: (String, Real),
    /// The first frame over [`FAILURE_THRESHOLD`], if any.
    pub first_failure: Option<usize>,
    /// The worst frame's hard error (each vertex by its most likely part).
    pub hard_worst: Real,
    /// The worst frame's distance to the true surface.
    pub surface_worst: Real,
    /// Frame 0's soft error (every true motion is the identity there).
    pub frame0: Real,
    /// Outlier precision and recall, pooled over frames (precision 1 when none was
    /// flagged); `None` when the capture injects no outlier.
    pub outliers: Option<[f64; 2]>,
    /// Frames over [`FAILURE_THRESHOLD`].
    pub failed_frames: usize,
    /// Frames scored.
    pub frames: usize,
    /// Parts with vertices in the result.
    pub parts: usize,
    /// True parts.
    pub true_parts: usize,
    /// Wall-clock seconds of the solve alone.
    pub seconds: f64,
    /// Why there is no result, when the solve or the data failed (the scores are then
    /// the worst possible: a failure).
    pub error: Option<String>,
    /// Every frame's errors, in order (empty without a result).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub per_frame: Vec<FrameDetail>,
    /// Every learned part with vertices and the true parts its vertices belong to
    /// (`argmax β`), largest share first (empty without a result).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub composition: Vec<PartDetail>,
}

/// One frame of a solve (errors as fractions of the reference diagonal): where a
/// solve goes wrong, and which true part does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameDetail {
    /// Index of the frame in the sequence.
    pub index: usize,
    /// Soft (β-blended) vertex error.
    pub soft: Real,
    /// Hard vertex error (each vertex by its most likely part).
    pub hard: Real,
    /// Distance to the true surface (blind to sliding along it).
    pub surface: Real,
    /// The true part furthest off (RMS of its vertices' soft error), and that error.
    pub worst_part: (String, Real),
}

/// A learned part and the true parts of its vertices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartDetail {
    /// The learned part (its slot).
    pub part: usize,
    /// `(true part, vertices)`, most vertices first.
    pub vertices: Vec<(String, usize)>,
}

impl SolveScore {
    /// A tracking failure: a frame over [`FAILURE_THRESHOLD`], or no result.
    pub fn failed(&self) -> bool {
        self.failed_frames > 0 || self.error.is_some()
    }
}

/// Generates, solves and scores one solve.
pub fn run_solve(
    matrix: &Matrix,
    solve: &Solve,
    models: &HashMap<String, SkinnedModel>,
) -> SolveScore {
    let failed = |error: String, true_parts: usize| SolveScore {
        solve: solve.clone(),
        ari: 0.0,
        soft_mean: 1.0,
        soft_worst: 1.0,
        worst_frame: 0,
        worst_part: (String::new(), 1.0),
        first_failure: None,
        hard_worst: 1.0,
        surface_worst: 1.0,
        frame0: 1.0,
        outliers: Some([0.0, 0.0]),
        failed_frames: 0,
        frames: 0,
        parts: 0,
        true_parts,
        seconds: 0.0,
        error: Some(error),
        per_frame: Vec::new(),
        composition: Vec::new(),
    };
    let case = &matrix.cases[solve.case];
    let seq = match sequence(case, solve.capture, solve.seed, models) {
        Ok(s) => s,
        Err(e) => return failed(e, 0),
    };
    let true_parts = seq.truth.part_count;
    let p = match params(
        solve.clusters,
        true_parts,
        solve.seed,
        solve.capture,
        &matrix.params,
    ) {
        Ok(p) => p,
        Err(e) => return failed(format!("the parameters: {e}"), true_parts),
    };
    let start = Instant::now();
    let out = match solve_sequence(&seq, &p) {
        Ok(out) => out,
        Err(e) => return failed(format!("{}: {e}", case.name), true_parts),
    };
    let seconds = start.elapsed().as_secs_f64();
    let eval = evaluate(&seq, &out);
    let softs: Vec<Real> = eval.frames.iter().map(|f| f.soft).collect();
    let worst = eval
        .frames
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.soft.total_cmp(&b.1.soft))
        .map_or(0, |(i, _)| i);
    let per_frame: Vec<FrameDetail> = eval
        .frames
        .iter()
        .zip(&out.frames)
        .map(|(f, r)| FrameDetail {
            index: f.index,
            soft: f.soft,
            hard: f.hard,
            surface: f.surface,
            worst_part: worst_part(&seq, &r.deformed, r.index),
        })
        .collect();
    let names = &seq.truth.part_names;
    let composition: Vec<PartDetail> = eval
        .composition
        .iter()
        .map(|(part, counts)| PartDetail {
            part: *part,
            vertices: counts
                .iter()
                .map(|(t, n)| (names[*t].clone(), *n))
                .collect(),
        })
        .collect();
    SolveScore {
        solve: solve.clone(),
        ari: eval.ari,
        soft_mean: softs.iter().sum::<Real>() / softs.len().max(1) as Real,
        soft_worst: eval.max_soft(),
        worst_frame: out.frames[worst].index,
        worst_part: per_frame
            .get(worst)
            .map_or((String::new(), 0.0), |f| f.worst_part.clone()),
        first_failure: eval.first_failure(),
        hard_worst: eval.max_hard(),
        surface_worst: eval.max_surface(),
        frame0: eval.frames.first().map_or(1.0, |f| f.soft),
        outliers: (eval.outliers.true_positives + eval.outliers.false_negatives > 0)
            .then_some([eval.outliers.precision, eval.outliers.recall]),
        failed_frames: softs.iter().filter(|&&s| s > FAILURE_THRESHOLD).count(),
        frames: softs.len(),
        // The composition lists every part that holds vertices (by argmax β).
        parts: composition.len(),
        true_parts,
        seconds,
        error: None,
        per_frame,
        composition,
    }
}

/// The true part whose vertices `deformed` puts furthest from the truth of `frame` (RMS,
/// as a fraction of the diagonal).
fn worst_part(
    seq: &SynthSequence,
    deformed: &[crate::geometry::Vec3],
    frame: usize,
) -> (String, Real) {
    let parts = seq.truth.part_count;
    let (mut sum, mut count) = (vec![0.0; parts], vec![0usize; parts]);
    for ((y, x), &k) in deformed
        .iter()
        .zip(&seq.truth.positions[frame])
        .zip(&seq.truth.labels)
    {
        sum[k] += (y - x).norm_squared();
        count[k] += 1;
    }
    let diagonal = seq.mesh.bbox().diagonal();
    (0..parts)
        .filter(|&k| count[k] > 0)
        .map(|k| (k, (sum[k] / count[k] as Real).sqrt() / diagonal))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or((String::new(), 0.0), |(k, e)| {
            (seq.truth.part_names[k].clone(), e)
        })
}

fn solve_sequence(
    seq: &SynthSequence,
    params: &SolverParams,
) -> Result<crate::solver::SolverOutput, crate::solver::SolverError> {
    solve(&seq.mesh, &seq.frames, params, &mut Silent)
}

/// Runs every solve of `matrix`, `jobs` at a time, the costliest first, calling `done` as
/// each ends; returns the scores in the matrix's order.
///
/// Each job is a thread with a rayon pool of its own, of `threads` threads, that its
/// solves run in: nested in one shared pool, a solve waiting on its own parallel loop would
/// pick up a whole other solve and wait for it. The scores do not depend on `jobs` or
/// `threads` (the solver's output does not depend on its pool), only the seconds do.
pub fn run(
    matrix: &Matrix,
    models: &HashMap<String, SkinnedModel>,
    jobs: usize,
    threads: usize,
    done: &(dyn Fn(&SolveScore) + Sync),
) -> Vec<SolveScore> {
    let mut order: Vec<usize> = (0..matrix.solves.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(cost(matrix, &matrix.solves[i], models)));
    let next = AtomicUsize::new(0);
    let scores = Mutex::new(Vec::with_capacity(order.len()));
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads.max(1))
                    .build()
                    .expect("a thread pool");
                while let Some(&i) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let score = pool.install(|| run_solve(matrix, &matrix.solves[i], models));
                    done(&score);
                    scores.lock().expect("no job panicked").push((i, score));
                }
            });
        }
    });
    let mut scores = scores.into_inner().expect("no job panicked");
    scores.sort_by_key(|(i, _)| *i);
    scores.into_iter().map(|(_, s)| s).collect()
}

/// A rough cost of a solve, to start the long ones first: frames × vertices.
fn cost(matrix: &Matrix, solve: &Solve, models: &HashMap<String, SkinnedModel>) -> usize {
    let case = &matrix.cases[solve.case];
    let vertices = match &case.source {
        Source::Cylinder => 1314,
        Source::Dancer | Source::Arm => 3000,
        Source::Creature(c) => c.vertices,
        Source::Model { file, .. } => models.get(file).map_or(0, |m| m.vertex_count()),
    };
    case.frames * vertices
}

/// The seeds of one case under one capture and cluster choice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseSummary {
    /// The case's name.
    pub case: String,
    /// Its family.
    pub family: Family,
    /// The capture.
    pub capture: Capture,
    /// The cluster choice.
    pub clusters: ClusterChoice,
    /// Solves (seeds).
    pub solves: usize,
    /// ARI: median and worst (least) over seeds.
    pub ari: [f64; 2],
    /// Soft error mean: median and worst.
    pub soft_mean: [Real; 2],
    /// Worst frame's soft error: median and worst.
    pub soft_worst: [Real; 2],
    /// Worst frame's hard error: median and worst.
    pub hard_worst: [Real; 2],
    /// Worst frame's surface error: median and worst.
    pub surface_worst: [Real; 2],
    /// Frame 0's soft error: median and worst.
    pub frame0: [Real; 2],
    /// Outlier precision: median and worst (`None` without outliers).
    pub precision: Option<[f64; 2]>,
    /// Outlier recall: median and worst (`None` without outliers).
    pub recall: Option<[f64; 2]>,
    /// Solves with a tracking failure.
    pub failures: usize,
    /// Parts learnt: median (the true count beside it).
    pub parts: f64,
    /// True parts.
    pub true_parts: usize,
    /// Seconds per solve: median.
    pub seconds: f64,
}

/// A family's solves under one capture and cluster choice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// The family, or `None` for every family together.
    pub family: Option<Family>,
    /// The capture.
    pub capture: Capture,
    /// The cluster choice.
    pub clusters: ClusterChoice,
    /// Solves.
    pub solves: usize,
    /// Fraction of the solves with a tracking failure.
    pub failure_rate: f64,
    /// Median over solves of the soft error mean.
    pub soft_mean_median: Real,
    /// 90th percentile over solves of the worst frame's soft error.
    pub soft_worst_p90: Real,
    /// Median over solves of the ARI.
    pub ari_median: f64,
    /// Median over solves of frame 0's error.
    pub frame0_median: Real,
    /// Median over solves of the outlier precision and recall (`None` without outliers).
    pub outliers_median: Option<[f64; 2]>,
}

/// Everything a run of the suite tells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// What was run.
    pub matrix: Matrix,
    /// Every solve's scores, in the matrix's order.
    pub scores: Vec<SolveScore>,
    /// Per case, capture and cluster choice.
    pub cases: Vec<CaseSummary>,
    /// Per family (and all together), capture and cluster choice.
    pub aggregates: Vec<Aggregate>,
}

/// The median of `x` (the mean of the two middle values for an even count; 0 when empty).
pub fn median(x: &[f64]) -> f64 {
    percentile(x, 0.5)
}

/// The `q`-quantile of `x`, linear between the order statistics (`q` in `[0, 1]`; 0 when
/// empty).
pub fn percentile(x: &[f64], q: f64) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let at = q * (s.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    s[lo] + (s[hi] - s[lo]) * (at - lo as f64)
}

/// The outlier precision (`which` 0) or recall (1) of every solve that has outliers;
/// `None` when none has.
fn outliers(g: &[&SolveScore], which: usize) -> Option<Vec<f64>> {
    let v: Vec<f64> = g
        .iter()
        .filter_map(|s| s.outliers.map(|o| o[which]))
        .collect();
    (!v.is_empty()).then_some(v)
}

/// Folds the scores into per-case summaries and per-family aggregates.
pub fn summarise(matrix: Matrix, scores: Vec<SolveScore>) -> Report {
    type Key = (usize, usize, ClusterChoice);
    let capture_index = |c: Capture| Capture::ALL.iter().position(|&x| x == c).unwrap_or(0);
    let mut groups: BTreeMap<Key, Vec<&SolveScore>> = BTreeMap::new();
    for s in &scores {
        let key = (
            s.solve.case,
            capture_index(s.solve.capture),
            s.solve.clusters,
        );
        groups.entry(key).or_default().push(s);
    }
    let med_worst_low = |v: Vec<f64>| [median(&v), v.iter().copied().fold(f64::INFINITY, f64::min)];
    let med_worst_high = |v: Vec<f64>| [median(&v), v.iter().copied().fold(0.0, f64::max)];
    let cases = groups
        .iter()
        .map(|(&(case, capture, clusters), g)| {
            let pick = |f: fn(&SolveScore) -> f64| g.iter().map(|s| f(s)).collect::<Vec<_>>();
            CaseSummary {
                case: matrix.cases[case].name.clone(),
                family: matrix.cases[case].family.clone(),
                capture: Capture::ALL[capture],
                clusters,
                solves: g.len(),
                ari: med_worst_low(pick(|s| s.ari)),
                soft_mean: med_worst_high(pick(|s| s.soft_mean)),
                soft_worst: med_worst_high(pick(|s| s.soft_worst)),
                hard_worst: med_worst_high(pick(|s| s.hard_worst)),
                surface_worst: med_worst_high(pick(|s| s.surface_worst)),
                frame0: med_worst_high(pick(|s| s.frame0)),
                precision: outliers(g, 0).map(med_worst_low),
                recall: outliers(g, 1).map(med_worst_low),
                failures: g.iter().filter(|s| s.failed()).count(),
                parts: median(&pick(|s| s.parts as f64)),
                true_parts: g.iter().map(|s| s.true_parts).max().unwrap_or(0),
                seconds: median(&pick(|s| s.seconds)),
            }
        })
        .collect();

    let mut aggregates = Vec::new();
    for clusters in [ClusterChoice::Auto, ClusterChoice::True] {
        for capture in Capture::ALL {
            for family in Family::ALL.into_iter().map(Some).chain([None]) {
                let g: Vec<&SolveScore> = scores
                    .iter()
                    .filter(|s| {
                        s.solve.clusters == clusters
                            && s.solve.capture == capture
                            && family
                                .as_ref()
                                .is_none_or(|f| matrix.cases[s.solve.case].family == *f)
                    })
                    .collect();
                if g.is_empty() {
                    continue;
                }
                let pick = |f: fn(&SolveScore) -> f64| g.iter().map(|s| f(s)).collect::<Vec<_>>();
                aggregates.push(Aggregate {
                    family,
                    capture,
                    clusters,
                    solves: g.len(),
                    failure_rate: g.iter().filter(|s| s.failed()).count() as f64 / g.len() as f64,
                    soft_mean_median: median(&pick(|s| s.soft_mean)),
                    soft_worst_p90: percentile(&pick(|s| s.soft_worst), 0.9),
                    ari_median: median(&pick(|s| s.ari)),
                    frame0_median: median(&pick(|s| s.frame0)),
                    outliers_median: outliers(&g, 0)
                        .zip(outliers(&g, 1))
                        .map(|(p, r)| [median(&p), median(&r)]),
                });
            }
        }
    }
    Report {
        matrix,
        scores,
        cases,
        aggregates,
    }
}

/// A percentage with two decimals.
fn pct(x: Real) -> String {
    format!("{:.2}", 100.0 * x)
}

/// The aggregates as a Markdown table: a row per cluster choice, capture and family.
pub fn aggregate_table(report: &Report) -> String {
    let mut s = String::from(
        "| clusters | capture | family | solves | failure rate | median soft mean % | p90 worst frame % | median ARI | median frame 0 % | outliers P / R |\n\
         |---|---|---|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for a in &report.aggregates {
        s += &format!(
            "| {} | {} | {} | {} | {:.1} % | {} | {} | {:.3} | {} | {} |\n",
            a.clusters.name(),
            a.capture,
            a.family.as_ref().map_or("all", |f| f.name()),
            a.solves,
            100.0 * a.failure_rate,
            pct(a.soft_mean_median),
            pct(a.soft_worst_p90),
            a.ari_median,
            pct(a.frame0_median),
            a.outliers_median
                .map_or("—".to_owned(), |[p, r]| format!("{p:.3} / {r:.3}")),
        );
    }
    s
}

/// The per-case summaries as a Markdown table (median / worst over seeds).
pub fn case_table(report: &Report) -> String {
    let mut s = String::from(
        "| case | capture | clusters | ARI | soft mean % | worst frame % | hard worst % | surface worst % | frame 0 % | outliers P | outliers R | failures | parts (true) | s |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---:|---|---:|\n",
    );
    let pair = |x: [f64; 2], f: &dyn Fn(f64) -> String| format!("{} / {}", f(x[0]), f(x[1]));
    let p = |x: f64| pct(x);
    let r = |x: f64| format!("{x:.3}");
    for c in &report.cases {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}/{} | {} ({}) | {:.1} |\n",
            c.case,
            c.capture,
            c.clusters.name(),
            pair(c.ari, &r),
            pair(c.soft_mean, &p),
            pair(c.soft_worst, &p),
            pair(c.hard_worst, &p),
            pair(c.surface_worst, &p),
            pair(c.frame0, &p),
            c.precision.map_or("—".to_owned(), |x| pair(x, &r)),
            c.recall.map_or("—".to_owned(), |x| pair(x, &r)),
            c.failures,
            c.solves,
            c.parts,
            c.true_parts,
            c.seconds,
        );
    }
    s
}

/// The `worst` solves by worst frame, worst first.
pub fn worst_solves(report: &Report, worst: usize) -> Vec<&SolveScore> {
    let mut v: Vec<&SolveScore> = report.scores.iter().collect();
    v.sort_by(|a, b| b.soft_worst.total_cmp(&a.soft_worst));
    v.truncate(worst);
    v
}

/// The `worst` solves as a Markdown table: where each is worst, and which part.
pub fn worst_table(report: &Report, worst: usize) -> String {
    let mut s = String::from(
        "| case | capture | clusters | seed | worst frame % (index) | first failure | worst part there (its error %) | ARI | parts (true) |\n\
         |---|---|---|---:|---|---:|---|---:|---|\n",
    );
    for w in worst_solves(report, worst) {
        s += &format!(
            "| {} | {} | {} | {} | {} ({}) | {} | {} ({:.1}) | {:.3} | {} ({}) |\n",
            report.matrix.cases[w.solve.case].name,
            w.solve.capture,
            w.solve.clusters.name(),
            w.solve.seed,
            pct(w.soft_worst),
            w.worst_frame,
            w.first_failure.map_or("—".to_owned(), |f| f.to_string()),
            w.worst_part.0,
            100.0 * w.worst_part.1,
            w.ari,
            w.parts,
            w.true_parts
        );
    }
    s
}

/// True parts a learned part's line in [`detail_table`] names at most.
const DETAIL_PARTS: usize = 5;

/// Every solve frame by frame, as Markdown: its errors, the true part furthest off, and
/// what each learned part is made of (where a solve goes wrong, and on which part).
pub fn detail_table(report: &Report) -> String {
    let mut s = String::new();
    for w in &report.scores {
        s += &format!(
            "### {} {} {} seed {}\n\n",
            report.matrix.cases[w.solve.case].name,
            w.solve.capture,
            w.solve.clusters.name(),
            w.solve.seed
        );
        if let Some(e) = &w.error {
            s += &format!("no result: {e}\n\n");
            continue;
        }
        s += "| frame | soft % | hard % | surface % | worst true part (its error %) |\n\
              |---:|---:|---:|---:|---|\n";
        for f in &w.per_frame {
            s += &format!(
                "| {} | {} | {} | {} | {} ({:.1}) |\n",
                f.index,
                pct(f.soft),
                pct(f.hard),
                pct(f.surface),
                f.worst_part.0,
                100.0 * f.worst_part.1
            );
        }
        s += "\nLearned parts (vertices by true part, most first):\n\n";
        for p in &w.composition {
            let shares: Vec<String> = p
                .vertices
                .iter()
                .take(DETAIL_PARTS)
                .map(|(name, n)| format!("{name} {n}"))
                .collect();
            let rest = p.vertices.len().saturating_sub(DETAIL_PARTS);
            let more = if rest > 0 {
                format!(", {rest} more")
            } else {
                String::new()
            };
            s += &format!("- part {}: {}{more}\n", p.part, shares.join(", "));
        }
        s += "\n";
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_between_order_statistics() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&[]), 0.0);
        let x: Vec<f64> = (0..11).map(f64::from).collect();
        assert!((percentile(&x, 0.9) - 9.0).abs() < 1e-12);
        assert!((percentile(&[0.0, 10.0], 0.9) - 9.0).abs() < 1e-12);
    }

    #[test]
    fn the_full_matrix_has_what_the_yardstick_asks() {
        let m = matrix(false);
        let creatures = m
            .cases
            .iter()
            .filter(|c| c.family == Family::Creature)
            .count();
        assert!(creatures >= 20);
        let real: Vec<&str> = m
            .cases
            .iter()
            .filter(|c| c.family == Family::Real)
            .map(|c| c.name.as_str())
            .collect();
        for clip in [
            "fox-run",
            "fox-walk",
            "fox-survey",
            "robot-running",
            "cesiumman",
            "riggedfigure",
        ] {
            assert!(real.contains(&clip), "{clip}");
        }
        // Every case under every capture at three seeds with auto.
        for case in 0..m.cases.len() {
            for capture in Capture::ALL {
                let seeds = m
                    .solves
                    .iter()
                    .filter(|s| {
                        s.case == case && s.capture == capture && s.clusters == ClusterChoice::Auto
                    })
                    .count();
                assert_eq!(seeds, 3);
            }
        }
        assert!(m.solves.iter().any(|s| s.clusters == ClusterChoice::True));
    }

    fn score(case: usize, soft_worst: Real, failed_frames: usize) -> SolveScore {
        SolveScore {
            solve: Solve {
                case,
                capture: Capture::Surface,
                clusters: ClusterChoice::Auto,
                seed: 1,
            },
            ari: 1.0 - soft_worst,
            soft_mean: soft_worst / 2.0,
            soft_worst,
            worst_frame: 0,
            worst_part: ("p".into(), soft_worst),
            first_failure: None,
            hard_worst: soft_worst,
            surface_worst: soft_worst,
            frame0: 0.0,
            outliers: Some([1.0, 1.0]),
            failed_frames,
            frames: 10,
            parts: 3,
            true_parts: 3,
            seconds: 1.0,
            error: None,
            per_frame: Vec::new(),
            composition: Vec::new(),
        }
    }

    #[test]
    fn summaries_take_medians_worsts_and_failure_rates() {
        let m = Matrix {
            cases: vec![
                Case {
                    name: "a".into(),
                    family: Family::Synthetic,
                    source: Source::Cylinder,
                    frames: 10,
                },
                Case {
                    name: "b".into(),
                    family: Family::Real,
                    source: Source::Arm,
                    frames: 10,
                },
            ],
            solves: vec![],
            params: Default::default(),
        };
        let scores = vec![
            score(0, 0.01, 0),
            score(0, 0.02, 0),
            score(0, 0.09, 2),
            score(1, 0.03, 0),
        ];
        let r = summarise(m, scores);
        let a = &r.cases[0];
        assert_eq!((a.case.as_str(), a.solves, a.failures), ("a", 3, 1));
        assert_eq!(a.soft_worst, [0.02, 0.09]);
        assert!((a.ari[1] - 0.91).abs() < 1e-12);
        let synthetic = r
            .aggregates
            .iter()
            .find(|g| g.family == Some(Family::Synthetic))
            .unwrap();
        assert!((synthetic.failure_rate - 1.0 / 3.0).abs() < 1e-12);
        let all = r.aggregates.iter().find(|g| g.family.is_none()).unwrap();
        assert_eq!(all.solves, 4);
        assert!((all.soft_worst_p90 - percentile(&[0.01, 0.02, 0.09, 0.03], 0.9)).abs() < 1e-12);
        assert!(aggregate_table(&r).contains("| auto | surface | synthetic | 3 | 33.3 % |"));
    }
}
