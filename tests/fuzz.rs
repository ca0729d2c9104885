//! Mutation-based fuzz targets for the input readers (issue 5), on stable Rust.
//!
//! cargo-fuzz needs a nightly compiler; this harness needs none. It has no coverage
//! feedback: each target mutates a corpus of valid seeds (bit flips, interesting bytes and
//! integers, truncations, chunk duplication, deletion and splicing, dictionary tokens,
//! number tokens replaced by huge, negative or NaN-like ones, and structure-aware edits: the
//! JSON tree of a sequence or of a GLB's JSON chunk, the header of a PLY) and runs the reader
//! on every mutant under `catch_unwind`, with a watchdog for hangs.
//!
//! Targets (one test each):
//! - `fuzz_gltf`: `io::mesh::read_mesh` and `io::pose::SkinnedModel::from_bytes` (then the
//!   bind pose and a pose of the first clip) on GLBs and glTF JSON with data: URIs;
//! - `fuzz_ply`: `io::frames::read_ply` on ascii and binary (both byte orders) PLY;
//! - `fuzz_sequence_json`: `io::frames::read_sequence_json` and `read_frame_json`.
//!
//! Every reader runs with the default limits and with tight ones, so the limit checks are
//! fuzzed too. A panic is a crash, an input that takes over 2 s is a hang: either fails the
//! test, printing the seed and iteration, and writes the input (and, for a crash, a
//! minimized one) to `target/fuzz-crashes/`.
//!
//! Environment:
//! - `RIGIDITY_FUZZ_SECONDS`: seconds per target (default 3, so CI stays quick);
//! - `RIGIDITY_FUZZ_SEED`: the base seed (default fixed): input `i` of a run is a function
//!   of (target, seed, i) alone, so a run is reproducible;
//! - `RIGIDITY_FUZZ_TRACE=1`: write each input to `target/fuzz-crashes/<target>-current.bin`
//!   before running it (slow; to catch an input that aborts the process).
//!
//! `RIGIDITY_FUZZ_SECONDS=600 cargo test --test fuzz fuzz_ply -- --nocapture`
//! runs the PLY target for ten minutes (the test profile keeps overflow checks, which
//! `--release` drops); see docs/hardening.md.

use std::any::Any;
use std::backtrace::Backtrace;
use std::cell::{Cell, RefCell};
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Once};
use std::time::{Duration, Instant};

use base64::Engine as _;
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rigidity::geometry::{Frame, Mesh, Vec3};
use rigidity::io::Limits;
use rigidity::io::frames::{
    PlyEncoding, Sequence, read_frame_json, read_ply, read_sequence_json, write_ply,
    write_sequence_json,
};
use rigidity::io::mesh::read_mesh;
use rigidity::io::pose::SkinnedModel;
use rigidity::io::skinned::write_mesh_glb;
use rigidity::synth::{SynthOptions, cylinder};
use serde_json::Value;

/// An input that runs longer than this is a hang.
const HANG: Duration = Duration::from_secs(2);
/// Default seconds per target.
const DEFAULT_SECONDS: f64 = 3.0;
/// Default base seed.
const DEFAULT_SEED: u64 = 0x5249_4749_4449_5459;

// ---------------------------------------------------------------------------------------
// Targets
// ---------------------------------------------------------------------------------------

#[test]
fn fuzz_gltf() {
    fuzz(&Target {
        name: "gltf",
        seeds: gltf_seeds(),
        structure: Structure::Gltf,
        dictionary: GLTF_DICTIONARY,
        run: run_gltf,
    });
}

#[test]
fn fuzz_ply() {
    fuzz(&Target {
        name: "ply",
        seeds: ply_seeds(),
        structure: Structure::Ply,
        dictionary: PLY_DICTIONARY,
        run: run_ply,
    });
}

#[test]
fn fuzz_sequence_json() {
    fuzz(&Target {
        name: "sequence-json",
        seeds: json_seeds(),
        structure: Structure::Json,
        dictionary: JSON_DICTIONARY,
        run: run_json,
    });
}

/// Tight limits: the cap checks of every reader get exercised too.
fn tight_limits() -> Limits {
    Limits {
        max_vertices: 600,
        max_points_per_frame: 40,
        max_frames: 4,
    }
}

/// Runs both glTF readers; `true` when `read_mesh` accepted the input.
fn run_gltf(bytes: &[u8]) -> bool {
    let limits = Limits::default();
    let accepted = read_mesh(bytes, &limits).is_ok();
    let _ = read_mesh(bytes, &tight_limits());
    if let Ok(model) = SkinnedModel::from_bytes(bytes, &limits) {
        let _ = model.bind_pose();
        let _ = model.dominant_nodes();
        if !model.clips().is_empty() {
            let _ = model.pose(0, 0.25);
        }
    }
    accepted
}

/// Runs the PLY reader as frame 0 and 7 with both limits; `true` when accepted.
fn run_ply(bytes: &[u8]) -> bool {
    let accepted = read_ply(bytes, 0, None, &Limits::default()).is_ok();
    let _ = read_ply(bytes, 7, Some(1.5), &tight_limits());
    accepted
}

/// Runs both JSON readers with both limits; `true` when either accepted.
fn run_json(bytes: &[u8]) -> bool {
    let sequence = read_sequence_json(bytes, &Limits::default()).is_ok();
    let frame = read_frame_json(bytes, 3, &Limits::default()).is_ok();
    let _ = read_sequence_json(bytes, &tight_limits());
    let _ = read_frame_json(bytes, 0, &tight_limits());
    sequence || frame
}

// ---------------------------------------------------------------------------------------
// Seeds
// ---------------------------------------------------------------------------------------

