//! A corpus of hostile and broken requests (issue 5): each gets the right 4xx with an
//! RFC 9457 problem+json body (`type`, `title`, `status`, `detail`, and `errors` naming the
//! field, frame or accessor where there is one), and the server is healthy afterwards:
//! `/healthz` answers and a normal job still succeeds.
//!
//! One table, one row per request. Bodies are made here from the synthetic cylinder's GLB
//! (`write_mesh_glb`), cut, bit-flipped or edited; no fixture files.

mod common;

use std::time::Duration;

use base64::Engine;
use common::*;
use reqwest::{Client, Method};
use rigidity::geometry::{Frame, Vec3};
use rigidity::io::skinned::write_mesh_glb;
use serde_json::{Value, json};

/// Caps of the server under test, small enough to cross cheaply.
const MAX_MESH_BYTES: usize = 512 * 1024;
const MAX_FRAME_BYTES: usize = 256 * 1024;
const MAX_POINTS: usize = 5000;
const MAX_FRAMES: usize = 5;
const MAX_VERTICES: usize = 4000;

/// Who sends a request.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Who {
    /// The key that owns the fixtures.
    Alice,
    /// Another valid key.
    Bob,
    /// No `Authorization` header.
    Nobody,
    /// A bearer token that is no key.
    WrongKey,
    /// Alice's secret under another scheme.
    Basic,
}

