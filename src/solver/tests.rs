//! Unit tests of the EM on a small two-part problem with a known answer.

use nalgebra::UnitQuaternion;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::estep::{Spatial, e_step_frame};
use super::sequence::initial_model;
use super::state::{Problem, Stages, WindowFrame};
use super::*;
use crate::geometry::{Frame, Mesh, RigidTransform, Vec3};

/// A 2 × 0.4 × 0.4 bar sampled on a grid; the half with x > 0 hinges about the
/// y-axis through the origin by `angle_per_frame` per frame.
fn hinged_bar(frames: usize, angle_per_frame: Real, seed: u64) -> (Mesh, Vec<Frame>, Vec<usize>) {
    let mut vertices = Vec::new();
    for i in 0..20 {
        for j in 0..4 {
            for l in 0..4 {
                let x = -1.0 + 2.0 * i as Real / 19.0;
                let y = -0.2 + 0.4 * j as Real / 3.0;
                let z = -0.2 + 0.4 * l as Real / 3.0;
                vertices.push(Vec3::new(x, y, z));
            }
        }
    }
    let labels: Vec<usize> = vertices.iter().map(|v| usize::from(v.x > 0.0)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let frames = (0..frames)
        .map(|t| {
            let r = RigidTransform {
                rotation: UnitQuaternion::from_euler_angles(0.0, angle_per_frame * t as Real, 0.0),
                translation: Vec3::zeros(),
            };
            let mut points: Vec<Vec3> = vertices
                .iter()
                .zip(&labels)
                .map(|(v, l)| if *l == 1 { r.apply(v) } else { *v })
                .collect();
            points.shuffle(&mut rng);
            points.truncate(200);
            Frame {
                time: t as Real / 30.0,
                points,
            }
        })
        .collect();
    let mesh = Mesh {
        vertices,
        triangles: vec![],
    };
    (mesh, frames, labels)
}

fn small_params() -> SolverParams {
    SolverParams {
        clusters: Clusters::Count(2),
        window: 2,
        max_iterations: 30,
        ..SolverParams::default()
    }
}

#[test]
fn beta_rows_sum_to_one() {
    let (mesh, frames, _) = hinged_bar(4, 0.1, 1);
    let out = solve(&mesh, &frames, &small_params(), &mut Silent).unwrap();
    for v in 0..out.vertex_count {
        let s: Real = out.beta_row(v).iter().sum();
        assert!((s - 1.0).abs() < 1e-12, "row {v} sums to {s}");
    }
    for f in &out.frames {
        for t in &f.transforms {
            assert!((t.rotation.norm() - 1.0).abs() < 1e-12);
        }
    }
}

#[test]
fn hinged_bar_is_segmented_and_tracked() {
    let (mesh, frames, labels) = hinged_bar(8, 0.08, 2);
    let out = solve(&mesh, &frames, &small_params(), &mut Silent).unwrap();
    let ari = crate::metrics::adjusted_rand_index(&out.labels(), &labels);
    assert!(ari > 0.95, "ARI {ari}");
    let last = out.frames.last().unwrap();
    let truth = RigidTransform {
        rotation: UnitQuaternion::from_euler_angles(0.0, 0.08 * 7.0, 0.0),
        translation: Vec3::zeros(),
    };
    for (v, l) in labels.iter().enumerate() {
        let expected = if *l == 1 {
            truth.apply(&mesh.vertices[v])
        } else {
            mesh.vertices[v]
        };
        let moved = last.transforms[out.labels()[v]].apply(&mesh.vertices[v]);
        assert!(
            (moved - expected).norm() < 1e-3,
            "vertex {v} off by {}",
            (moved - expected).norm()
        );
    }
}

/// One E-step of both kinds on the same state.
fn both_e_steps(
    mesh: &Mesh,
    frames: &[Frame],
) -> (
    (Spatial, super::estep::Gamma),
    (Spatial, super::estep::Gamma),
) {
    let run = |search| {
        let params = SolverParams {
            search,
            neighbors: 10,
            fetch: 40,
            ..small_params()
        };
        let prob = Problem::new(
            &mesh.vertices,
            &mesh.triangles,
            frames,
            &params,
            Stages::of(&params, mesh.vertices.len()),
        );
        let mut model = initial_model(&prob, &mut ChaCha8Rng::seed_from_u64(3));
        // A σ comparable to the vertex spacing: the sparse tables must then hold almost
        // all of the mass.
        model.sigma2.iter_mut().for_each(|s| *s = 0.03 * 0.03);
        let frame = WindowFrame {
            index: 1,
            ordinal: 0,
            transforms: vec![RigidTransform::identity(); 2],
            alpha: 0.1,
        };
        let spatial = Spatial::compute(&prob, &model);
        let gamma = e_step_frame(&prob, &model, &spatial, &frame, None);
        (spatial, gamma)
    };
    (run(CandidateSearch::KdTree), run(CandidateSearch::Dense))
}

#[test]
fn sparse_and_dense_e_steps_agree() {
    let (mesh, frames, _) = hinged_bar(2, 0.05, 4);
    let ((ss, sg), (ds, dg)) = both_e_steps(&mesh, &frames);
    let ll_s = ss.log_likelihood + sg.log_likelihood;
    let ll_d = ds.log_likelihood + dg.log_likelihood;
    assert!(
        ((ll_s - ll_d) / ll_d).abs() < 1e-3,
        "sparse {ll_s} vs dense {ll_d}"
    );
    for o in 0..dg.count.len() {
        let sparse: Vec<(usize, usize)> = sg.entries(o).map(|(p, _)| p).collect();
        for (p, g) in dg.entries(o) {
            if g > 0.01 {
                assert!(
                    sparse.contains(&p),
                    "observation {o}: dense pair {:?} with γ {g} missing from the sparse table",
                    p
                );
            }
        }
        assert!((sg.outlier[o] - dg.outlier[o]).abs() < 1e-2);
    }
}

#[test]
fn dense_em_never_decreases_the_log_likelihood() {
    let (mesh, frames, _) = hinged_bar(4, 0.06, 5);
    let params = SolverParams {
        search: CandidateSearch::Dense,
        // The rules that step outside EM (starving parts) and the ridge bend the
        // monotonicity guarantee; switch them off to check the EM itself.
        starving_ratio: 0.0,
        sigma_annealing: 0.0,
        covariance_ridge: 1e-9,
        tolerance: 0.0,
        max_iterations: 15,
        ..small_params()
    };
    let out = solve(&mesh, &frames, &params, &mut Silent).unwrap();
    for f in &out.frames {
        for w in f.log_likelihood_trace.windows(2) {
            assert!(
                w[1] >= w[0] - 1e-9 * w[0].abs(),
                "frame {}: log-likelihood fell from {} to {}",
                f.index,
                w[0],
                w[1]
            );
        }
    }
}

#[test]
fn same_seed_same_output_on_one_and_two_threads() {
    let (mesh, frames, _) = hinged_bar(5, 0.08, 6);
    let params = small_params();
    let run = |stages: Stages, threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| solve_stages(&mesh, &frames, &params, stages, &mut Silent).unwrap())
    };
    let fixed = Stages::of(&params, mesh.vertices.len());
    let one = run(fixed, 1);
    let two = run(fixed, 2);
    assert_eq!(one, two, "outputs differ between 1 and 2 threads");
    // Learning the parts too (its final merge reads every frame in parallel).
    let learn = Stages {
        k: 4,
        initial_parts: 3,
        learn_parts: true,
        ..fixed
    };
    assert_eq!(
        run(learn, 1),
        run(learn, 2),
        "learn_parts differs by threads"
    );
    let other_seed = solve(
        &mesh,
        &frames,
        &SolverParams {
            seed: 99,
            ..params.clone()
        },
        &mut Silent,
    )
    .unwrap();
    assert_eq!(other_seed.frames.len(), one.frames.len());
}