/// A tetrahedron: the smallest closed mesh.
fn tetrahedron() -> Mesh {
    Mesh {
        vertices: vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ],
        triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    }
}

/// A glTF JSON document with its one buffer embedded as a data: URI.
fn gltf_json(mesh: &Mesh) -> Vec<u8> {
    let mut buffer = Vec::new();
    for v in &mesh.vertices {
        for c in [v.x, v.y, v.z] {
            buffer.extend_from_slice(&(c as f32).to_le_bytes());
        }
    }
    let positions = buffer.len();
    for t in &mesh.triangles {
        for i in t {
            buffer.extend_from_slice(&(*i as u16).to_le_bytes());
        }
    }
    let bbox = mesh.bbox();
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": [0.5, 0.0, 0.0]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "mode": 4}]}],
        "buffers": [{
            "byteLength": buffer.len(),
            "uri": format!(
                "data:application/octet-stream;base64,{}",
                base64::engine::general_purpose::STANDARD.encode(&buffer)
            ),
        }],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": positions, "target": 34962},
            {"buffer": 0, "byteOffset": positions, "byteLength": buffer.len() - positions,
             "target": 34963},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": mesh.vertices.len(),
             "type": "VEC3", "min": [bbox.min.x, bbox.min.y, bbox.min.z],
             "max": [bbox.max.x, bbox.max.y, bbox.max.z]},
            {"bufferView": 1, "componentType": 5123, "count": 3 * mesh.triangles.len(),
             "type": "SCALAR"},
        ],
    });
    serde_json::to_vec(&doc).expect("a JSON value serializes")
}

/// The first `n` vertices of the synthetic cylinder and the triangles among them.
fn cylinder_part(n: usize) -> Mesh {
    let full = cylinder(&SynthOptions::default()).mesh;
    let n = n.min(full.vertices.len());
    Mesh {
        vertices: full.vertices[..n].to_vec(),
        triangles: full
            .triangles
            .iter()
            .copied()
            .filter(|t| t.iter().all(|&i| (i as usize) < n))
            .collect(),
    }
}

/// Committed models (`tests/data/models/`) small enough to mutate quickly (skins, animations, hierarchies).
const MODELS: [&str; 3] = ["SimpleSkin.gltf", "RiggedSimple.glb", "RiggedFigure.glb"];

fn gltf_seeds() -> Vec<Vec<u8>> {
    let tetra = tetrahedron();
    let mut seeds = vec![
        write_mesh_glb(&tetra),
        write_mesh_glb(&cylinder_part(72)),
        gltf_json(&tetra),
        gltf_json(&cylinder_part(108)),
    ];
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models");
    for name in MODELS {
        let path = models.join(name);
        let bytes =
            std::fs::read(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        seeds.push(bytes);
    }
    seeds
}

fn small_frame(n: usize, seed: u64) -> Frame {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Frame {
        time: 0.0,
        points: (0..n)
            .map(|_| {
                Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
            })
            .collect(),
    }
}

fn ply_seeds() -> Vec<Vec<u8>> {
    let frame = small_frame(24, 1);
    let mut seeds: Vec<Vec<u8>> = [
        PlyEncoding::Ascii,
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
    ]
    .into_iter()
    .map(|encoding| write_ply(&frame, encoding))
    .collect();
    // Doubles, other spellings, extra properties and a face element after the vertices.
    seeds.push(
        b"ply\nformat ascii 1.0\ncomment extra\nobj_info x\nelement vertex 3\n\
          property double x\nproperty float64 y\nproperty float32 z\nproperty uchar red\n\
          element face 1\nproperty list uchar int vertex_indices\nend_header\n\
          0 0 0 255\n1 0 0 10\n0 1.5 -2e-3 7\n3 0 1 2\n"
            .to_vec(),
    );
    let mut binary = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n\
          property int16 id\nproperty double x\nproperty double y\nproperty double z\n\
          end_header\n"
        .to_vec();
    for (id, p) in [(1i16, [0.5f64, 1.0, 2.0]), (2, [-1.0, 0.25, 3.0])] {
        binary.extend_from_slice(&id.to_le_bytes());
        p.iter()
            .for_each(|c| binary.extend_from_slice(&c.to_le_bytes()));
    }
    seeds.push(binary);
    seeds
}

fn sequence(frames: usize, points: usize, named: bool) -> Vec<u8> {
    write_sequence_json(&Sequence {
        name: named.then(|| "fuzz".to_string()),
        frames: (0..frames)
            .map(|i| Frame {
                time: i as f64 / 30.0,
                ..small_frame(points, i as u64)
            })
            .collect(),
    })
}

fn json_seeds() -> Vec<Vec<u8>> {
    vec![
        sequence(3, 6, true),
        sequence(2, 45, false),
        sequence(6, 2, true),
        br#"{"frames":[{"points":[[0,0,0],[1,2,3]]},{"points":[[1e-3,-2.5,7]]}]}"#.to_vec(),
        br#"{"time":0.5,"points":[[0.1,0.2,0.3],[4,5,6],[-1,-2,-3]]}"#.to_vec(),
        br#"{"points":[[1,1,1]]}"#.to_vec(),
    ]
}

// ---------------------------------------------------------------------------------------
// The harness
// ---------------------------------------------------------------------------------------

/// What the structure-aware mutations know about a target's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Structure {
    /// GLB (JSON chunk + BIN chunk) or glTF JSON.
    Gltf,
    /// PLY: a text header, then the body.
    Ply,
    /// A JSON document.
    Json,
}

struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    structure: Structure,
    dictionary: &'static [&'static str],
    /// Runs the reader(s); `true` when the input was accepted.
    run: fn(&[u8]) -> bool,
}

/// How a run went: counters for the report.
#[derive(Debug, Default)]
struct Stats {
    executions: u64,
    accepted: u64,
    slowest: Duration,
    /// One report per distinct crash (panic location and calling reader function).
    crashes: Vec<Crash>,
}

/// A distinct crash: its signature, the first input that showed it, and the report.
#[derive(Debug)]
struct Crash {
    signature: String,
    report: String,
}

thread_local! {
    /// Set on the fuzzing thread: its panics are recorded, not printed.
    static FUZZING: Cell<bool> = const { Cell::new(false) };
    /// The message, location and backtrace of the last panic on this thread.
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Installs (once) a panic hook that records a fuzzing thread's panic, with its
/// backtrace, instead of printing it; other threads get the previous hook.
fn install_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            if FUZZING.with(Cell::get) {
                let report = format!("{info}\nbacktrace:\n{}", Backtrace::force_capture());
                LAST_PANIC.with(|last| *last.borrow_mut() = Some(report));
            } else {
                previous(info);
            }
        }));
    });
}

fn env_seconds() -> f64 {
    std::env::var("RIGIDITY_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(DEFAULT_SECONDS)
}

fn env_seed() -> u64 {
    std::env::var("RIGIDITY_FUZZ_SEED")
        .ok()
        .and_then(|s| {
            let s = s.trim();
            match s.strip_prefix("0x") {
                Some(hex) => u64::from_str_radix(hex, 16).ok(),
                None => s.parse().ok(),
            }
        })
        .unwrap_or(DEFAULT_SEED)
}

fn crash_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-crashes")
}

/// The RNG of input `i`: a function of the target, the base seed and `i` alone.
fn input_rng(name: &str, seed: u64, i: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ fnv1a(name.as_bytes()));
    rng.set_stream(i);
    rng
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Input `i` of a run.
fn input(target: &Target, seed: u64, i: u64) -> Vec<u8> {
    let mut rng = input_rng(target.name, seed, i);
    generate(target, &mut rng)
}

/// Runs one input under `catch_unwind`; `Err` carries the panic report.
fn execute(target: &Target, bytes: &[u8]) -> Result<bool, String> {
    FUZZING.with(|f| f.set(true));
    let outcome = panic::catch_unwind(AssertUnwindSafe(|| (target.run)(bytes)));
    FUZZING.with(|f| f.set(false));
    outcome.map_err(|payload| {
        LAST_PANIC
            .with(|last| last.borrow_mut().take())
            .unwrap_or_else(|| payload_text(payload.as_ref()))
    })
}

