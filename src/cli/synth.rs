//! `rigidity synth cylinder|dancer|arm|creature|gltf --out DIR`: a capture session with known answers,
//! as `mesh.glb` (the reference), `sequence.json` (the observations) and `truth.json`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use rigidity::io::Limits;
use rigidity::io::frames::{Sequence, write_sequence_json};
use rigidity::io::pose::SkinnedModel;
use rigidity::io::skinned::write_mesh_glb;
use rigidity::synth::{
    Capture, CreatureOptions, SynthOptions, SynthSequence, TruthDocument, arm, creature, cylinder,
    dancer, from_gltf,
};

/// Options of `rigidity synth`.
#[derive(clap::Args, Debug)]
pub struct SynthArgs {
    /// `cylinder` (the paper's §6.1), `dancer` (13 parts, 200 frames), `arm` (5 boxes as one
    /// surface, 185 frames), `creature` (a procedural creature of 3–16 parts, a different
    /// one per seed) or `gltf` (any skinned, animated glTF: give --model and --animation).
    pub dataset: String,
    /// `creature`: which creature (default: --seed).
    #[arg(long)]
    pub creature: Option<u64>,
    /// `creature`: vertices of the mesh, about.
    #[arg(long, default_value_t = 2000)]
    pub vertices: usize,
    /// `creature`: frames.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Directory to write mesh.glb, sequence.json and truth.json into (created).
    #[arg(long)]
    pub out: PathBuf,
    /// `gltf`: the model file (.glb, or .gltf with embedded buffers).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// `gltf`: the clip, by name, or `#i` for the i-th (clips may be unnamed).
    #[arg(long)]
    pub animation: Option<String>,
    /// `gltf`: frames per second at which the clip is sampled.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// How the poses are observed.
    #[command(flatten)]
    pub observation: ObservationArgs,
}

/// How a synthetic sequence's true poses are observed (shared by `synth` and `evaluate`).
#[derive(clap::Args, Debug)]
pub struct ObservationArgs {
    /// Point noise, standard deviation as a fraction of the diagonal.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Fraction of each frame's points that are outliers, in [0, 1).
    #[arg(long, default_value_t = 0.0)]
    pub outliers: f64,
    /// Where the points come from: `surface` (area-uniform on the triangles), `cameras`
    /// (what --cameras depth sensors around the subject see, noise along their rays) or
    /// `vertices` (at the vertices, the paper's synthetic experiments).
    #[arg(long, default_value_t = Capture::Surface)]
    pub capture: Capture,
    /// `--capture cameras`: the number of sensors, evenly spaced around the subject.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    pub cameras: u32,
    /// Inlier points per frame as a fraction of the vertex count, in (0, 1] (vertices:
    /// a random subset of them).
    #[arg(long, default_value_t = 1.0)]
    pub keep: f64,
    /// Exact number of inlier points per frame (overrides --keep).
    #[arg(long)]
    pub points: Option<usize>,
    /// Seed of all randomness.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl ObservationArgs {
    /// The options, checked.
    pub fn options(&self) -> anyhow::Result<SynthOptions> {
        if !((0.0..1.0).contains(&self.outliers)
            && self.keep > 0.0
            && self.keep <= 1.0
            && self.noise >= 0.0)
        {
            bail!("--outliers must be in [0, 1), --keep in (0, 1] and --noise ≥ 0");
        }
        Ok(SynthOptions {
            noise: self.noise,
            outliers: self.outliers,
            keep: self.keep,
            points_per_frame: self.points,
            capture: self.capture,
            cameras: self.cameras as usize,
            seed: self.seed,
            ..SynthOptions::default()
        })
    }
}

/// Runs `rigidity synth`.
pub fn run(a: &SynthArgs) -> anyhow::Result<()> {
    let opts = a.observation.options()?;
    let sequence = match a.dataset.as_str() {
        "cylinder" => cylinder(&opts),
        "dancer" => dancer(&opts),
        "arm" => arm(&opts),
        "creature" => {
            if !(100..=200_000).contains(&a.vertices) || a.frames == 0 {
                bail!("--vertices must be in 100..=200000 and --frames positive");
            }
            let shape = CreatureOptions {
                seed: a.creature.unwrap_or(opts.seed),
                vertices: a.vertices,
                frames: a.frames,
            };
            creature(&shape, &opts)
        }
        "gltf" => from_model(a, &opts)?,
        other => {
            bail!("unknown dataset `{other}` (expected cylinder, dancer, arm, creature or gltf)")
        }
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    super::write(&a.out, "mesh.glb", &write_mesh_glb(&sequence.mesh))?;
    let observed = Sequence {
        name: Some(sequence.name.clone()),
        frames: sequence.frames.clone(),
    };
    super::write(&a.out, "sequence.json", &write_sequence_json(&observed))?;
    let truth = TruthDocument {
        name: sequence.name,
        reference: sequence.mesh,
        truth: sequence.truth,
    };
    super::write(&a.out, "truth.json", &serde_json::to_vec(&truth)?)?;
    println!(
        "{}: {} vertices, {} triangles, {} parts, {} frames, {} points → {}",
        truth.name,
        truth.reference.vertices.len(),
        truth.reference.triangles.len(),
        truth.truth.part_count,
        observed.frames.len(),
        observed
            .frames
            .iter()
            .map(|f| f.points.len())
            .sum::<usize>(),
        a.out.display()
    );
    Ok(())
}

fn from_model(a: &SynthArgs, opts: &SynthOptions) -> anyhow::Result<SynthSequence> {
    let (Some(path), Some(animation)) = (&a.model, &a.animation) else {
        bail!("synth gltf needs --model FILE and --animation NAME");
    };
    if !(a.fps > 0.0 && a.fps.is_finite()) {
        bail!("--fps must be positive");
    }
    let model = SkinnedModel::from_bytes(&super::read(path)?, &Limits::default())
        .with_context(|| format!("reading {}", path.display()))?;
    let Some(clip) = model.clip_index(animation) else {
        let names: Vec<String> = model
            .clips()
            .iter()
            .enumerate()
            .map(|(i, c)| c.name.clone().unwrap_or_else(|| format!("#{i}")))
            .collect();
        bail!(
            "{} has no animation {animation:?}; it has: {}",
            path.display(),
            if names.is_empty() {
                "none".to_owned()
            } else {
                names.join(", ")
            }
        );
    };
    Ok(from_gltf(&model, clip, a.fps, opts))
}
