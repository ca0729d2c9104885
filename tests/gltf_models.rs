//! The real skinned, animated models in `tests/data/models/` (see its README for
//! their sources and licenses): they load with the expected counts, and posing them with
//! their own skin and animation keeps rigid vertices rigid.

use std::path::PathBuf;

use rigidity::io::Limits;
use rigidity::io::mesh::read_mesh;
use rigidity::io::pose::SkinnedModel;

fn model_bytes(name: &str) -> Vec<u8> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/models")
        .join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// (file, vertices, triangles) as listed in the data README.
const COUNTS: &[(&str, usize, usize)] = &[
    ("SimpleSkin.gltf", 10, 8),
    ("RiggedSimple.glb", 96, 188),
    ("RiggedFigure.glb", 370, 256),
    ("CesiumMan.glb", 3273, 4672),
    ("Fox.glb", 1728, 576),
    ("RobotExpressive.glb", 7214, 3237),
];

#[test]
fn every_model_loads_with_the_listed_counts() {
    for &(name, vertices, triangles) in COUNTS {
        let bytes = model_bytes(name);
        let mesh = read_mesh(&bytes, &Limits::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(mesh.vertices.len(), vertices, "{name} vertices");
        assert_eq!(mesh.triangles.len(), triangles, "{name} triangles");
        let model = SkinnedModel::from_bytes(&bytes, &Limits::default()).unwrap();
        assert_eq!(
            model.bind_pose(),
            mesh,
            "{name}: the model's bind pose is read_mesh's mesh"
        );
    }
}

/// Vertices bound to one joint (weight ≥ 0.999) keep their distances to each other over
/// every frame of every clip, sampled at 30 fps: the posing is rigid where the skin is.
#[test]
fn posing_keeps_single_joint_vertices_rigid() {
    for &(name, _, _) in COUNTS {
        let model = SkinnedModel::from_bytes(&model_bytes(name), &Limits::default()).unwrap();
        let diagonal = model.bind_pose().bbox().diagonal();
        let dominant = model.dominant_nodes();
        // A few rigid vertices per joint node.
        let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
        for (v, d) in dominant.iter().enumerate() {
            if let Some((node, w)) = d {
                if *w >= 0.999 && groups.get(node).is_none_or(|g| g.len() < 4) {
                    groups.entry(*node).or_default().push(v);
                }
            }
        }
        assert!(!groups.is_empty(), "{name} has rigid vertices");
        for (c, clip) in model.clips().iter().enumerate() {
            let reference = model.pose(c, clip.start);
            let frames = ((clip.end - clip.start) * 30.0).floor() as usize;
            let mut worst: f64 = 0.0;
            for f in 0..=frames {
                let posed = model.pose(c, clip.start + f as f64 / 30.0);
                for group in groups.values() {
                    for (i, &a) in group.iter().enumerate() {
                        for &b in &group[i + 1..] {
                            let d0 = (reference[a] - reference[b]).norm();
                            let d = (posed[a] - posed[b]).norm();
                            worst = worst.max((d - d0).abs() / diagonal);
                        }
                    }
                }
            }
            assert!(
                worst < 1e-4,
                "{name} clip {c}: rigid distances change by {worst:.2e} of the diagonal"
            );
        }
    }
}

/// Figures the data README measured with three.js (an independent LBS implementation),
/// per model and clip: the first sampled pose's largest distance from the bind pose, and
/// the largest vertex displacement over the clip at 30 fps, both in % of the diagonal.
const THREE_JS: &[(&str, &str, f64, f64)] = &[
    ("SimpleSkin.gltf", "#0", 0.0, 71.0),
    ("RiggedSimple.glb", "#0", 0.0, 28.0),
    ("RiggedFigure.glb", "#0", 22.0, 22.0),
    ("CesiumMan.glb", "#0", 33.0, 47.0),
    ("Fox.glb", "Run", 22.6, 51.0),
    ("Fox.glb", "Survey", 18.8, 31.0),
];

#[test]
fn posing_reproduces_the_data_readme_figures() {
    for &(name, clip_name, start_vs_bind, max_disp) in THREE_JS {
        let model = SkinnedModel::from_bytes(&model_bytes(name), &Limits::default()).unwrap();
        let bind = model.bind_pose();
        let diagonal = bind.bbox().diagonal();
        let c = model.clip_index(clip_name).expect("clip exists");
        let clip = &model.clips()[c];
        let first = model.pose(c, clip.start);
        let percent = |a: &[rigidity::geometry::Vec3], b: &[rigidity::geometry::Vec3]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (p - q).norm())
                .fold(0.0, f64::max)
                / diagonal
                * 100.0
        };
        let from_bind = percent(&first, &bind.vertices);
        let frames = ((clip.end - clip.start) * 30.0).floor() as usize;
        let disp = (0..=frames)
            .map(|f| percent(&model.pose(c, clip.start + f as f64 / 30.0), &first))
            .fold(0.0, f64::max);
        assert!(
            (from_bind - start_vs_bind).abs() < 0.6,
            "{name} {clip_name}: first pose {from_bind:.1} % from bind, README {start_vs_bind} %"
        );
        assert!(
            (disp - max_disp).abs() < 0.6,
            "{name} {clip_name}: max displacement {disp:.1} %, README {max_disp} %"
        );
    }
}