fn payload_text(payload: &(dyn Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic with a non-string payload".to_string())
}

/// At most this many distinct crashes are kept per run.
const MAX_CRASHES: usize = 32;

/// What identifies a crash: the panic's location and the calling functions of this crate
/// (the innermost two), so that one bug found many times is reported once.
fn signature(report: &str) -> String {
    let location = report
        .lines()
        .next()
        .unwrap_or("")
        .trim_start_matches("panicked at ")
        .trim_end_matches(':')
        .to_string();
    let ours: Vec<&str> = report
        .lines()
        .filter_map(|line| line.trim().split_once(": ").map(|(_, f)| f))
        .filter(|f| f.starts_with("rigidity::"))
        .take(2)
        .collect();
    format!("{location} via {}", ours.join(" < "))
}

/// Whether `bytes` still crashes with the same signature.
fn still_crashes(target: &Target, bytes: &[u8], sig: &str) -> bool {
    matches!(execute(target, bytes), Err(report) if signature(&report) == sig)
}

/// Shrinks a crashing input while it crashes the same way: first the JSON tree (of a
/// JSON document or a GLB's JSON chunk: drop keys and array elements), then bytes.
fn minimize(target: &Target, bytes: &[u8], sig: &str) -> Vec<u8> {
    let mut best = bytes.to_vec();
    let mut tries = 0;
    if let Some((json, bin)) = glb_parts(&best) {
        let json = minimize_json(&json, &mut tries, |j| {
            still_crashes(target, &glb(j, bin.as_deref()), sig)
        });
        let rebuilt = glb(&json, bin.as_deref());
        // The rebuilt container has consistent lengths: keep it only if it still crashes.
        if still_crashes(target, &rebuilt, sig) {
            best = rebuilt;
        }
    } else if serde_json::from_slice::<Value>(&best).is_ok() {
        best = minimize_json(&best, &mut tries, |j| still_crashes(target, j, sig));
    }
    let mut chunk = best.len().div_ceil(2).max(1);
    while tries < 8000 {
        let mut start = 0;
        let mut shrunk = false;
        while start < best.len() && tries < 8000 {
            let end = (start + chunk).min(best.len());
            let mut candidate = best[..start].to_vec();
            candidate.extend_from_slice(&best[end..]);
            tries += 1;
            if still_crashes(target, &candidate, sig) {
                best = candidate;
                shrunk = true;
            } else {
                start += chunk;
            }
        }
        if !shrunk {
            if chunk == 1 {
                break;
            }
            chunk /= 2;
        }
    }
    best
}

/// Removes object members and array elements of a JSON document, one at a time, while
/// `crashes` holds; returns the smallest document found.
fn minimize_json(json: &[u8], tries: &mut usize, crashes: impl Fn(&[u8]) -> bool) -> Vec<u8> {
    let Ok(mut root) = serde_json::from_slice::<Value>(json) else {
        return json.to_vec();
    };
    let mut best = json.to_vec();
    loop {
        let mut all = Vec::new();
        pointers(&root, String::new(), &mut all);
        let mut progressed = false;
        for pointer in all.iter().filter(|p| !p.is_empty()) {
            if *tries >= 4000 {
                return best;
            }
            let mut candidate = root.clone();
            if !remove_pointer(&mut candidate, pointer) {
                continue;
            }
            let Ok(text) = serde_json::to_vec(&candidate) else {
                continue;
            };
            *tries += 1;
            if crashes(&text) {
                root = candidate;
                best = text;
                progressed = true;
                break;
            }
        }
        if !progressed {
            return best;
        }
    }
}

/// Removes the value at `pointer` from its parent object or array.
fn remove_pointer(root: &mut Value, pointer: &str) -> bool {
    let Some((parent, last)) = pointer.rsplit_once('/') else {
        return false;
    };
    let key = last.replace("~1", "/").replace("~0", "~");
    match root.pointer_mut(parent) {
        Some(Value::Object(map)) => map.remove(&key).is_some(),
        Some(Value::Array(items)) => match key.parse::<usize>() {
            Ok(i) if i < items.len() => {
                items.remove(i);
                true
            }
            _ => false,
        },
        _ => false,
    }
}

fn save(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = crash_dir();
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(name);
    if let Err(e) = std::fs::write(&path, bytes) {
        eprintln!("fuzz: cannot write {}: {e}", path.display());
    }
    path
}

/// Fuzzes `target` for `RIGIDITY_FUZZ_SECONDS`; panics on a crash or hang.
fn fuzz(target: &Target) {
    install_panic_hook();
    let seconds = env_seconds();
    let seed = env_seed();
    let trace = std::env::var("RIGIDITY_FUZZ_TRACE").is_ok_and(|v| v == "1");
    assert!(!target.seeds.is_empty(), "fuzz {}: no seeds", target.name);
    for (k, s) in target.seeds.iter().enumerate() {
        match execute(target, s) {
            Ok(true) => {}
            Ok(false) => panic!(
                "fuzz {}: seed {k} is not accepted by the reader",
                target.name
            ),
            Err(report) => panic!(
                "fuzz {}: seed {k} crashes the reader: {report}",
                target.name
            ),
        }
    }

    // The worker fuzzes; this thread is the watchdog. `started` is the start of the
    // current input in ms since `t0` plus 1 (0: between inputs).
    let t0 = Instant::now();
    let current = Arc::new(AtomicU64::new(0));
    let started = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let budget = Duration::from_secs_f64(seconds);
    let worker = {
        let (current, started, done) = (current.clone(), started.clone(), done.clone());
        // The worker gets its own copy: seeds, static tables and a fn pointer.
        let target = Target {
            name: target.name,
            seeds: target.seeds.clone(),
            structure: target.structure,
            dictionary: target.dictionary,
            run: target.run,
        };
        std::thread::spawn(move || {
            let result = fuzz_loop(&target, seed, budget, t0, trace, &current, &started);
            done.store(true, Ordering::SeqCst);
            result
        })
    };
    let mut last_report = Instant::now();
    while !done.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(100));
        let start = started.load(Ordering::SeqCst);
        let now = t0.elapsed().as_millis() as u64 + 1;
        if start != 0 && now.saturating_sub(start) > HANG.as_millis() as u64 {
            let i = current.load(Ordering::SeqCst);
            let bytes = input(target, seed, i);
            let path = save(&format!("{}-hang-{seed:x}-{i}.bin", target.name), &bytes);
            panic!(
                "fuzz {}: HANG: input {i} (seed {seed:#x}) runs over {:?}; written to {}",
                target.name,
                HANG,
                path.display()
            );
        }
        if last_report.elapsed() >= Duration::from_secs(60) {
            last_report = Instant::now();
            eprintln!(
                "fuzz {}: {} executions after {:.0} s",
                target.name,
                current.load(Ordering::SeqCst),
                t0.elapsed().as_secs_f64()
            );
        }
    }
    let stats = match worker.join() {
        Ok(Ok(stats)) => stats,
        Ok(Err(failure)) => panic!("{failure}"),
        Err(payload) => panic!(
            "fuzz {}: the harness itself panicked: {}",
            target.name,
            payload_text(payload.as_ref())
        ),
    };
    let elapsed = t0.elapsed().as_secs_f64();
    let crashes = stats.crashes.len();
    println!(
        "fuzz {}: {} executions in {elapsed:.1} s ({:.0} exec/s), {} accepted ({:.1}%), \
         slowest input {:.1} ms, seed {seed:#x}, {} seeds, {crashes} distinct crashes, 0 hangs",
        target.name,
        stats.executions,
        stats.executions as f64 / elapsed.max(1e-9),
        stats.accepted,
        100.0 * stats.accepted as f64 / (stats.executions.max(1) as f64),
        stats.slowest.as_secs_f64() * 1e3,
        target.seeds.len(),
    );
    if crashes > 0 {
        let reports: Vec<String> = stats
            .crashes
            .iter()
            .enumerate()
            .map(|(n, c)| format!("--- crash {n}: {}\n{}", c.signature, c.report))
            .collect();
        panic!(
            "fuzz {}: {crashes} distinct crashes:\n{}",
            target.name,
            reports.join("\n")
        );
    }
}

