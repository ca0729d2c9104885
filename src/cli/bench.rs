//! `rigidity bench accuracy`: runs the accuracy suite ([`rigidity::suite`]) with a
//! progress bar, prints its tables, and writes them as JSON (to diff two commits) and as
//! Markdown (`docs/accuracy.md`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rigidity::io::Limits;
use rigidity::io::pose::SkinnedModel;
use rigidity::suite::{self, Report, Source};

/// Options of `rigidity bench`.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// The benchmark: `accuracy` (the solver against ground truth, over the suite's
    /// matrix of cases, captures, cluster choices and seeds).
    pub which: String,
    /// The subset CI runs (a few small cases, one seed): minutes instead of an hour.
    #[arg(long)]
    pub quick: bool,
    /// Solves run side by side (default: the cores), each on its share of the cores.
    /// Each solve's seconds are measured while the others run.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Only these cases: names, comma-separated, each exact or a prefix ending in `*`
    /// (e.g. `fox-*,dancer`).
    #[arg(long)]
    pub only: Option<String>,
    /// Only these captures, comma-separated (`surface`, `cameras`, `vertices`).
    #[arg(long)]
    pub captures: Option<String>,
    /// Only this cluster choice: `auto` or `true`.
    #[arg(long)]
    pub clusters: Option<String>,
    /// Only these seeds, comma-separated.
    #[arg(long)]
    pub seeds: Option<String>,
    /// Solver parameters over every solve's, as a JSON object (e.g.
    /// `'{"surface_spacing": 0}'`): a change of parameter measured without a change of
    /// code.
    #[arg(long)]
    pub params: Option<String>,
    /// Where the real models are (Fox.glb, RobotExpressive.glb, CesiumMan.glb,
    /// RiggedFigure.glb).
    #[arg(long, default_value_os_t = default_models())]
    pub models: PathBuf,
    /// Write the whole report (every solve, the summaries, the aggregates) as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the tables as Markdown here (e.g. docs/accuracy.md), with the command and
    /// the commit.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Also print every solve frame by frame (soft, hard and surface error, the true part
    /// furthest off) and what each learned part is made of: where a solve goes wrong.
    #[arg(long)]
    pub detail: bool,
}

/// `tests/data/models` of the source tree this binary was built from, when it is there;
/// else of the current directory.
fn default_models() -> PathBuf {
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models");
    if built.is_dir() {
        built
    } else {
        PathBuf::from("tests/data/models")
    }
}

/// Runs `rigidity bench`.
pub fn run(a: &BenchArgs) -> anyhow::Result<()> {
    if a.which != "accuracy" {
        bail!("unknown benchmark `{}` (expected accuracy)", a.which);
    }
    let mut matrix = suite::matrix(a.quick);
    if let Some(only) = &a.only {
        let wanted = |name: &str| {
            only.split(',').any(|w| match w.strip_suffix('*') {
                Some(prefix) => name.starts_with(prefix),
                None => name == w,
            })
        };
        let keep: Vec<bool> = matrix.cases.iter().map(|c| wanted(&c.name)).collect();
        matrix.solves.retain(|s| keep[s.case]);
        if matrix.solves.is_empty() {
            bail!("no case is named by `{only}`");
        }
    }
    if let Some(captures) = &a.captures {
        let wanted = captures
            .split(',')
            .map(str::parse)
            .collect::<Result<Vec<rigidity::synth::Capture>, _>>()
            .map_err(anyhow::Error::msg)
            .context("--captures")?;
        matrix.solves.retain(|s| wanted.contains(&s.capture));
    }
    if let Some(clusters) = &a.clusters {
        if clusters != "auto" && clusters != "true" {
            bail!("--clusters: expected `auto` or `true`, got `{clusters}`");
        }
        matrix.solves.retain(|s| s.clusters.name() == clusters);
    }
    if let Some(seeds) = &a.seeds {
        let wanted = seeds
            .split(',')
            .map(str::parse)
            .collect::<Result<Vec<u64>, _>>()
            .context("--seeds")?;
        matrix.solves.retain(|s| wanted.contains(&s.seed));
    }
    if matrix.solves.is_empty() {
        bail!("no solve is left by the filters");
    }
    if let Some(params) = &a.params {
        matrix.params = match serde_json::from_str(params).context("--params")? {
            serde_json::Value::Object(map) => map,
            _ => bail!("--params: expected a JSON object"),
        };
    }
    let models = load_models(&a.models, &matrix)?;
    let jobs = a.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / jobs.max(1)).max(1);

    let bar = ProgressBar::new(matrix.solves.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} solves  {elapsed_precise} (eta {eta_precise})  {msg}",
        )
        .expect("a valid template"),
    );
    let start = Instant::now();
    // Where stderr is not a terminal (CI logs, a redirect) the bar is hidden: a line per
    // solve says the same.
    let plain = bar.is_hidden();
    let total = matrix.solves.len();
    let scores = suite::run(&matrix, &models, jobs, threads, &|s| {
        let case = &matrix.cases[s.solve.case].name;
        let outcome = match &s.error {
            Some(e) => format!("error: {e}"),
            None => format!(
                "worst frame {:.2} %, {:.0} s",
                100.0 * s.soft_worst,
                s.seconds
            ),
        };
        let line = format!(
            "{case} {} {} seed {}: {outcome}",
            s.solve.capture,
            s.solve.clusters.name(),
            s.solve.seed
        );
        bar.inc(1);
        if plain {
            eprintln!(
                "[{}/{total} {:.0} s] {line}",
                bar.position(),
                start.elapsed().as_secs_f64()
            );
        } else {
            bar.set_message(line);
        }
    });
    bar.finish();
    let wall = start.elapsed().as_secs_f64();
    let report = suite::summarise(matrix, scores);

    println!("{}", suite::aggregate_table(&report));
    println!("{}", suite::case_table(&report));
    println!("{}", suite::worst_table(&report, 10));
    if a.detail {
        println!("{}", suite::detail_table(&report));
    }
    let errors: Vec<&String> = report
        .scores
        .iter()
        .filter_map(|s| s.error.as_ref())
        .collect();
    println!(
        "{} solves in {wall:.0} s with {jobs} jobs; {} without a result",
        report.scores.len(),
        errors.len()
    );
    for e in &errors {
        println!("  {e}");
    }
    if let Some(path) = &a.json {
        let json = serde_json::to_vec_pretty(&report)?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &a.markdown {
        let text = markdown(&report, a, jobs, wall);
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    // A solve that gives no result is a defect, not a score: CI must see it.
    if !errors.is_empty() {
        bail!("{} solves gave no result", errors.len());
    }
    Ok(())
}

/// Parses every model file the matrix uses.
fn load_models(
    dir: &Path,
    matrix: &suite::Matrix,
) -> anyhow::Result<HashMap<String, SkinnedModel>> {
    let mut models = HashMap::new();
    for s in &matrix.solves {
        if let Source::Model { file, .. } = &matrix.cases[s.case].source
            && !models.contains_key(file)
        {
            let path = dir.join(file);
            let bytes = super::read(&path)?;
            let model = SkinnedModel::from_bytes(&bytes, &Limits::default())
                .with_context(|| format!("reading {}", path.display()))?;
            models.insert(file.clone(), model);
        }
    }
    Ok(models)
}

/// The commit the working tree is at, `+` if its code or models have changes; `unknown`
/// outside git.
fn commit() -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    match git(&["rev-parse", "--short=10", "HEAD"]) {
        Some(hash) => {
            // What the figures depend on: the code, the locked crates, the models.
            let dirty = git(&[
                "status",
                "--porcelain",
                "--",
                "src",
                "Cargo.toml",
                "Cargo.lock",
                "tests/data/models",
            ])
            .is_some_and(|s| !s.is_empty());
            if dirty { format!("{hash}+") } else { hash }
        }
        None => "unknown".to_owned(),
    }
}