/// `synth gltf` on CesiumMan's walk (59 frames at 30 fps, 19 joints, blended weights,
/// 1000 observed vertices per frame) feeds the solver, and the tracked mesh stays close to
/// the skinned truth on every frame. Measured (seed 1, K = 19, W = 2): soft error mean
/// 1.9 %, max 2.5 % of the diagonal; all vertices observed: mean 1.1 %, max 1.5 %.
#[test]
fn cesium_man_walk_is_tracked_against_its_posed_truth() {
    use rigidity::evaluation::evaluate;
    use rigidity::solver::{Clusters, Silent, SolverParams, solve};
    use rigidity::synth::{SynthOptions, from_gltf};

    let model =
        SkinnedModel::from_bytes(&model_bytes("CesiumMan.glb"), &Limits::default()).unwrap();
    let opts = SynthOptions {
        seed: 1,
        points_per_frame: Some(1000),
        ..Default::default()
    };
    let sequence = from_gltf(&model, 0, 30.0, &opts);
    assert_eq!(sequence.frames.len(), 59);
    assert_eq!(sequence.truth.part_count, 19);
    // Points at the vertices: the paper's observation model.
    let params = SolverParams {
        clusters: Clusters::Count(19),
        window: 2,
        seed: 1,
        surface_spacing: 0.0,
        ..Default::default()
    };
    let output = solve(&sequence.mesh, &sequence.frames, &params, &mut Silent).unwrap();
    let evaluation = evaluate(&sequence, &output);
    let soft: Vec<f64> = evaluation.frames.iter().map(|f| f.soft).collect();
    let mean = soft.iter().sum::<f64>() / soft.len() as f64;
    let max = soft.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "CesiumMan walk: soft mean {:.2} %, max {:.2} %, ARI {:.3}",
        mean * 100.0,
        max * 100.0,
        evaluation.ari
    );
    assert!(mean < 0.025, "soft error mean {:.2} %", mean * 100.0);
    assert!(max < 0.035, "soft error max {:.2} %", max * 100.0);
}

/// Fox *Run* at 30 fps, every vertex observed, data seed 1: 35 frames, 22 joints.
fn fox_run() -> rigidity::synth::SynthSequence {
    use rigidity::synth::{SynthOptions, from_gltf};
    let model = SkinnedModel::from_bytes(&model_bytes("Fox.glb"), &Limits::default()).unwrap();
    let clip = model.clip_index("Run").expect("the Fox has a Run clip");
    let opts = SynthOptions {
        seed: 1,
        ..Default::default()
    };
    from_gltf(&model, clip, 30.0, &opts)
}

/// `"clusters": "auto"` at W=2, `seed` and `restarts`, as the HTTP API expands it, with
/// the paper's observation model (the Fox *Run* here is observed at its vertices).
fn auto(seed: u64, restarts: usize) -> rigidity::solver::SolverParams {
    let auto = serde_json::json!({"clusters": "auto", "window": 2, "seed": seed,
                                  "restarts": restarts, "surface_spacing": 0});
    serde_json::from_value(auto).unwrap()
}

/// Solves `sequence` with `params`: the soft error's mean and max over the frames, and
/// the output.
fn soft_errors(
    sequence: &rigidity::synth::SynthSequence,
    params: &rigidity::solver::SolverParams,
) -> (f64, f64, rigidity::solver::SolverOutput) {
    use rigidity::evaluation::evaluate;
    use rigidity::solver::{Silent, solve};
    let output = solve(&sequence.mesh, &sequence.frames, params, &mut Silent).unwrap();
    let soft: Vec<f64> = evaluate(sequence, &output)
        .frames
        .iter()
        .map(|f| f.soft)
        .collect();
    let mean = soft.iter().sum::<f64>() / soft.len() as f64;
    (mean, soft.iter().copied().fold(0.0, f64::max), output)
}

/// Fox *Run* (35 frames at 30 fps, 22 joints, every vertex observed, data seed 1) with
/// `"clusters": "auto"` (solver seed 3) is tracked within the bounds. Measured:
/// soft error mean 0.99 %, max 2.57 % (without the coverage in the history passes, which
/// `auto` has since it was added, 2.09 / 3.04 %).
#[test]
fn fox_run_is_tracked_with_auto() {
    let sequence = fox_run();
    assert_eq!(sequence.frames.len(), 35);
    let (mean, max, _) = soft_errors(&sequence, &auto(3, 1));
    eprintln!(
        "Fox Run, auto: soft mean {:.2} %, max {:.2} %",
        mean * 100.0,
        max * 100.0,
    );
    assert!(mean <= 0.02, "soft error mean {:.2} %", mean * 100.0);
    assert!(max <= 0.04, "soft error max {:.2} %", max * 100.0);
}