#[test]
fn observer_sees_progress_and_can_cancel() {
    let (mesh, frames, _) = hinged_bar(4, 0.05, 7);
    let mut seen = Vec::new();
    let result = solve(
        &mesh,
        &frames,
        &small_params(),
        &mut FnObserver(|p: &Progress| {
            seen.push(*p);
            if p.frames_done == 2 {
                Control::Cancel
            } else {
                Control::Continue
            }
        }),
    );
    assert_eq!(
        result,
        Err(SolverError::Cancelled {
            frame: 2,
            iteration: 1
        })
    );
    assert!(seen.iter().all(|p| p.frames_total == 4));
    assert!(seen.iter().any(|p| p.frame_index == 1 && p.iteration > 1));
}

#[test]
fn frame_step_and_window_select_frames() {
    let (mesh, frames, _) = hinged_bar(7, 0.03, 8);
    let params = SolverParams {
        frame_step: 3,
        window: 1,
        ..small_params()
    };
    let out = solve(&mesh, &frames, &params, &mut Silent).unwrap();
    let indices: Vec<usize> = out.frames.iter().map(|f| f.index).collect();
    assert_eq!(indices, vec![0, 3, 6]);
    assert_eq!(out.frames[0].transforms.len(), 2);
    assert_eq!(
        out.frames[1].outlier_probability.len(),
        frames[3].points.len()
    );
}

