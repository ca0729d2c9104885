//! The web viewer in a real browser: headless Chromium (Debian's `chromium`) driven over
//! the DevTools protocol against a live server. Without Chromium these tests fail, naming
//! the package to install (`.ci/run` installs it).
//!
//! `cargo test --test viewer -- --ignored --nocapture` also runs the dancer job (3000
//! vertices, 200 frames): it prints the page's load-to-first-frame time and frame rate and
//! writes the screenshots shown in the README (`docs/viewer-cylinder.png`,
//! `docs/viewer-dancer.png`).

#[path = "support/cdp.rs"]
mod cdp;
mod common;

use std::path::Path;
use std::time::Duration;

use cdp::{Browser, Tab};
use common::{ALICE, BOB, TestServer, client_with_key, wait_job, with_two_keys};
use reqwest::Client;
use rigidity::io::skinned::part_color;
use serde_json::{Value, json};

const LOAD: Duration = Duration::from_secs(60);

fn example(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("examples/cylinder")
        .join(name)
}

/// POSTs `body` as `content_type`; returns the JSON answer.
async fn post(client: &Client, url: String, content_type: &str, body: Vec<u8>) -> Value {
    let r = client
        .post(url)
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("POST");
    r.json().await.expect("a JSON answer")
}

/// Uploads the committed cylinder example and runs it to success; returns the job id.
async fn cylinder_job(client: &Client, base: &str) -> String {
    let read = |name| std::fs::read(example(name)).expect("the committed example");
    let mesh = post(
        client,
        format!("{base}/v1/meshes?name=cylinder"),
        "model/gltf-binary",
        read("mesh.glb"),
    )
    .await;
    let seq = post(
        client,
        format!("{base}/v1/sequences"),
        "application/json",
        read("sequence.json"),
    )
    .await;
    let params = json!({"mesh_id": mesh["id"], "sequence_id": seq["id"],
                        "params": {"clusters": 3, "window": 3, "seed": 1}});
    let job = post(
        client,
        format!("{base}/v1/jobs"),
        "application/json",
        params.to_string().into_bytes(),
    )
    .await;
    let id = job["id"].as_str().expect("job id").to_owned();
    let done = wait_job(
        client,
        base,
        &id,
        Duration::from_secs(120),
        common::is_final,
    )
    .await;
    assert_eq!(done["status"], "succeeded", "{done}");
    id
}

/// Asserts the tab logged no error and asked nothing of another origin.
fn assert_clean(tab: &Tab, base: &str) {
    let problems = tab.problems();
    assert!(problems.is_empty(), "the page logged: {problems:#?}");
    let foreign: Vec<String> = tab
        .requests()
        .into_iter()
        .filter(|u| !(u.starts_with(base) || u.starts_with("data:") || u.starts_with("blob:")))
        .collect();
    assert!(
        foreign.is_empty(),
        "requests off the server's origin: {foreign:?}"
    );
}