/// Fox *Run* as above, solver seed 2, with `restarts` 4: the solve kept is the one whose
/// score is least, and it is within the bounds. Measured: soft error mean 0.67 %,
/// max 1.38 %, against one solve's 1.75 % and 2.67 % (`auto(2, 1)`; restart 0 is that
/// solve, so the test does not run it again). Through `synth gltf` files and `run` one
/// solve at this seed loses the front legs, worst frame 8.0 % (mean 3.9 %), and 4
/// restarts give 1.32 % (mean 0.68 %).
#[test]
fn fox_run_with_restarts_keeps_a_solve_within_bounds() {
    let (mean, max, output) = soft_errors(&fox_run(), &auto(2, 4));
    eprintln!(
        "Fox Run, auto, seed 2, restarts 4: soft mean {:.2} %, max {:.2} % (kept seed {})",
        mean * 100.0,
        max * 100.0,
        output.seed,
    );
    assert_eq!(output.restarts.len(), 4);
    let least = output
        .restarts
        .iter()
        .min_by(|a, b| a.score.total_cmp(&b.score))
        .unwrap();
    assert_eq!(output.seed, least.seed);
    assert!(mean <= 0.02, "soft error mean {:.2} %", mean * 100.0);
    assert!(max <= 0.04, "soft error max {:.2} %", max * 100.0);
}

/// RiggedFigure (370 vertices: surface samples lie a median 3.6 % of the diagonal from the
/// nearest vertex) under the suite's `surface` capture (1000 points a frame, 0.3 % noise,
/// 10 % outliers), solved as a user would send it (`"clusters": "auto"`, seed 1): with the
/// mixture over the refined surface it is tracked from frame 0 on; with the paper's model
/// (`surface_spacing: 0`) it is already off in frame 0, where the truth is the identity.
#[test]
fn rigged_figure_surface_samples_are_tracked_from_frame_0() {
    use rigidity::suite::{ClusterChoice, Solve, matrix, run_solve};
    use rigidity::synth::Capture;

    let file = "RiggedFigure.glb";
    let model = SkinnedModel::from_bytes(&model_bytes(file), &Limits::default()).unwrap();
    let models = std::collections::HashMap::from([(file.to_owned(), model)]);
    let mut m = matrix(false);
    let case = m
        .cases
        .iter()
        .position(|c| c.name == "riggedfigure")
        .unwrap();
    let solve = Solve {
        case,
        capture: Capture::Surface,
        clusters: ClusterChoice::Auto,
        seed: 1,
    };
    let surface = run_solve(&m, &solve, &models);
    m.params.insert("surface_spacing".into(), 0.into());
    let vertices = run_solve(&m, &solve, &models);
    eprintln!(
        "RiggedFigure, surface capture: frame 0 {:.2} %, worst {:.2} % (paper's model: {:.2} %, {:.2} %)",
        100.0 * surface.frame0,
        100.0 * surface.soft_worst,
        100.0 * vertices.frame0,
        100.0 * vertices.soft_worst
    );
    assert!(surface.error.is_none() && vertices.error.is_none());
    // The frame-by-frame detail is the same solve's: its frames, its worst, its parts.
    assert_eq!(surface.per_frame.len(), surface.frames);
    assert_eq!(surface.per_frame[0].soft, surface.frame0);
    let worst = surface.per_frame.iter().map(|f| f.soft).fold(0.0, f64::max);
    assert_eq!(worst, surface.soft_worst);
    let at_worst = surface
        .per_frame
        .iter()
        .find(|f| f.index == surface.worst_frame);
    assert_eq!(at_worst.map(|f| &f.worst_part), Some(&surface.worst_part));
    assert_eq!(surface.composition.len(), surface.parts);
    let counted: usize = surface
        .composition
        .iter()
        .flat_map(|p| p.vertices.iter().map(|(_, n)| n))
        .sum();
    let seq = rigidity::suite::sequence(&m.cases[case], Capture::Surface, 1, &models).unwrap();
    assert_eq!(counted, seq.mesh.vertices.len());
    assert!(
        surface.frame0 < 0.01,
        "frame 0 {:.2} %",
        100.0 * surface.frame0
    );
    assert!(
        surface.soft_worst < 0.05,
        "worst {:.2} %",
        100.0 * surface.soft_worst
    );
    assert!(
        vertices.frame0 > 3.0 * surface.frame0,
        "the paper's model: frame 0 {:.2} %",
        100.0 * vertices.frame0
    );
}