#[test]
fn bad_input_is_refused_with_its_location() {
    let (mesh, mut frames, _) = hinged_bar(3, 0.05, 9);
    frames[2].points[5].y = Real::NAN;
    let err = solve(&mesh, &frames, &small_params(), &mut Silent).unwrap_err();
    assert_eq!(
        err,
        SolverError::InvalidFrame {
            frame: 2,
            message: "point 5 has a non-finite coordinate".into()
        }
    );
    frames[2].points.clear();
    assert!(matches!(
        solve(&mesh, &frames, &small_params(), &mut Silent),
        Err(SolverError::InvalidFrame { frame: 2, .. })
    ));
    assert_eq!(
        solve(&mesh, &[], &small_params(), &mut Silent),
        Err(SolverError::NoFrames)
    );
    let too_many = SolverParams {
        clusters: Clusters::Count(mesh.vertices.len() + 1),
        ..small_params()
    };
    assert!(matches!(
        solve(&mesh, &frames[..1], &too_many, &mut Silent),
        Err(SolverError::InvalidParameter {
            field: "clusters",
            ..
        })
    ));
}

#[test]
fn a_part_with_nothing_to_explain_never_produces_nan() {
    // Many more parts than the data supports, one frame with a few random outliers.
    let (mesh, mut frames, _) = hinged_bar(3, 0.05, 10);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for f in &mut frames {
        for _ in 0..20 {
            f.points.push(Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ));
        }
    }
    let params = SolverParams {
        clusters: Clusters::Count(40),
        ..small_params()
    };
    let out = solve(&mesh, &frames, &params, &mut Silent).unwrap();
    assert!(out.beta.iter().all(|b| b.is_finite()));
    for f in &out.frames {
        assert!(f.sigma.is_finite() && f.rms.is_finite() && f.log_likelihood.is_finite());
        assert!(f.deformed.iter().all(|p| p.iter().all(|c| c.is_finite())));
    }
    let weights: Real = out.parts.iter().map(|p| p.weight).sum();
    assert!((weights - 1.0).abs() < 1e-9);
    // 40 parts on a two-part bar: some die, and each death is handled and reported.
    assert!(
        !out.events.is_empty(),
        "no part died: the test does not exercise it"
    );
    for e in &out.events {
        if e.kind == PartEventKind::Retired {
            assert_eq!(out.parts[e.part].status, PartStatus::Retired);
            assert_eq!(out.parts[e.part].weight, 0.0);
        }
    }
}