/// The report as the Markdown document `docs/accuracy.md` holds.
fn markdown(report: &Report, a: &BenchArgs, jobs: usize, wall: f64) -> String {
    let mut command = String::from("rigidity bench accuracy");
    if a.quick {
        command += " --quick";
    }
    for (flag, value) in [
        ("only", &a.only),
        ("captures", &a.captures),
        ("clusters", &a.clusters),
        ("seeds", &a.seeds),
    ] {
        if let Some(value) = value {
            command += &format!(" --{flag} {value}");
        }
    }
    if let Some(params) = &a.params {
        command += &format!(" --params '{params}'");
    }
    command += &format!(" --jobs {jobs}");
    let mut s = format!(
        "# Accuracy suite\n\n\
         Generated by `{command}` at commit `{}`: {} solves in {:.0} min with {jobs} jobs. \
         How to read it: [the suite](#how-to-read-it) below; how the cases are built: \
         `src/suite.rs`.\n\n\
         ## Aggregates\n\n{}\n\
         ## Every case (median / worst over seeds)\n\n{}\n\
         ## The ten worst solves\n\n{}",
        commit(),
        report.scores.len(),
        wall / 60.0,
        suite::aggregate_table(report),
        suite::case_table(report),
        suite::worst_table(report, 10),
    );
    s += &format!(
        "\n## How to read it\n\n\
         Every solve generates its case's sequence, observes it with one capture, solves it \
         with the job parameters a user sends (`{{\"clusters\": \"auto\", \"seed\": s}}`, or \
         the true count), and scores it against the truth. Seed `s` seeds both the \
         observations and the solver. Errors are RMS distances as a percentage of the \
         reference bounding-box diagonal: *soft* is the β-blended mesh against the true \
         vertices (what the skinned mesh shows), *hard* each vertex moved by its most likely \
         part, *surface* the distance to the true surface (blind to a part spinning about \
         its axis); *frame 0* is the first frame's soft error, where every true motion is \
         the identity. A *failure* is a solve with a frame over {:.0} %. *ARI* is the \
         adjusted Rand index of the segmentation against the true parts. Outlier precision \
         and recall are pooled over a solve's frames (`vertices` has no outliers: —). The worst \
         part is the true part whose vertices are furthest off in the worst frame.\n\n\
         Captures: `surface` — {} points per frame area-uniform on the surface, {:.1} % \
         noise, {:.0} % outliers in the capture volume; `cameras` — what 3 fixed depth \
         sensors see (ray-cast visibility, noise along each ray), same points, noise and \
         outliers; `vertices` — {} exact vertices per frame (all of them when fewer), the \
         paper's setting, as the control.\n",
        100.0 * rigidity::evaluation::FAILURE_THRESHOLD,
        suite::POINTS,
        100.0 * suite::NOISE,
        100.0 * suite::OUTLIERS,
        suite::POINTS,
    );
    s
}