/// The fuzzing loop: `Err` describes a crash or a slow input.
fn fuzz_loop(
    target: &Target,
    seed: u64,
    budget: Duration,
    t0: Instant,
    trace: bool,
    current: &AtomicU64,
    started: &AtomicU64,
) -> Result<Stats, String> {
    let mut stats = Stats::default();
    let mut i = 0u64;
    while t0.elapsed() < budget || i == 0 {
        let bytes = input(target, seed, i);
        if trace {
            save(&format!("{}-current.bin", target.name), &bytes);
        }
        current.store(i, Ordering::SeqCst);
        let begin = Instant::now();
        started.store(t0.elapsed().as_millis() as u64 + 1, Ordering::SeqCst);
        let outcome = execute(target, &bytes);
        started.store(0, Ordering::SeqCst);
        let took = begin.elapsed();
        stats.executions += 1;
        stats.slowest = stats.slowest.max(took);
        match outcome {
            Ok(accepted) => stats.accepted += u64::from(accepted),
            Err(report) => {
                let signature = signature(&report);
                if stats.crashes.iter().all(|c| c.signature != signature)
                    && stats.crashes.len() < MAX_CRASHES
                {
                    let n = stats.crashes.len();
                    let path = save(
                        &format!("{}-crash{n}-{seed:x}-{i}.bin", target.name),
                        &bytes,
                    );
                    let small = minimize(target, &bytes, &signature);
                    let small_path = save(
                        &format!("{}-crash{n}-{seed:x}-{i}.min.bin", target.name),
                        &small,
                    );
                    eprintln!("fuzz {}: CRASH {n}: {signature}", target.name);
                    stats.crashes.push(Crash {
                        report: format!(
                            "CRASH on input {i} (seed {seed:#x}, {} bytes) after {} executions; \
                             written to {}, minimized ({} bytes) to {}:\n{report}",
                            bytes.len(),
                            stats.executions,
                            path.display(),
                            small.len(),
                            small_path.display()
                        ),
                        signature,
                    });
                }
            }
        }
        if took > HANG {
            let path = save(&format!("{}-hang-{seed:x}-{i}.bin", target.name), &bytes);
            return Err(format!(
                "fuzz {}: HANG: input {i} (seed {seed:#x}) took {took:?}; written to {}",
                target.name,
                path.display()
            ));
        }
        i += 1;
    }
    Ok(stats)
}

// ---------------------------------------------------------------------------------------
// Mutations
// ---------------------------------------------------------------------------------------

const INTERESTING_BYTES: [u8; 16] = [
    0x00, 0xff, 0x7f, 0x80, 0x01, 0xfe, 0x20, b'0', b'9', b'-', b'.', b'e', b'"', b'{', b'[', b'\n',
];

const INTERESTING_U32: [u32; 12] = [
    0,
    1,
    2,
    3,
    12,
    0x7f,
    0x8000,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
];

/// Number tokens: huge, negative, zero, NaN-like, out of every integer type.
const NUMBERS: &[&str] = &[
    "0",
    "-0",
    "-1",
    "1",
    "2",
    "3",
    "255",
    "256",
    "65535",
    "65536",
    "-2147483649",
    "2147483648",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "1000000000",
    "1e308",
    "-1e308",
    "1e999",
    "-1e999",
    "1e-400",
    "1.7976931348623157e308",
    "NaN",
    "nan",
    "Infinity",
    "-Infinity",
    "inf",
    "0.5",
    "-0.0",
    "00",
    "0x10",
    "1.",
    ".5",
    "1e",
    "99999999999999999999999999999999",
];

const GLTF_DICTIONARY: &[&str] = &[
    "\"accessors\"",
    "\"bufferView\"",
    "\"bufferViews\"",
    "\"buffers\"",
    "\"byteOffset\"",
    "\"byteLength\"",
    "\"byteStride\"",
    "\"componentType\"",
    "\"count\"",
    "\"type\"",
    "\"VEC3\"",
    "\"VEC4\"",
    "\"SCALAR\"",
    "\"MAT4\"",
    "\"POSITION\"",
    "\"JOINTS_0\"",
    "\"WEIGHTS_0\"",
    "\"indices\"",
    "\"mode\"",
    "\"nodes\"",
    "\"children\"",
    "\"skins\"",
    "\"joints\"",
    "\"inverseBindMatrices\"",
    "\"animations\"",
    "\"channels\"",
    "\"samplers\"",
    "\"input\"",
    "\"output\"",
    "\"interpolation\"",
    "\"CUBICSPLINE\"",
    "\"STEP\"",
    "\"rotation\"",
    "\"scale\"",
    "\"translation\"",
    "\"matrix\"",
    "\"sparse\"",
    "\"normalized\"",
    "\"uri\"",
    "\"data:application/octet-stream;base64,\"",
    "\"data:,\"",
    "\"../../etc/passwd\"",
    "5120",
    "5121",
    "5122",
    "5123",
    "5125",
    "5126",
    "glTF",
    "JSON",
    "BIN\0",
    "null",
    "true",
    "[]",
    "{}",
    "[0]",
    ",",
    ":",
];

const PLY_DICTIONARY: &[&str] = &[
    "ply\n",
    "format ",
    "ascii",
    "binary_little_endian",
    "binary_big_endian",
    "1.0",
    "2.0",
    "element",
    "vertex",
    "face",
    "property",
    "list",
    "char",
    "uchar",
    "short",
    "ushort",
    "int",
    "uint",
    "float",
    "double",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "float32",
    "float64",
    "x",
    "y",
    "z",
    "vertex_indices",
    "comment",
    "obj_info",
    "end_header",
    "\n",
    "\r\n",
    " ",
    "\t",
    "\0",
];

const JSON_DICTIONARY: &[&str] = &[
    "\"frames\"",
    "\"points\"",
    "\"time\"",
    "\"name\"",
    "null",
    "true",
    "false",
    "[]",
    "{}",
    "[[0,0,0]]",
    "[1,2]",
    "[1,2,3,4]",
    "\"\"",
    "\"\\u0000\"",
    "\"\\ud800\"",
    ",",
    ":",
    "[",
    "]",
    "{",
    "}",
    "\u{feff}",
    " ",
];

