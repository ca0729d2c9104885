//! The offline command line, as the README uses it: `synth` → `run` → `eval` reproduces
//! the solver's cylinder figures, and bad input fails with a clear message.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn rigidity(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rigidity"))
        .args(args)
        .output()
        .expect("the rigidity binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rigidity-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn ok(args: &[&str]) -> String {
    let o = rigidity(args);
    assert!(
        o.status.success(),
        "rigidity {args:?} failed:\n{}",
        text(&o)
    );
    text(&o)
}

#[test]
fn synth_run_eval_reproduces_the_cylinder() {
    let dir = scratch("cylinder");
    let (data, result) = (dir.join("data"), dir.join("result"));
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    // The walk-through's capture: the paper's, every vertex observed exactly.
    ok(&[
        "synth",
        "cylinder",
        "--capture",
        "vertices",
        "--out",
        &s(&data),
    ]);
    for f in ["mesh.glb", "sequence.json", "truth.json"] {
        assert!(data.join(f).is_file(), "{f}");
    }
    ok(&[
        "run",
        "--mesh",
        &s(&data.join("mesh.glb")),
        "--sequence",
        &s(&data.join("sequence.json")),
        "--set",
        "clusters=3",
        "--set",
        "window=3",
        "--set",
        "surface_spacing=0",
        "--out",
        &s(&result),
    ]);
    for f in ["result.json", "frames.json", "skinned.glb", "summary.txt"] {
        assert!(result.join(f).is_file(), "{f}");
    }
    let report = ok(&[
        "eval",
        "--result",
        &s(&result),
        "--truth",
        &s(&data.join("truth.json")),
    ]);
    // ARI 1, hard 0.000 %, soft 0.002 % of the diagonal (0.058 % before the history passes
    // ran at a fixed count: they settle the boundary vertices sharply).
    let last = report.lines().last().unwrap();
    assert!(
        last.starts_with("ARI 1.0000  max soft 0.002%  max hard 0.000%"),
        "{last}"
    );
    // The committed example is exactly this synth output.
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/cylinder");
    for f in ["mesh.glb", "sequence.json", "truth.json"] {
        assert_eq!(
            std::fs::read(example.join(f)).unwrap(),
            std::fs::read(data.join(f)).unwrap(),
            "examples/cylinder/{f} is `rigidity synth cylinder` output"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_learns_the_parts_with_clusters_auto_in_a_params_file() {
    let dir = scratch("auto");
    let result = dir.join("result");
    std::fs::create_dir_all(&dir).unwrap();
    let params = dir.join("params.json");
    std::fs::write(
        &params,
        r#"{"clusters": "auto", "window": 2, "seed": 1, "surface_spacing": 0}"#,
    )
    .unwrap();
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/cylinder");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    // `initial`: the parts in use at the start, 6 with `auto` or the bound if lower.
    let run = |extra: &[&str], initial: usize| {
        let mut args = vec![
            "run".to_owned(),
            "--mesh".into(),
            s(&example.join("mesh.glb")),
            "--sequence".into(),
            s(&example.join("sequence.json")),
            "--params".into(),
            s(&params),
            "--out".into(),
            s(&result),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&args);
        let doc: serde_json::Value =
            serde_json::from_slice(&std::fs::read(result.join("result.json")).unwrap()).unwrap();
        let active = doc["parts"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["status"] == "active")
            .count();
        // The part events account for the parts learnt.
        let events = doc["part_events"].as_array().unwrap();
        let count = |kind: &str| events.iter().filter(|e| e["kind"] == kind).count();
        assert!(count("merged") > 0, "{events:?}");
        assert_eq!(
            initial + count("split") - count("merged") - count("retired"),
            active,
            "{events:?}"
        );
        (doc["clusters"].as_u64().unwrap(), active)
    };
    assert_eq!(run(&[], 6), (24, 3));
    // `--set` over the file: the same solve (the file's seed was 1 already).
    assert_eq!(run(&["--set", "seed=1"], 6), (24, 3));
    // A name the solver does not have is refused, by name.
    let refused = rigidity(&[
        "run",
        "--mesh",
        &s(&example.join("mesh.glb")),
        "--sequence",
        &s(&example.join("sequence.json")),
        "--set",
        "learn_parts=true",
        "--out",
        &s(&result),
    ]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("learn_parts"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn synth_gltf_poses_a_committed_model() {
    let dir = scratch("fox");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models/Fox.glb");
    let out = ok(&[
        "synth",
        "gltf",
        "--model",
        model.to_str().unwrap(),
        "--animation",
        "Walk",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.contains("gltf:Walk: 1728 vertices, 576 triangles, 22 parts, 22 frames"),
        "{out}"
    );
    let o = rigidity(&[
        "synth",
        "gltf",
        "--model",
        model.to_str().unwrap(),
        "--animation",
        "Dance",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("has no animation \"Dance\"; it has: Survey, Walk, Run"),
        "{}",
        text(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_fails_with_a_message_naming_the_file_and_place() {
    let dir = scratch("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let mesh = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/cylinder/mesh.glb");
    let bad = dir.join("sequence.json");
    std::fs::write(
        &bad,
        br#"{"frames": [{"points": [[0, 0, 0]]}, {"points": []}]}"#,
    )
    .unwrap();
    let o = rigidity(&[
        "run",
        "--mesh",
        mesh.to_str().unwrap(),
        "--sequence",
        bad.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("sequence.json") && t.contains("frame 1"), "{t}");
    let o = rigidity(&[
        "run",
        "--mesh",
        bad.to_str().unwrap(),
        "--sequence",
        bad.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("not a valid glTF"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn params_prints_every_solver_parameter_with_its_default() {
    let o = rigidity(&["params"]);
    assert!(o.status.success(), "{}", text(&o));
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(doc["clusters"], "auto");
    assert_eq!(doc["surface_spacing"], 0.025);
    // What it prints is what `--params` reads back.
    let back: rigidity::solver::SolverParams = serde_json::from_value(doc).unwrap();
    assert_eq!(back, rigidity::solver::SolverParams::default());
}
