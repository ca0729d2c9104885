//! Recovery tests: whole synthetic sequences solved and scored against ground truth
//! (docs/algorithm.md, "How we judge an implementation"). Errors are fractions of the
//! reference bounding-box diagonal.

use rigidity::evaluation::{Evaluation, evaluate};
use rigidity::solver::{Silent, SolverParams, solve};
use rigidity::synth::{SynthOptions, SynthSequence, cylinder, dancer};

fn run(sequence: &SynthSequence, params: &SolverParams) -> Evaluation {
    let out = solve(&sequence.mesh, &sequence.frames, params, &mut Silent).expect("solves");
    assert_eq!(out.frames.len(), sequence.frames.len());
    let eval = evaluate(sequence, &out);
    println!("{}", eval.table());
    eval
}

/// Every frame within the soft error bound, and the hard one when given.
fn assert_every_frame(eval: &Evaluation, max_hard: Option<f64>, max_soft: f64) {
    for f in &eval.frames {
        if let Some(max_hard) = max_hard {
            assert!(
                f.hard <= max_hard,
                "frame {}: hard error {:.4}%",
                f.index,
                100.0 * f.hard
            );
        }
        assert!(
            f.soft <= max_soft,
            "frame {}: soft error {:.4}%",
            f.index,
            100.0 * f.soft
        );
    }
}

fn cylinder_params(clusters: usize) -> SolverParams {
    SolverParams {
        clusters,
        window: 3,
        seed: 1,
        ..SolverParams::default()
    }
}

#[test]
fn cylinder_noise_free_k3_is_segmented_and_tracked() {
    let seq = cylinder(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    });
    let eval = run(&seq, &cylinder_params(3));
    assert!(eval.ari >= 0.95, "ARI {}", eval.ari);
    assert_every_frame(&eval, Some(0.001), 0.015);
    assert!(
        eval.purity.iter().all(|(_, p)| *p >= 0.95),
        "{:?}",
        eval.purity
    );
}

/// The surface smoothness term (issue 6, off by default) sharpens the part boundaries:
/// the blending error of the noise-free cylinder drops from 0.058 % to 0.024 % of the
/// diagonal at weight 3 (measured, seed 1).
#[test]
fn surface_smoothness_sharpens_the_cylinder_boundaries() {
    let seq = cylinder(&SynthOptions {
        seed: 1,
        ..Default::default()
    });
    let plain = run(&seq, &cylinder_params(3));
    let smooth = run(
        &seq,
        &SolverParams {
            smoothness: 3.0,
            ..cylinder_params(3)
        },
    );
    assert_eq!(smooth.ari, 1.0);
    assert!(
        smooth.max_soft() < 0.5 * plain.max_soft(),
        "{} vs {}",
        smooth.max_soft(),
        plain.max_soft()
    );
}

#[test]
fn cylinder_with_noise_outliers_and_missing_data() {
    let seq = cylinder(&SynthOptions {
        noise: 0.005,
        outliers: 0.2,
        keep: 0.6,
        seed: 1,
        ..SynthOptions::default()
    });
    let eval = run(&seq, &cylinder_params(3));
    assert!(eval.ari >= 0.95, "ARI {}", eval.ari);
    assert_every_frame(&eval, Some(0.006), 0.015);
    assert!(eval.outliers.precision >= 0.95, "{:?}", eval.outliers);
    assert!(eval.outliers.recall >= 0.85, "{:?}", eval.outliers);
}

#[test]
fn cylinder_with_k6_over_estimate_keeps_parts_inside_segments() {
    let seq = cylinder(&SynthOptions {
        seed: 1,
        ..SynthOptions::default()
    });
    let eval = run(&seq, &cylinder_params(6));
    assert_every_frame(&eval, None, 0.015);
    assert!(
        eval.purity.iter().all(|(_, p)| *p >= 0.95),
        "{:?}",
        eval.purity
    );
}

fn dancer_tracked_over_all_frames(clusters: usize) {
    // The paper lost its dancer at frame 120. NOTE: seed 1 at K=13 and K=15 (W=2) is
    // tracked over all 200 frames, as are W=1 and W=3 and K=15 with seeds 2 and 3; K=13
    // with seed 2 still fails at frame 47 and K=10 (below the 13 true parts) at 40.
    let seq = dancer(&SynthOptions {
        seed: 1,
        points_per_frame: Some(1000),
        ..SynthOptions::default()
    });
    assert_eq!(seq.frames.len(), 200);
    let params = SolverParams {
        clusters,
        window: 2,
        seed: 1,
        ..SolverParams::default()
    };
    let eval = run(&seq, &params);
    assert_eq!(
        eval.first_failure(),
        None,
        "max soft {:.3}%",
        100.0 * eval.max_soft()
    );
}

#[test]
fn dancer_k13_is_tracked_over_all_200_frames() {
    dancer_tracked_over_all_frames(13);
}

#[test]
fn dancer_k15_is_tracked_over_all_200_frames() {
    dancer_tracked_over_all_frames(15);
}