/// One input: a seed with 1 to 5 stacked mutations, or (rarely) random bytes.
fn generate(target: &Target, rng: &mut ChaCha8Rng) -> Vec<u8> {
    if rng.random_ratio(1, 64) {
        return random_input(target.structure, rng);
    }
    let mut bytes = target.seeds.choose(rng).cloned().unwrap_or_default();
    let rounds = rng.random_range(1..=5);
    for _ in 0..rounds {
        mutate(target, &mut bytes, rng);
    }
    bytes
}

/// Random bytes, sometimes behind the format's magic.
fn random_input(structure: Structure, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let len = rng.random_range(0..256);
    let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
    if rng.random_bool(0.5) {
        let magic: &[u8] = match structure {
            Structure::Gltf => b"glTF\x02\0\0\0",
            Structure::Ply => b"ply\nformat ascii 1.0\nelement vertex 1\n",
            Structure::Json => b"{\"frames\":[",
        };
        let mut prefixed = magic.to_vec();
        prefixed.append(&mut bytes);
        bytes = prefixed;
    }
    bytes
}

fn mutate(target: &Target, bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    match rng.random_range(0..14) {
        0 => bit_flip(bytes, rng),
        1 => set_interesting_byte(bytes, rng),
        2 => set_interesting_int(bytes, rng),
        3 => truncate(bytes, rng),
        4 => duplicate_chunk(bytes, rng),
        5 => delete_chunk(bytes, rng),
        6 => splice(bytes, &target.seeds, rng),
        7 => random_bytes(bytes, rng),
        8 => insert_token(bytes, target.dictionary, rng),
        9 => replace_token(bytes, target.dictionary, rng),
        10 | 11 => replace_number(bytes, rng),
        _ => structured(target.structure, bytes, rng),
    }
}

fn position(bytes: &[u8], rng: &mut ChaCha8Rng) -> usize {
    if bytes.is_empty() {
        0
    } else {
        rng.random_range(0..bytes.len())
    }
}

/// A random range `[a, b)` of at most `max` bytes.
fn range(bytes: &[u8], max: usize, rng: &mut ChaCha8Rng) -> (usize, usize) {
    let a = position(bytes, rng);
    let len = rng.random_range(1..=max.max(1));
    (a, (a + len).min(bytes.len()))
}

fn bit_flip(bytes: &mut [u8], rng: &mut ChaCha8Rng) {
    if !bytes.is_empty() {
        let i = position(bytes, rng);
        bytes[i] ^= 1 << rng.random_range(0..8);
    }
}

fn set_interesting_byte(bytes: &mut [u8], rng: &mut ChaCha8Rng) {
    if !bytes.is_empty() {
        let i = position(bytes, rng);
        bytes[i] = *INTERESTING_BYTES.choose(rng).unwrap_or(&0);
    }
}

/// Writes an interesting u16/u32 (either byte order, sometimes the length ± 1) anywhere;
/// with 4-byte alignment half the time, where GLB headers and chunk lengths live.
fn set_interesting_int(bytes: &mut [u8], rng: &mut ChaCha8Rng) {
    if bytes.len() < 4 {
        return;
    }
    let mut at = rng.random_range(0..=bytes.len() - 4);
    if rng.random_bool(0.5) {
        at &= !3;
    }
    let value = match rng.random_range(0..4) {
        0 => bytes.len() as u32,
        1 => (bytes.len() as u32)
            .wrapping_add(rng.random_range(0..8))
            .wrapping_sub(4),
        _ => *INTERESTING_U32.choose(rng).unwrap_or(&0),
    };
    let encoded = if rng.random_bool(0.8) {
        value.to_le_bytes()
    } else {
        value.to_be_bytes()
    };
    let width = if rng.random_bool(0.8) { 4 } else { 2 };
    bytes[at..at + width].copy_from_slice(&encoded[..width]);
}

fn truncate(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    let at = position(bytes, rng);
    bytes.truncate(at);
}

fn duplicate_chunk(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    if bytes.is_empty() || bytes.len() > 1 << 20 {
        return;
    }
    let (a, b) = range(bytes, 256, rng);
    let chunk = bytes[a..b].to_vec();
    let at = rng.random_range(0..=bytes.len());
    let times = if rng.random_ratio(1, 8) { 64 } else { 1 };
    for _ in 0..times {
        bytes.splice(at..at, chunk.iter().copied());
    }
}

fn delete_chunk(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    if !bytes.is_empty() {
        let (a, b) = range(bytes, 256, rng);
        bytes.drain(a..b);
    }
}

/// Inserts a chunk of another seed, or joins this input's head to another seed's tail.
fn splice(bytes: &mut Vec<u8>, seeds: &[Vec<u8>], rng: &mut ChaCha8Rng) {
    let Some(other) = seeds.choose(rng) else {
        return;
    };
    if other.is_empty() {
        return;
    }
    if rng.random_bool(0.5) {
        let (a, b) = range(other, 512, rng);
        let at = rng.random_range(0..=bytes.len());
        bytes.splice(at..at, other[a..b].iter().copied());
    } else {
        let head = rng.random_range(0..=bytes.len());
        let tail = rng.random_range(0..other.len());
        bytes.truncate(head);
        bytes.extend_from_slice(&other[tail..]);
    }
}