/// RGB to hue in degrees, saturation and value (all of `[0, 1]` but the hue).
fn hsv(rgb: [u8; 3]) -> (f64, f64, f64) {
    let [r, g, b] = rgb.map(|c| f64::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let hue = if d == 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    (hue, if max == 0.0 { 0.0 } else { d / max }, max)
}

/// Pixels of a PNG screenshot whose hue is that of `part`'s colour (lit or shaded).
fn pixels_of_part(png_bytes: &[u8], part: usize) -> usize {
    let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = decoder.read_info().expect("PNG header");
    let mut buf = vec![0; reader.output_buffer_size().expect("PNG size")];
    let info = reader.next_frame(&mut buf).expect("PNG frame");
    let channels = info.color_type.samples();
    let linear = part_color(part);
    let srgb = linear.map(|c| (c.powf(1.0 / 2.2) * 255.0).round() as u8);
    let (target, _, _) = hsv(srgb);
    buf[..info.buffer_size()]
        .chunks_exact(channels)
        .filter(|px| {
            let (h, s, v) = hsv([px[0], px[1], px[2]]);
            let dh = (h - target).abs();
            s > 0.3 && v > 0.15 && dh.min(360.0 - dh) < 12.0
        })
        .count()
}

async fn click(tab: &Tab, selector: &str) {
    tab.eval(&format!("document.querySelector('{selector}').click()"))
        .await;
}

/// Sets a form field's value and fires the events a user's input would.
async fn fill(tab: &Tab, selector: &str, value: &str) {
    tab.eval(&format!(
        "(() => {{ const e = document.querySelector('{selector}'); e.value = {value:?}; \
         e.dispatchEvent(new Event('input', {{bubbles: true}})); \
         e.dispatchEvent(new Event('change', {{bubbles: true}})); }})()"
    ))
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn home_and_job_pages_play_the_cylinder() {
    let s = TestServer::start(|_| {}).await;
    let job = cylinder_job(&s.client, &s.base).await;
    let browser = Browser::launch().await;
    let tab = browser.tab().await;

    // The home page lists the job, with its link.
    tab.goto(&s.url("/")).await;
    tab.wait_for(
        &format!("document.querySelector('a[href=\"/jobs/{job}\"]') !== null"),
        LOAD,
    )
    .await;
    assert_clean(&tab, &s.base);

    // The job page: the GLB loads and plays.
    tab.clear();
    tab.goto(&s.url(&format!("/jobs/{job}"))).await;
    tab.wait_for("window.viewer && window.viewer.loaded", LOAD)
        .await;
    assert_eq!(tab.eval("window.viewer.frames").await, json!(22));
    if tab.eval("window.viewer.playing").await != json!(true) {
        click(&tab, "#play").await;
    }
    let first = tab.eval("window.viewer.frame").await.as_u64().unwrap();
    tab.wait_for(
        &format!("window.viewer.playing && window.viewer.frame !== {first}"),
        Duration::from_secs(20),
    )
    .await;
    let shown: u64 = tab
        .eval("Number(document.querySelector('#frame-index').textContent)")
        .await
        .as_u64()
        .expect("#frame-index is a number");
    assert!(shown < 22, "frame index {shown}");

    // The canvas shows the parts in their colours (points hidden: outliers are red too).
    click(&tab, "#play").await;
    tab.wait_for("!window.viewer.playing", Duration::from_secs(5))
        .await;
    tab.eval("document.querySelector('#show-points').checked && document.querySelector('#show-points').click()")
        .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let png = tab.screenshot().await;
    let labels: Value = s.get_json(&format!("/v1/jobs/{job}/result")).await["labels"].clone();
    let mut parts: Vec<usize> = labels
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_u64().unwrap() as usize)
        .collect();
    parts.sort_unstable();
    parts.dedup();
    let coloured: Vec<(usize, usize)> = parts
        .iter()
        .map(|&k| (k, pixels_of_part(&png, k)))
        .collect();
    println!("pixels per part colour: {coloured:?}");
    assert!(
        coloured.iter().filter(|(_, n)| *n > 200).count() >= 2,
        "pixels per part colour: {coloured:?}"
    );

    // Scrubbing to frame 21 shows that frame's points: as many as were uploaded.
    tab.eval("document.querySelector('#show-points').checked || document.querySelector('#show-points').click()")
        .await;
    tab.eval("window.viewer.setFrame(21)").await;
    tab.wait_for("window.viewer.pointsFrame === 21", LOAD).await;
    let uploaded: Value =
        serde_json::from_slice(&std::fs::read(example("sequence.json")).unwrap()).unwrap();
    let expected = uploaded["frames"][21]["points"].as_array().unwrap().len();
    assert_eq!(tab.eval("window.viewer.pointsShown").await, json!(expected));
    assert_eq!(
        tab.eval("document.querySelector('#points-count').textContent.trim()")
            .await,
        json!(expected.to_string())
    );
    assert_eq!(
        tab.eval("document.querySelector('#frame-index').textContent.trim()")
            .await,
        json!("21")
    );
    assert_clean(&tab, &s.base);
    // The checks above can fail: the requests were seen, and so is a logged error.
    let requests = tab.requests();
    assert!(
        requests
            .iter()
            .any(|u| u.ends_with(&format!("/v1/jobs/{job}/skinned.glb"))),
        "{requests:?}"
    );
    assert!(
        requests.iter().any(|u| u.contains("/frames/21")),
        "{requests:?}"
    );
    tab.eval("console.error('probe')").await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(tab.problems().iter().any(|p| p.contains("probe")));
    drop(browser);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_submitted_through_the_page_succeeds() {
    let s = TestServer::start(|_| {}).await;
    let browser = Browser::launch().await;
    let tab = browser.tab().await;
    tab.goto(&s.url("/")).await;
    tab.wait_for("document.querySelector('#submit-form') !== null", LOAD)
        .await;
    tab.set_files("#mesh-file", &[&example("mesh.glb")]).await;
    tab.set_files("#sequence-file", &[&example("sequence.json")])
        .await;
    fill(&tab, "#clusters", "3").await;
    fill(&tab, "#window", "3").await;
    fill(&tab, "#seed", "1").await;
    click(&tab, "#submit").await;
    tab.wait_for("location.pathname.startsWith('/jobs/')", LOAD)
        .await;
    // The page watches the job to the end and then shows it.
    tab.wait_for(
        "window.viewer && window.viewer.loaded",
        Duration::from_secs(120),
    )
    .await;
    let path = tab.eval("location.pathname").await;
    let id = path
        .as_str()
        .unwrap()
        .trim_start_matches("/jobs/")
        .to_owned();
    let job = s.get_json(&format!("/v1/jobs/{id}")).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["params"]["clusters"], json!(3), "{job}");
    let meshes = s.get_json("/v1/meshes").await;
    let sequences = s.get_json("/v1/sequences").await;
    assert_eq!(meshes["items"].as_array().unwrap().len(), 1, "{meshes}");
    assert_eq!(
        sequences["items"].as_array().unwrap().len(),
        1,
        "{sequences}"
    );
    assert_eq!(sequences["items"][0]["frame_count"], json!(22));
    assert_eq!(meshes["items"][0]["id"], job["mesh_id"]);
    assert_clean(&tab, &s.base);
    drop(browser);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_keys_the_page_asks_for_one_and_shows_only_its_jobs() {
    let s = TestServer::start(with_two_keys).await;
    let alice = client_with_key(ALICE.1);
    let job = cylinder_job(&alice, &s.base).await;
    let browser = Browser::launch().await;
    let job_link = format!("document.querySelector('a[href=\"/jobs/{job}\"]') !== null");

    // No key: the page says one is needed and shows nothing.
    let tab = browser.tab().await;
    tab.goto(&s.url("/")).await;
    tab.wait_for(
        "(() => { const m = document.querySelector('#auth-message'); \
         return m !== null && m.offsetParent !== null && m.textContent.trim().length > 0; })()",
        LOAD,
    )
    .await;
    assert_eq!(tab.eval(&job_link).await, json!(false));
    // The 401s are the page asking; anything else logged would be a fault.
    let problems: Vec<String> = tab
        .problems()
        .into_iter()
        .filter(|p| !p.contains("401"))
        .collect();
    assert!(problems.is_empty(), "{problems:#?}");

    // Alice's key: her job appears, and the key never travels in a URL.
    fill(&tab, "#key-input", ALICE.1).await;
    tab.eval("document.querySelector('#key-form').requestSubmit()")
        .await;
    tab.wait_for(&job_link, LOAD).await;
    tab.goto(&s.url(&format!("/jobs/{job}"))).await;
    tab.wait_for("window.viewer && window.viewer.loaded", LOAD)
        .await;
    let leaked: Vec<String> = tab
        .requests()
        .into_iter()
        .filter(|u| u.contains(ALICE.1))
        .collect();
    assert!(leaked.is_empty(), "{leaked:?}");

    // Bob's key, in a tab of his own: none of Alice's jobs.
    let bob = browser.tab().await;
    bob.goto(&s.url("/")).await;
    bob.wait_for("document.querySelector('#key-form') !== null", LOAD)
        .await;
    fill(&bob, "#key-input", BOB.1).await;
    bob.eval("document.querySelector('#key-form').requestSubmit()")
        .await;
    bob.wait_for("document.body.dataset.jobsLoaded === '1'", LOAD)
        .await;
    assert_eq!(bob.eval(&job_link).await, json!(false));
    drop(browser);
    s.shutdown().await;
}

/// The dancer job (3000 vertices, 200 frames): load-to-first-frame time and frame rate in
/// headless Chromium, and the README's screenshots. Prints figures; asserts no timing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "minutes: run with --ignored to measure the viewer and refresh the screenshots"]
async fn dancer_timings_and_screenshots() {
    use rigidity::io::frames::{Sequence, write_sequence_json};
    use rigidity::io::skinned::write_mesh_glb;
    use rigidity::synth::{SynthOptions, dancer};

    let s = TestServer::start(|_| {}).await;
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs");
    let browser = Browser::launch().await;

    let cylinder = cylinder_job(&s.client, &s.base).await;
    let tab = browser.tab().await;
    tab.resize(1280, 1500).await; // the whole page: header, view, parts and charts
    tab.goto(&s.url(&format!("/jobs/{cylinder}"))).await;
    tab.wait_for("window.viewer && window.viewer.loaded", LOAD)
        .await;
    tab.eval("window.viewer.setFrame(14)").await;
    tab.wait_for("window.viewer.pointsFrame === 14", LOAD).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    std::fs::write(docs.join("viewer-cylinder.png"), tab.screenshot().await).unwrap();

    let data = dancer(&SynthOptions {
        seed: 1,
        points_per_frame: Some(1000),
        noise: 0.003,
        outliers: 0.1,
        ..SynthOptions::default()
    });
    let mesh: Value = s
        .post(
            "/v1/meshes?name=dancer",
            "model/gltf-binary",
            write_mesh_glb(&data.mesh),
        )
        .await
        .json()
        .await
        .unwrap();
    let seq: Value = s
        .post(
            "/v1/sequences",
            "application/json",
            write_sequence_json(&Sequence {
                name: Some("dancer".into()),
                frames: data.frames.clone(),
            }),
        )
        .await
        .json()
        .await
        .unwrap();
    let job: Value = s
        .post_json(
            "/v1/jobs",
            &json!({"mesh_id": mesh["id"], "sequence_id": seq["id"],
                    "params": {"clusters": 13, "window": 2, "seed": 1}}),
        )
        .await
        .json()
        .await
        .unwrap();
    let id = job["id"].as_str().unwrap().to_owned();
    let done = wait_job(
        &s.client,
        &s.base,
        &id,
        Duration::from_secs(900),
        common::is_final,
    )
    .await;
    assert_eq!(done["status"], "succeeded", "{done}");
    println!(
        "dancer: {} vertices, {} frames",
        data.mesh.vertices.len(),
        data.frames.len()
    );

    let tab = browser.tab().await;
    tab.resize(1280, 1500).await;
    tab.goto(&s.url(&format!("/jobs/{id}"))).await;
    tab.wait_for(
        "window.viewer && window.viewer.loaded",
        Duration::from_secs(120),
    )
    .await;
    let first = tab.eval("window.viewer.firstRenderMs").await;
    println!("page load to first rendered frame: {first} ms (from navigation start)");
    if tab.eval("window.viewer.playing").await != json!(true) {
        click(&tab, "#play").await;
    }
    let before = tab
        .eval("[window.viewer.renderedFrames, performance.now()]")
        .await;
    tokio::time::sleep(Duration::from_secs(5)).await;
    let after = tab
        .eval("[window.viewer.renderedFrames, performance.now()]")
        .await;
    let frames = after[0].as_f64().unwrap() - before[0].as_f64().unwrap();
    let ms = after[1].as_f64().unwrap() - before[1].as_f64().unwrap();
    println!(
        "playing: {:.1} rendered frames per second over {:.1} s",
        1000.0 * frames / ms,
        ms / 1000.0
    );
    click(&tab, "#play").await;
    tab.eval("window.viewer.setFrame(120)").await;
    tab.wait_for("window.viewer.pointsFrame === 120", LOAD)
        .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    std::fs::write(docs.join("viewer-dancer.png"), tab.screenshot().await).unwrap();
    assert_clean(&tab, &s.base);
    drop(browser);
    s.shutdown().await;
}