/// One hostile request and the answer it must get.
struct Case {
    name: String,
    who: Who,
    method: Method,
    path: String,
    content_type: Option<String>,
    body: Vec<u8>,
    status: u16,
    /// A substring of some `errors[].location`.
    location: Option<String>,
    /// The `limit` member.
    limit: Option<&'static str>,
    /// Extra request headers.
    headers: Vec<(&'static str, String)>,
}

fn case(
    name: &str,
    method: Method,
    path: &str,
    ct: Option<&str>,
    body: Vec<u8>,
    status: u16,
) -> Case {
    Case {
        name: name.to_string(),
        who: Who::Alice,
        method,
        path: path.to_string(),
        content_type: ct.map(str::to_string),
        body,
        status,
        location: None,
        limit: None,
        headers: Vec::new(),
    }
}

fn post(name: &str, path: &str, ct: &str, body: Vec<u8>, status: u16) -> Case {
    case(name, Method::POST, path, Some(ct), body, status)
}

fn get(name: &str, path: &str, status: u16) -> Case {
    case(name, Method::GET, path, None, Vec::new(), status)
}

impl Case {
    fn at(mut self, location: &str) -> Self {
        self.location = Some(location.to_string());
        self
    }
    fn limit(mut self, limit: &'static str) -> Self {
        self.limit = Some(limit);
        self
    }
    fn by(mut self, who: Who) -> Self {
        self.who = who;
        self
    }
    fn header(mut self, name: &'static str, value: String) -> Self {
        self.headers.push((name, value));
        self
    }
}

/// The GLB's JSON chunk and BIN chunk.
fn split_glb(glb: &[u8]) -> (Value, Vec<u8>) {
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let json: Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let bin_start = 20 + json_len + 8;
    (json, glb[bin_start..].to_vec())
}

/// A GLB of a JSON chunk and a BIN chunk.
fn join_glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(json).unwrap();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

/// Index of the first primitive's POSITION accessor.
fn position_accessor(json: &Value) -> usize {
    json["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .unwrap() as usize
}

/// The GLB with its JSON edited.
fn edit_glb(glb: &[u8], edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let (mut json, bin) = split_glb(glb);
    edit(&mut json);
    join_glb(&json, &bin)
}

/// The GLB with the first coordinate of the first vertex replaced by `value`.
fn poison_first_vertex(glb: &[u8], value: f32) -> Vec<u8> {
    let (json, mut bin) = split_glb(glb);
    let acc = &json["accessors"][position_accessor(&json)];
    let view = &json["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
    let at = view["byteOffset"].as_u64().unwrap_or(0) + acc["byteOffset"].as_u64().unwrap_or(0);
    let at = at as usize;
    bin[at..at + 4].copy_from_slice(&value.to_le_bytes());
    join_glb(&json, &bin)
}

/// The GLB with `flips` bits flipped in its header and JSON chunk (xorshift, fixed seed).
fn bit_flipped(glb: &[u8], seed: u64, flips: usize) -> Vec<u8> {
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let region = 20 + json_len;
    let mut out = glb.to_vec();
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    for _ in 0..flips {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let bit = (x % (region as u64 * 8)) as usize;
        out[bit / 8] ^= 1 << (bit % 8);
    }
    out
}

/// A glTF JSON document (embedded buffer) of one triangle whose indices are `indices`.
fn gltf_json_triangle(indices: [u16; 3]) -> Vec<u8> {
    let mut bin = Vec::new();
    for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0]] {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in indices {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin.extend_from_slice(&[0, 0]);
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&bin)
    );
    serde_json::to_vec(&json!({
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": bin.len(), "uri": uri}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 6}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0]},
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0
    }))
    .unwrap()
}

/// Raw little-endian f32 x, y, z.
fn raw_f32(points: &[[f32; 3]]) -> Vec<u8> {
    points
        .iter()
        .flatten()
        .flat_map(|c| c.to_le_bytes())
        .collect()
}

/// A JSON frame of `n` points.
fn frame_of(n: usize, time: f64) -> Value {
    let points: Vec<[f64; 3]> = (0..n).map(|i| [i as f64 * 1e-3, 0.0, 1.0]).collect();
    json!({"time": time, "points": points})
}

/// Ids and bodies the corpus refers to.
struct Fixtures {
    glb: Vec<u8>,
    mesh: String,
    seq: String,
    full_seq: String,
    job: String,
    bob_mesh: String,
}

const UUID: &str = "0b9d6c52-5c1e-4d0e-9a43-52c8e3b7a1f0";

fn corpus(f: &Fixtures) -> Vec<Case> {
    use Method as M;
    let glb = &f.glb;
    let gltf_bin = "model/gltf-binary";
    let gltf_json = "model/gltf+json";
    let js = "application/json";
    let frames = format!("/v1/sequences/{}/frames", f.seq);
    let job = |params: Value| {
        serde_json::to_vec(&json!({"mesh_id": f.mesh, "sequence_id": f.seq, "params": params}))
            .unwrap()
    };
    let big_mesh = {
        // Four cylinders side by side: more vertices than MAX_VERTICES.
        let mut m = rigidity::synth::cylinder(&Default::default()).mesh;
        let base = m.clone();
        for k in 1..4 {
            let offset = m.vertices.len() as u32;
            m.vertices.extend(
                base.vertices
                    .iter()
                    .map(|v| v + Vec3::new(3.0 * k as f64, 0.0, 0.0)),
            );
            m.triangles
                .extend(base.triangles.iter().map(|t| t.map(|i| i + offset)));
        }
        write_mesh_glb(&m)
    };
    let ply_bomb = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n\
        property float x\nproperty float y\nproperty float z\nend_header\n\
        \0\0\0\0\0\0\0\0\0\0\0\0"
        .to_vec();
    let ply_garbage =
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
        property float z\nend_header\n1 2 3\nfoo bar baz\n"
            .to_vec();
    let multipart = |boundary: &str, body: &str| {
        (
            format!("multipart/form-data; boundary={boundary}"),
            body.replace('\n', "\r\n").into_bytes(),
        )
    };
    let (mp_broken_ct, mp_broken) = multipart(
        "XYZ",
        "--XYZ\nContent-Disposition: form-data; name=\"f\"\n\nply\n--XY",
    );
    let (mp_not_ply_ct, mp_not_ply) = multipart(
        "XYZ",
        "--XYZ\nContent-Disposition: form-data; name=\"f0\"\nContent-Type: application/x-ply\n\nnot a ply file\n--XYZ--\n",
    );
    vec![
        // --- Meshes: truncated, bit-flipped and edited GLBs, glTF JSON --------------
        post("empty mesh body", "/v1/meshes", gltf_bin, vec![], 422).at("body"),
        post("GLB cut after the magic", "/v1/meshes", gltf_bin, glb[..4].to_vec(), 422),
        post("GLB cut after the header", "/v1/meshes", gltf_bin, glb[..12].to_vec(), 422),
        post("GLB cut inside the JSON chunk", "/v1/meshes", gltf_bin, glb[..100].to_vec(), 422),
        post("GLB cut in half", "/v1/meshes", gltf_bin, glb[..glb.len() / 2].to_vec(), 422),
        post("GLB missing its last byte", "/v1/meshes", gltf_bin, glb[..glb.len() - 1].to_vec(), 422),
        post("GLB bit-flipped, seed 1", "/v1/meshes", gltf_bin, bit_flipped(glb, 1, 16), 422),
        post("GLB bit-flipped, seed 2", "/v1/meshes", gltf_bin, bit_flipped(glb, 2, 16), 422),
        post("GLB bit-flipped, seed 3", "/v1/meshes", gltf_bin, bit_flipped(glb, 3, 16), 422),
        post("GLB bit-flipped, seed 4", "/v1/meshes", gltf_bin, bit_flipped(glb, 4, 16), 422),
        post("POSITION accessor claims 10^9 vertices", "/v1/meshes", gltf_bin,
            edit_glb(glb, |j| { let p = position_accessor(j); j["accessors"][p]["count"] = json!(1_000_000_000u64); }), 422)
            .at("POSITION").limit("max_vertices"),
        post("POSITION accessor shrunk: indices out of range", "/v1/meshes", gltf_bin,
            edit_glb(glb, |j| { let p = position_accessor(j); j["accessors"][p]["count"] = json!(3); }), 422)
            .at("indices"),
        post("accessor names a missing bufferView", "/v1/meshes", gltf_bin,
            edit_glb(glb, |j| { let p = position_accessor(j); j["accessors"][p]["bufferView"] = json!(99); }), 422),
        post("NaN in a binary position", "/v1/meshes", gltf_bin, poison_first_vertex(glb, f32::NAN), 422).at("POSITION"),
        post("Inf in a binary position", "/v1/meshes", gltf_bin, poison_first_vertex(glb, f32::INFINITY), 422).at("POSITION"),
        post("glTF JSON with an out-of-range index", "/v1/meshes", gltf_json, gltf_json_triangle([0, 1, 7]), 422).at("indices"),
        post("glTF JSON that is not JSON", "/v1/meshes", gltf_json, b"{\"asset\":".to_vec(), 422),
        post("mesh with more vertices than the cap", "/v1/meshes", gltf_bin, big_mesh, 422).limit("max_vertices"),
        post("mesh body over its route limit", "/v1/meshes", gltf_bin, vec![0u8; MAX_MESH_BYTES + 1], 413).limit("max_mesh_bytes"),
        // --- Content types on every upload route ------------------------------------
        post("mesh as text/plain", "/v1/meshes", "text/plain", glb.clone(), 415),
        post("mesh as JSON", "/v1/meshes", js, b"{}".to_vec(), 415),
        case("mesh without a content type", M::POST, "/v1/meshes", None, glb.clone(), 415),
        post("sequence as CSV", "/v1/sequences", "text/csv", b"0,0,0".to_vec(), 415),
        post("sequence as GLB", "/v1/sequences", gltf_bin, glb.clone(), 415),
        post("frame as text/plain", &frames, "text/plain", b"0 0 0".to_vec(), 415),
        post("frame as GLB", &frames, gltf_bin, glb.clone(), 415),
        post("job as text/plain", "/v1/jobs", "text/plain", b"{}".to_vec(), 415),
        case("job without a content type", M::POST, "/v1/jobs", None, b"{}".to_vec(), 415),
        // --- Sequences and frames: NaN/Inf, empty, wrong types, bombs, caps ----------
        post("empty sequence body", "/v1/sequences", js, vec![], 400),
        post("sequence JSON cut short", "/v1/sequences", js, b"{\"frames\": [{\"points\": [[0,".to_vec(), 400),
        post("1e999 in a sequence frame", "/v1/sequences", js,
            br#"{"frames": [{"points": [[0, 0, 0]]}, {"points": [[1e999, 0, 0]]}]}"#.to_vec(), 422).at("frame"),
        post("a frame with no points", "/v1/sequences", js, br#"{"frames": [{"points": []}]}"#.to_vec(), 422).at("frame 0"),
        post("points as an object", "/v1/sequences", js, br#"{"frames": [{"points": {"x": 1}}]}"#.to_vec(), 422).at("frame 0"),
        post("frames as a string", "/v1/sequences", js, br#"{"frames": "all of them"}"#.to_vec(), 422),
        post("a point with two coordinates", "/v1/sequences", js, br#"{"frames": [{"points": [[0, 0]]}]}"#.to_vec(), 422).at("frame 0"),
        post("more frames than the cap", "/v1/sequences", js,
            serde_json::to_vec(&json!({"frames": (0..=MAX_FRAMES).map(|i| frame_of(1, i as f64)).collect::<Vec<_>>()})).unwrap(), 422)
            .limit("max_frames"),
        post("malformed multipart", "/v1/sequences", &mp_broken_ct, mp_broken, 400),
        post("multipart without a boundary", "/v1/sequences", "multipart/form-data", b"--x\r\n".to_vec(), 400),
        post("multipart part that is no PLY", "/v1/sequences", &mp_not_ply_ct, mp_not_ply, 422).at("frame 0"),
        post("empty frame body", &frames, js, vec![], 400),
        post("1e999 in a frame", &frames, js, br#"{"points": [[1e999, 0, 0]]}"#.to_vec(), 422).at("frame"),
        post("empty JSON frame", &frames, js, br#"{"points": []}"#.to_vec(), 422).at("frame"),
        post("time as a string", &frames, js, br#"{"time": "now", "points": [[0, 0, 0]]}"#.to_vec(), 422).at("time"),
        post("NaN in a raw f32 frame", &frames, "application/octet-stream", raw_f32(&[[f32::NAN, 0.0, 0.0]]), 422).at("frame"),
        post("raw f32 frame of 7 bytes", &frames, "application/octet-stream", vec![0u8; 7], 422).at("frame"),
        post("empty raw frame", &frames, "application/octet-stream", vec![], 422).at("frame"),
        post("PLY announcing 10^9 vertices", &frames, "application/x-ply", ply_bomb, 422).at("frame"),
        post("PLY with words for numbers", &frames, "application/x-ply", ply_garbage, 422).at("frame"),
        post("frame with more points than the cap", &frames, js,
            serde_json::to_vec(&frame_of(MAX_POINTS + 1, 50.0)).unwrap(), 422).limit("max_points_per_frame"),
        post("raw frame with more points than the cap", &frames, "application/octet-stream",
            raw_f32(&vec![[0.5f32, 0.5, 0.5]; MAX_POINTS + 1]), 422).limit("max_points_per_frame"),
        post("frame body over its route limit", &frames, "application/octet-stream", vec![0u8; MAX_FRAME_BYTES + 4], 413)
            .limit("max_frame_bytes"),
        post("appending past the frame cap", &format!("/v1/sequences/{}/frames", f.full_seq), js,
            serde_json::to_vec(&frame_of(3, 99.0)).unwrap(), 422).limit("max_frames"),
        post("NaN as ?time= of a raw frame", &format!("{frames}?time=NaN"), "application/octet-stream",
            raw_f32(&[[0.0, 0.0, 0.0]]), 422).at("time"),
        // --- Jobs: wrong types, huge, negative and zero parameters ------------------
        post("empty job body", "/v1/jobs", js, vec![], 400),
        post("job JSON cut short", "/v1/jobs", js, b"{\"mesh_id\": ".to_vec(), 400),
        post("job body is an array", "/v1/jobs", js, b"[1, 2]".to_vec(), 422).at("body"),
        post("mesh_id as a number", "/v1/jobs", js, serde_json::to_vec(&json!({"mesh_id": 7, "sequence_id": f.seq})).unwrap(), 422).at("mesh_id"),
        post("clusters as a string", "/v1/jobs", js, job(json!({"clusters": "three"})), 422).at("params.clusters"),
        post("clusters 1e20", "/v1/jobs", js, br#"{"mesh_id": "m", "sequence_id": "s", "params": {"clusters": 1e20}}"#.to_vec(), 422).at("params.clusters"),
        post("clusters past u64", "/v1/jobs", js, br#"{"mesh_id": "m", "sequence_id": "s", "params": {"clusters": 100000000000000000000000}}"#.to_vec(), 422).at("params.clusters"),
        post("clusters over the cap", "/v1/jobs", js, job(json!({"clusters": 65})), 422).at("params.clusters").limit("max_clusters"),
        post("clusters 0", "/v1/jobs", js, job(json!({"clusters": 0})), 422).at("params.clusters"),
        post("seed -1", "/v1/jobs", js, job(json!({"seed": -1})), 422).at("params.seed"),
        post("window 0", "/v1/jobs", js, job(json!({"window": 0})), 422).at("params.window"),
        post("window over the cap", "/v1/jobs", js, job(json!({"window": 11})), 422).at("params.window").limit("max_window"),
        post("restarts over the cap", "/v1/jobs", js, job(json!({"restarts": 9})), 422).at("params.restarts").limit("max_restarts"),
        post("restarts 0", "/v1/jobs", js, job(json!({"restarts": 0})), 422).at("params.restarts"),
        post("max_iterations over the cap", "/v1/jobs", js, job(json!({"max_iterations": 1_000_000})), 422)
            .at("params.max_iterations").limit("max_iterations"),
        post("tolerance -1", "/v1/jobs", js, job(json!({"tolerance": -1.0})), 422).at("params.tolerance"),
        post("outlier_rate 0", "/v1/jobs", js, job(json!({"outlier_rate": 0.0})), 422).at("params.outlier_rate"),
        post("frame_step 0", "/v1/jobs", js, job(json!({"frame_step": 0})), 422).at("params.frame_step"),
        post("shared_variance as a string", "/v1/jobs", js, job(json!({"shared_variance": "yes"})), 422).at("params.shared_variance"),
        post("params as an array", "/v1/jobs", js, serde_json::to_vec(&json!({"mesh_id": f.mesh, "sequence_id": f.seq, "params": [3]})).unwrap(), 422).at("params"),
        post("job body over its route limit", "/v1/jobs", js, vec![b' '; 64 * 1024 + 1], 413).limit("max_job_bytes"),
        // --- Unknown ids, routes and methods -----------------------------------------
        get("unknown mesh (UUID)", &format!("/v1/meshes/{UUID}"), 404),
        get("mesh id of invalid UTF-8", "/v1/meshes/%00%ff..%2F..", 400),
        get("unknown mesh (garbage)", "/v1/meshes/not%20an%20id%3B%20DROP%20TABLE%20meshes", 404),
        get("unknown sequence", &format!("/v1/sequences/{UUID}"), 404),
        get("unknown job result", &format!("/v1/jobs/{UUID}/result"), 404),
        get("job frame index not a number", &format!("/v1/jobs/{}/frames/-1", f.job), 400),
        get("job frame index past u32", &format!("/v1/jobs/{}/frames/99999999999", f.job), 400),
        post("append to an unknown sequence", &format!("/v1/sequences/{UUID}/frames"), js, serde_json::to_vec(&frame_of(1, 0.0)).unwrap(), 404),
        case("delete an unknown mesh", M::DELETE, &format!("/v1/meshes/{UUID}"), None, vec![], 404),
        post("cancel an unknown job", &format!("/v1/jobs/{UUID}/cancel"), js, vec![], 404),
        post("job on an unknown mesh", "/v1/jobs", js,
            serde_json::to_vec(&json!({"mesh_id": UUID, "sequence_id": f.seq})).unwrap(), 422).at("mesh_id"),
        get("unknown route", "/v1/nothing/here", 404),
        get("path traversal as a route", "/v1/meshes/../../etc/passwd", 404),
        case("wrong method on meshes", M::PUT, "/v1/meshes", Some(js), b"{}".to_vec(), 405),
        case("wrong method on a job", M::DELETE, &format!("/v1/jobs/{}", f.job), None, vec![], 405),
        get("page_size 0", "/v1/jobs?page_size=0", 422).at("page_size"),
        get("page_size 10^6", "/v1/meshes?page_size=1000000", 422).at("page_size"),
        get("page_token garbage", "/v1/sequences?page_token=..%2F..", 422).at("page_token"),
        get("unknown status filter", "/v1/jobs?status=exploded", 400),
        // --- Names --------------------------------------------------------------------
        post("over-long name", &format!("/v1/meshes?name={}", "n".repeat(201)), gltf_bin, glb.clone(), 422)
            .at("name").limit("max_name_chars"),
        post("name with a NUL", "/v1/meshes?name=a%00b", gltf_bin, glb.clone(), 422).at("name"),
        post("name with a newline in a sequence", "/v1/sequences", js,
            br#"{"name": "x\ny", "frames": []}"#.to_vec(), 422).at("name"),
        post("over-long sequence name", "/v1/sequences", js,
            serde_json::to_vec(&json!({"name": "é".repeat(201), "frames": []})).unwrap(), 422).at("name"),
        // --- Access control -----------------------------------------------------------
        get("no Authorization", "/v1/meshes", 401).by(Who::Nobody),
        get("a wrong key", "/v1/jobs", 401).by(Who::WrongKey),
        get("the right secret under Basic", "/v1/sequences", 401).by(Who::Basic),
        post("upload without a key", "/v1/meshes", gltf_bin, glb.clone(), 401).by(Who::Nobody),
        get("another key's mesh", &format!("/v1/meshes/{}", f.mesh), 404).by(Who::Bob),
        get("another key's sequence", &format!("/v1/sequences/{}", f.seq), 404).by(Who::Bob),
        get("another key's job", &format!("/v1/jobs/{}", f.job), 404).by(Who::Bob),
        get("another key's result", &format!("/v1/jobs/{}/skinned.glb", f.job), 404).by(Who::Bob),
        case("deleting another key's mesh", M::DELETE, &format!("/v1/meshes/{}", f.mesh), None, vec![], 404).by(Who::Bob),
        post("appending to another key's sequence", &frames, js, serde_json::to_vec(&frame_of(1, 40.0)).unwrap(), 404).by(Who::Bob),
        post("a job on another key's mesh", "/v1/jobs", js,
            serde_json::to_vec(&json!({"mesh_id": f.mesh, "sequence_id": f.seq})).unwrap(), 422).at("mesh_id").by(Who::Bob),
        post("a job mixing own mesh and another key's sequence", "/v1/jobs", js,
            serde_json::to_vec(&json!({"mesh_id": f.bob_mesh, "sequence_id": f.seq})).unwrap(), 422).at("sequence_id").by(Who::Bob),
        post("over-long Idempotency-Key", "/v1/jobs", js, job(json!({})), 422)
            .at("Idempotency-Key")
            .header("idempotency-key", "k".repeat(300)),
    ]
}

async fn send(s: &TestServer, c: &Case) -> reqwest::Response {
    let mut r = Client::new().request(c.method.clone(), s.url(&c.path));
    r = match c.who {
        Who::Alice => r.bearer_auth(ALICE.1),
        Who::Bob => r.bearer_auth(BOB.1),
        Who::Nobody => r,
        Who::WrongKey => r.bearer_auth("forged-secret-0000000000"),
        Who::Basic => r.header("authorization", format!("Basic {}", ALICE.1)),
    };
    if let Some(ct) = &c.content_type {
        r = r.header("content-type", ct);
    }
    for (name, value) in &c.headers {
        r = r.header(*name, value);
    }
    r.body(c.body.clone())
        .send()
        .await
        .expect("the server answers")
}

/// Checks one answer; returns a description of what is wrong, if anything.
async fn check(s: &TestServer, c: &Case) -> Option<String> {
    let r = send(s, c).await;
    let status = r.status().as_u16();
    let ct = content_type(&r);
    let challenge = r.headers().get("www-authenticate").cloned();
    let text = r.text().await.unwrap_or_default();
    let name = &c.name;
    if std::env::var_os("HOSTILE_VERBOSE").is_some() {
        eprintln!("{status} {name}: {text:.300}");
    }
    let p: Value = match serde_json::from_str(&text) {
        Ok(p) => p,
        Err(_) => return Some(format!("{name}: {status} {ct} is not JSON: {text:.200}")),
    };
    let mut wrong = Vec::new();
    if status != c.status {
        wrong.push(format!("status {status}, want {}", c.status));
    }
    if ct != "application/problem+json" {
        wrong.push(format!("content type `{ct}`"));
    }
    if p["status"] != status {
        wrong.push("`status` member differs".into());
    }
    for field in ["type", "title", "detail"] {
        if !p[field].is_string() {
            wrong.push(format!("no `{field}`"));
        }
    }
    if let Some(want) = &c.location {
        let locations = error_locations(&p);
        if !locations.iter().any(|l| l.contains(want.as_str())) {
            wrong.push(format!("errors {locations:?} name no `{want}`"));
        }
    }
    if let Some(limit) = c.limit {
        if p["limit"] != limit || !p["value"].is_u64() {
            wrong.push(format!("limit member is not `{limit}`"));
        }
        let detail = p["detail"].as_str().unwrap_or_default();
        if !p["value"]
            .as_u64()
            .is_some_and(|v| detail.contains(&v.to_string()))
        {
            wrong.push("the detail does not state the cap".into());
        }
    }
    if status == 401
        && challenge.is_none_or(|v| {
            !v.to_str()
                .unwrap_or("")
                .starts_with("Bearer realm=\"rigidity\"")
        })
    {
        wrong.push("401 without the Bearer challenge".into());
    }
    if status >= 500 {
        wrong.push("a 5xx".into());
    }
    (!wrong.is_empty()).then(|| format!("{name}: {} — {p}", wrong.join("; ")))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_requests_get_problem_json_and_the_server_survives() {
    let s = TestServer::start(|c| {
        with_two_keys(c);
        c.body_limits.mesh = MAX_MESH_BYTES;
        c.body_limits.frame = MAX_FRAME_BYTES;
        c.limits.max_points_per_frame = MAX_POINTS;
        c.limits.max_frames = MAX_FRAMES;
        c.limits.max_vertices = MAX_VERTICES;
    })
    .await;
    let alice = client_with_key(ALICE.1);
    let bob = client_with_key(BOB.1);
    let b = s.base.as_str();
    let data = cylinder_data(Some(3));
    let mesh = upload_mesh(&alice, b, &data).await;
    let seq = upload_sequence(&alice, b, &data.frames).await;
    let full: Vec<Frame> = (0..MAX_FRAMES)
        .map(|i| Frame {
            time: i as f64,
            points: data.frames[0].points[..10].to_vec(),
        })
        .collect();
    let full_seq = upload_sequence(&alice, b, &full).await;
    let job = submit(&alice, b, &mesh, &seq, quick_params()).await;
    let job = job["id"].as_str().unwrap().to_string();
    let bob_mesh = upload_mesh(&bob, b, &data).await;
    let fixtures = Fixtures {
        glb: write_mesh_glb(&data.mesh),
        mesh: mesh.clone(),
        seq: seq.clone(),
        full_seq,
        job: job.clone(),
        bob_mesh,
    };
    let cases = corpus(&fixtures);
    assert!(cases.len() >= 40, "only {} cases", cases.len());

    let mut failures = Vec::new();
    for c in &cases {
        if let Some(f) = check(&s, c).await {
            failures.push(f);
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} hostile requests were answered wrongly:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );

    // Path traversal in a name: stored as plain text, returned verbatim, nothing on disk.
    let dir = s.db_path.parent().unwrap().to_path_buf();
    let listing = |d: &std::path::Path| {
        let mut v: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let before = listing(&dir);
    for name in ["../../etc/passwd", "..\\..\\boot.ini", "/tmp/x;rm -rf ~"] {
        let r = alice
            .post(s.url("/v1/meshes"))
            .query(&[("name", name)])
            .header("content-type", "model/gltf-binary")
            .body(fixtures.glb.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 201, "{name}");
        let m: Value = r.json().await.unwrap();
        assert_eq!(m["name"], name);
        let got: Value =
            json_of(alice.get(s.url(&format!("/v1/meshes/{}", m["id"].as_str().unwrap())))).await;
        assert_eq!(got["name"], name);
        let r = alice
            .post(s.url("/v1/sequences"))
            .json(&json!({"name": name, "frames": []}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 201, "{name}");
        assert_eq!(r.json::<Value>().await.unwrap()["name"], name);
    }
    let after: Vec<_> = listing(&dir)
        .into_iter()
        .filter(|n| !n.to_string_lossy().starts_with("test.sqlite3"))
        .collect();
    let before: Vec<_> = before
        .into_iter()
        .filter(|n| !n.to_string_lossy().starts_with("test.sqlite3"))
        .collect();
    assert_eq!(after, before, "a name created something on disk");
    assert!(!std::path::Path::new("/etc/passwd.glb").exists());

    // Still healthy: health answers and a normal job runs to success.
    assert_eq!(s.get("/healthz").await.status().as_u16(), 200);
    assert_eq!(s.get("/readyz").await.status().as_u16(), 200);
    let first = wait_job(&alice, b, &job, Duration::from_secs(60), is_final).await;
    assert_eq!(first["status"], "succeeded", "{first}");
    let again = submit(&alice, b, &mesh, &seq, quick_params()).await;
    let again = wait_job(
        &alice,
        b,
        again["id"].as_str().unwrap(),
        Duration::from_secs(60),
        is_final,
    )
    .await;
    assert_eq!(again["status"], "succeeded", "{again}");
    let metrics = s
        .client
        .get(s.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        !metrics.contains("status=\"500\""),
        "a 500 was answered: {metrics}"
    );
    s.shutdown().await;
}