fn random_bytes(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    let n = rng.random_range(1..=16);
    let fresh: Vec<u8> = (0..n).map(|_| rng.random()).collect();
    if rng.random_bool(0.5) && bytes.len() >= n {
        let at = rng.random_range(0..=bytes.len() - n);
        bytes[at..at + n].copy_from_slice(&fresh);
    } else {
        let at = rng.random_range(0..=bytes.len());
        bytes.splice(at..at, fresh);
    }
}

fn insert_token(bytes: &mut Vec<u8>, dictionary: &[&str], rng: &mut ChaCha8Rng) {
    if let Some(token) = dictionary.choose(rng) {
        let at = rng.random_range(0..=bytes.len());
        bytes.splice(at..at, token.bytes());
    }
}

/// Spans of "word" bytes (alphanumerics, `_`, `.`, `-`, `+`) and quoted strings.
fn tokens(bytes: &[u8]) -> Vec<(usize, usize)> {
    let word = |b: u8| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-' | b'+');
    let mut spans = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'"' {
            let end = bytes[i + 1..]
                .iter()
                .position(|&b| b == b'"')
                .map_or(bytes.len(), |p| i + 2 + p);
            spans.push((i, end));
            i = end;
        } else if word(bytes[i]) {
            let start = i;
            while i < bytes.len() && word(bytes[i]) {
                i += 1;
            }
            spans.push((start, i));
        } else {
            i += 1;
        }
    }
    spans
}

/// Spans of number tokens: a digit run with its sign, point and exponent.
fn numbers(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let starts = bytes[i].is_ascii_digit()
            || (bytes[i] == b'-' && bytes.get(i + 1).is_some_and(u8::is_ascii_digit));
        let after_word = i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        if starts && !after_word {
            let start = i;
            i += 1;
            while i < bytes.len()
                && (bytes[i].is_ascii_digit() || matches!(bytes[i], b'.' | b'e' | b'E'))
            {
                if matches!(bytes[i], b'e' | b'E') && matches!(bytes.get(i + 1), Some(b'-' | b'+'))
                {
                    i += 1;
                }
                i += 1;
            }
            spans.push((start, i));
        } else {
            i += 1;
        }
    }
    spans
}

fn replace_token(bytes: &mut Vec<u8>, dictionary: &[&str], rng: &mut ChaCha8Rng) {
    let spans = tokens(text_region(bytes));
    if let (Some(&(a, b)), Some(token)) = (spans.choose(rng), dictionary.choose(rng)) {
        bytes.splice(a..b, token.bytes());
    }
}

fn replace_number(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    let spans = numbers(text_region(bytes));
    if let (Some(&(a, b)), Some(token)) = (spans.choose(rng), NUMBERS.choose(rng)) {
        bytes.splice(a..b, token.bytes());
    }
}

/// The textual part of an input, where tokens mean something: a GLB's header and JSON
/// chunk, a PLY's header, or all of it.
fn text_region(bytes: &[u8]) -> &[u8] {
    if let Some((json, _)) = glb_parts(bytes) {
        let end = (20 + json.len()).min(bytes.len());
        return &bytes[..end];
    }
    if bytes.starts_with(b"ply") {
        if let Some(p) = find(bytes, b"end_header") {
            return &bytes[..(p + 11).min(bytes.len())];
        }
    }
    bytes
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// The JSON and BIN chunks of a well-formed GLB container.
fn glb_parts(bytes: &[u8]) -> Option<(Vec<u8>, Option<Vec<u8>>)> {
    if bytes.len() < 20 || &bytes[..4] != b"glTF" {
        return None;
    }
    let u32_at = |at: usize| -> Option<usize> {
        let word: [u8; 4] = bytes.get(at..at + 4)?.try_into().ok()?;
        Some(u32::from_le_bytes(word) as usize)
    };
    let json_len = u32_at(12)?;
    let json = bytes.get(20..20 + json_len)?.to_vec();
    let bin_at = 20 + json_len;
    let bin =
        u32_at(bin_at).and_then(|len| bytes.get(bin_at + 8..bin_at + 8 + len).map(<[u8]>::to_vec));
    Some((json, bin))
}

/// A GLB container: padded chunks, consistent lengths.
fn glb(json: &[u8], bin: Option<&[u8]>) -> Vec<u8> {
    let mut json = json.to_vec();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    if let Some(bin) = bin {
        let mut bin = bin.to_vec();
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    let total = out.len() as u32;
    out[8..12].copy_from_slice(&total.to_le_bytes());
    out
}

/// Structure-aware edits: the JSON tree (of a document or a GLB's JSON chunk, the GLB
/// rebuilt with consistent lengths so the reader gets past the container), or a PLY header.
fn structured(structure: Structure, bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    match structure {
        Structure::Gltf => {
            if let Some((mut json, mut bin)) = glb_parts(bytes) {
                match rng.random_range(0..4) {
                    0 => replace_number(&mut json, rng),
                    1 => {
                        if let Some(b) = bin.as_mut() {
                            set_interesting_int(b, rng);
                        }
                    }
                    _ => mutate_json_tree(&mut json, rng),
                }
                *bytes = glb(&json, bin.as_deref());
            } else {
                mutate_json_tree(bytes, rng);
            }
        }
        Structure::Json => mutate_json_tree(bytes, rng),
        Structure::Ply => mutate_ply_header(bytes, rng),
    }
}

/// Replaces a random whitespace-separated word of the PLY header by a dictionary word or
/// a number, or duplicates or deletes a header line.
fn mutate_ply_header(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    let Some(end) = find(bytes, b"end_header") else {
        return bit_flip(bytes, rng);
    };
    let header = &bytes[..end];
    let lines: Vec<(usize, usize)> = {
        let mut spans = Vec::new();
        let mut start = 0;
        for (i, &b) in header.iter().enumerate() {
            if b == b'\n' {
                spans.push((start, i + 1));
                start = i + 1;
            }
        }
        spans
    };
    match rng.random_range(0..4) {
        0 => {
            if let Some(&(a, b)) = lines.choose(rng) {
                let line = bytes[a..b].to_vec();
                let times = if rng.random_ratio(1, 4) { 200 } else { 1 };
                for _ in 0..times {
                    bytes.splice(a..a, line.iter().copied());
                }
            }
        }
        1 => {
            if let Some(&(a, b)) = lines.choose(rng) {
                bytes.drain(a..b);
            }
        }
        2 => {
            let spans = numbers(&bytes[..end]);
            if let (Some(&(a, b)), Some(n)) = (spans.choose(rng), NUMBERS.choose(rng)) {
                bytes.splice(a..b, n.bytes());
            }
        }
        _ => {
            let spans = tokens(&bytes[..end]);
            if let (Some(&(a, b)), Some(word)) = (spans.choose(rng), PLY_DICTIONARY.choose(rng)) {
                bytes.splice(a..b, word.bytes());
            }
        }
    }
}

/// Interesting JSON values to put anywhere.
fn interesting_value(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..14) {
        0 => Value::Null,
        1 => Value::Bool(rng.random()),
        2 => serde_json::json!(-1),
        3 => serde_json::json!(0),
        4 => serde_json::json!(u64::MAX),
        5 => serde_json::json!(i64::MIN),
        6 => serde_json::json!(f64::MAX),
        7 => serde_json::json!(4_294_967_295u64),
        8 => serde_json::json!(1e-300),
        9 => serde_json::json!(""),
        10 => serde_json::json!("x".repeat(rng.random_range(1..2000))),
        11 => serde_json::json!([]),
        12 => serde_json::json!({}),
        _ => serde_json::json!([[0.0, 1.0], [1.0, 2.0, 3.0, 4.0], "s", null]),
    }
}

/// JSON pointers of every value of the tree.
fn pointers(value: &Value, here: String, out: &mut Vec<String>) {
    match value {
        Value::Object(map) => {
            for (k, v) in map {
                let escaped = k.replace('~', "~0").replace('/', "~1");
                pointers(v, format!("{here}/{escaped}"), out);
            }
        }
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                pointers(v, format!("{here}/{i}"), out);
            }
        }
        _ => {}
    }
    out.push(here);
}