#[test]
fn a_fast_moving_bar_is_tracked_from_registered_starts() {
    // One rigid bar moving 0.6 per frame across itself (it is 0.4 thick): 29 % of its
    // bounding-box diagonal, six times σ0, after a first step of 0.2 that the EM follows.
    const STEP: Real = 0.6;
    let at = |t: usize| {
        if t == 0 {
            0.0
        } else {
            0.2 + STEP * (t - 1) as Real
        }
    };
    // Random points in the bar, not a grid, where a registration slid by one grid step
    // would fit as well.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mesh = Mesh {
        vertices: (0..320)
            .map(|_| {
                let u: [Real; 3] = [rng.random(), rng.random(), rng.random()];
                Vec3::new(2.0 * u[0] - 1.0, 0.4 * u[1] - 0.2, 0.4 * u[2] - 0.2)
            })
            .collect(),
        triangles: vec![],
    };
    let frames: Vec<Frame> = (0..8)
        .map(|t| Frame {
            time: t as Real / 30.0,
            points: mesh
                .vertices
                .iter()
                .map(|v| v + Vec3::new(0.0, 0.0, at(t)))
                .collect(),
        })
        .collect();
    let error = |registered_start: bool| {
        let params = SolverParams {
            clusters: Clusters::Count(1),
            ..small_params()
        };
        let stages = Stages {
            registered_start,
            ..Stages::of(&params, mesh.vertices.len())
        };
        let out = solve_stages(&mesh, &frames, &params, stages, &mut Silent).unwrap();
        let last = out.frames.last().unwrap();
        let shift = Vec3::new(0.0, 0.0, at(7));
        (0..mesh.vertices.len())
            .map(|v| (last.deformed[v] - (mesh.vertices[v] + shift)).norm())
            .fold(0.0, Real::max)
    };
    let registered = error(true);
    assert!(registered < 1e-3, "registered starts: off by {registered}");
    // From the previous frame's transforms the EM does not keep up.
    let copied = error(false);
    assert!(copied > 0.1, "copied starts: off by {copied}");
}

/// The parts a solve ends with in use.
fn active_parts(out: &SolverOutput) -> usize {
    out.parts
        .iter()
        .filter(|p| p.status == PartStatus::Active)
        .count()
}

/// The hinged bar solved with `params` (no online moves) and `initial_parts`, without
/// and with the history refit, as `(plain, refit)`; the refit segments it (ARI > 0.9)
/// with an event `kind`.
fn hinged_bar_history(
    params: SolverParams,
    initial_parts: usize,
    kind: fn(&PartEventKind) -> bool,
) -> (SolverOutput, SolverOutput) {
    let (mesh, frames, labels) = hinged_bar(30, 0.03, 4);
    let params = SolverParams {
        split_ratio: 0.0,
        ..params
    };
    let run = |history: bool| {
        let stages = Stages {
            initial_parts,
            history,
            ..Stages::of(&params, mesh.vertices.len())
        };
        solve_stages(&mesh, &frames, &params, stages, &mut Silent).unwrap()
    };
    let (plain, refit) = (run(false), run(true));
    let ari = crate::metrics::adjusted_rand_index(&refit.labels(), &labels);
    assert!(ari > 0.9, "ARI {ari}");
    assert!(
        refit.events.iter().any(|e| kind(&e.kind)),
        "{:?}",
        refit.events
    );
    (plain, refit)
}

#[test]
fn the_history_refit_absorbs_a_part_that_another_carries() {
    // Three parts on the two halves of a hinged bar: one half holds two, whose motions
    // carry each other's vertices equally well. The refinement over the history gives one
    // of them up (a merge event); without it all three stay.
    let params = SolverParams {
        clusters: Clusters::Count(3),
        ..small_params()
    };
    let (plain, refit) =
        hinged_bar_history(params, 3, |k| matches!(k, PartEventKind::Merged { .. }));
    assert_eq!(active_parts(&plain), 3);
    assert_eq!(active_parts(&refit), 2);
}

#[test]
fn the_history_refit_splits_a_part_that_moved_in_two() {
    // One part in use and a free slot; no online moves: only the refinement over the
    // whole history can find the hinge.
    let (plain, refit) = hinged_bar_history(small_params(), 1, |k| {
        matches!(k, PartEventKind::Split { .. })
    });
    assert_eq!(active_parts(&plain), 1);
    assert_eq!(active_parts(&refit), 2);
    // The frames are judged again under the two motions, not under the one they left the
    // window with: the last frame's observations (exact vertex positions) each lie where
    // its part carries the vertex found for them, none is called an outlier, and the rms
    // falls with the fit.
    let (mesh, frames, _) = hinged_bar(30, 0.03, 4);
    let (before, after) = (plain.frames.last().unwrap(), refit.frames.last().unwrap());
    let labels = refit.labels();
    let carried = |v: usize| after.transforms[labels[v]].apply(&mesh.vertices[v]);
    let points = &frames[after.index].points;
    let on_their_vertex = points
        .iter()
        .zip(&after.vertex_of_observation)
        .filter(|(o, v)| v.is_some_and(|v| (carried(v as usize) - **o).norm() < 1e-6))
        .count();
    assert!(
        on_their_vertex * 10 >= points.len() * 9,
        "{on_their_vertex} of {} observations on their vertex",
        points.len()
    );
    let flagged =
        |f: &crate::solver::FrameResult| f.outlier_probability.iter().filter(|p| **p > 0.5).count();
    // None is an outlier; under the one motion 35 of the 200 were flagged.
    assert_eq!(flagged(after), 0, "{:?}", after.outlier_probability);
    assert!(flagged(before) > 10, "{}", flagged(before));
    assert!(
        after.rms < 0.25 * before.rms,
        "rms {} after the split, {} before",
        after.rms,
        before.rms
    );
}