/// Parses the JSON, edits its tree (remove a key, replace a value, duplicate, drop or
/// truncate array elements, nest deeply) and writes it back; a bit flip if it does not
/// parse.
fn mutate_json_tree(bytes: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
    let Ok(mut root) = serde_json::from_slice::<Value>(bytes) else {
        return bit_flip(bytes, rng);
    };
    let mut all = Vec::new();
    pointers(&root, String::new(), &mut all);
    let Some(pointer) = all.choose(rng).cloned() else {
        return;
    };
    let Some(target) = root.pointer_mut(&pointer) else {
        return;
    };
    match rng.random_range(0..6) {
        0 => {
            if let Value::Object(map) = target {
                let keys: Vec<String> = map.keys().cloned().collect();
                if let Some(k) = keys.choose(rng) {
                    map.remove(k);
                }
            } else {
                *target = interesting_value(rng);
            }
        }
        1 | 2 => *target = interesting_value(rng),
        3 => {
            if let Value::Array(items) = target {
                if let Some(item) = items.choose(rng).cloned() {
                    let times = if rng.random_ratio(1, 4) { 100 } else { 1 };
                    items.extend(std::iter::repeat_n(item, times));
                }
            } else {
                *target = Value::Array(vec![target.clone(), target.clone()]);
            }
        }
        4 => {
            if let Value::Array(items) = target {
                let keep = rng.random_range(0..=items.len());
                items.truncate(keep);
            } else if let Value::Object(map) = target {
                map.insert("extra".to_string(), interesting_value(rng));
            }
        }
        _ => {
            let depth = rng.random_range(1..200);
            let mut nested = target.clone();
            for _ in 0..depth {
                nested = Value::Array(vec![nested]);
            }
            *target = nested;
        }
    }
    if let Ok(text) = serde_json::to_vec(&root) {
        *bytes = text;
    }
}

// ---------------------------------------------------------------------------------------
// Regressions
// ---------------------------------------------------------------------------------------

/// Every input in `tests/fixtures/fuzz-crashes/` (a crash the fuzzer found, minimized) runs
/// through the target its name starts with (`gltf-`, `ply-`, `sequence-json-`) without a
/// panic.
#[test]
fn fuzz_regressions() {
    install_panic_hook();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz-crashes");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    let mut failures = Vec::new();
    for path in paths {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        let Some(name) = name else { continue };
        let run: fn(&[u8]) -> bool = if name.starts_with("gltf-") {
            run_gltf
        } else if name.starts_with("ply-") {
            run_ply
        } else if name.starts_with("sequence-json-") {
            run_json
        } else {
            continue;
        };
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let target = Target {
            name: "regression",
            seeds: Vec::new(),
            structure: Structure::Json,
            dictionary: &[],
            run,
        };
        let begin = Instant::now();
        match execute(&target, &bytes) {
            Err(report) => failures.push(format!("{name}: {}", signature(&report))),
            Ok(_) if begin.elapsed() > HANG => {
                failures.push(format!("{name}: took {:?}", begin.elapsed()));
            }
            Ok(_) => {}
        }
    }
    assert!(
        failures.is_empty(),
        "{} fuzz regressions fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