#[test]
fn restarts_keep_the_solve_that_fits_best_and_smoothest() {
    let (mesh, frames, _) = hinged_bar(8, 0.08, 2);
    let params = SolverParams {
        clusters: Clusters::Count(4),
        seed: 5,
        restarts: 3,
        ..small_params()
    };
    let mut seen = Vec::new();
    let out = solve(
        &mesh,
        &frames,
        &params,
        &mut FnObserver(|p: &Progress| {
            seen.push(*p);
            Control::Continue
        }),
    )
    .unwrap();
    // Progress runs once over the frames of all three solves.
    assert!(seen.iter().all(|p| p.frames_total == 3 * 8));
    assert!(
        seen.windows(2)
            .all(|w| w[0].frames_done <= w[1].frames_done)
    );
    assert_eq!(seen.last().unwrap().frames_done, 3 * 8 - 1);
    // Every restart is reported, from its own seed, the first from `seed`.
    assert_eq!(out.restarts.len(), 3);
    assert_eq!(out.restarts[0].seed, 5);
    let mut seeds: Vec<u64> = out.restarts.iter().map(|r| r.seed).collect();
    seeds.dedup();
    assert_eq!(seeds.len(), 3);
    // The kept one has the least score, and is what a single solve from its seed gives.
    let least = out
        .restarts
        .iter()
        .copied()
        .reduce(|a, b| if b.score < a.score { b } else { a })
        .unwrap();
    assert_eq!(out.seed, least.seed);
    let diag = mesh.bbox().diagonal();
    for r in &out.restarts {
        assert!((r.score - (r.mean_rms + r.roughness)).abs() < 1e-15);
        let single = solve(
            &mesh,
            &frames,
            &SolverParams {
                seed: r.seed,
                restarts: 1,
                ..params.clone()
            },
            &mut Silent,
        )
        .unwrap();
        assert_eq!(single.seed, r.seed);
        assert!(single.restarts.is_empty());
        assert!((single.mean_rms() / diag - r.mean_rms).abs() < 1e-15);
        assert!((single.roughness() / diag - r.roughness).abs() < 1e-15);
        if r.seed == out.seed {
            assert_eq!(
                single,
                SolverOutput {
                    restarts: Vec::new(),
                    ..out.clone()
                }
            );
        }
    }
    // None of it is allowed out of range.
    for bad in [0, MAX_RESTARTS + 1] {
        let params = SolverParams {
            restarts: bad,
            ..params.clone()
        };
        assert!(matches!(
            solve(&mesh, &frames, &params, &mut Silent),
            Err(SolverError::InvalidParameter {
                field: "restarts",
                ..
            })
        ));
    }
}

#[test]
fn roughness_is_how_far_vertices_leave_their_velocity() {
    let (mesh, frames, _) = hinged_bar(4, 0.05, 7);
    let mut out = solve(&mesh, &frames, &small_params(), &mut Silent).unwrap();
    // Every vertex moving at a constant velocity: no roughness.
    for (f, frame) in out.frames.iter_mut().enumerate() {
        frame.deformed = mesh
            .vertices
            .iter()
            .map(|x| x + Vec3::new(0.1 * f as Real, 0.0, 0.0))
            .collect();
    }
    assert!(out.roughness() < 1e-12);
    // Frame 2 of 0-3 moved 0.3 off for every vertex: the second differences about frames
    // 1 and 2 are 0.3 and 0.6, 0.45 on average.
    for y in &mut out.frames[2].deformed {
        y.y += 0.3;
    }
    assert!(
        (out.roughness() - 0.45).abs() < 1e-12,
        "{}",
        out.roughness()
    );
}
