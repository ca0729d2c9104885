//! A small Chrome DevTools Protocol client for the browser tests: it starts the system's
//! headless Chromium (Debian's `chromium`; `CHROMIUM` overrides the path), opens tabs, and
//! sends commands over the browser's WebSocket with flattened sessions. It records every
//! console message, uncaught exception, log entry and request of each tab, so a test can
//! check that a page logged no error and asked no other origin for anything.

#![allow(dead_code)]

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::{mpsc, oneshot};
use tokio_tungstenite::tungstenite::Message;

type Pending = Arc<Mutex<HashMap<u64, oneshot::Sender<Value>>>>;
type Events = Arc<Mutex<Vec<Value>>>;

/// A headless Chromium and its DevTools connection.
pub struct Browser {
    child: Child,
    out: mpsc::UnboundedSender<String>,
    pending: Pending,
    events: Events,
    next: Arc<Mutex<u64>>,
    _profile: tempfile::TempDir,
}

/// One tab, attached as a flattened session.
pub struct Tab {
    browser_out: mpsc::UnboundedSender<String>,
    pending: Pending,
    events: Events,
    next: Arc<Mutex<u64>>,
    session: String,
}

/// The browser binary: `$CHROMIUM`, else the first of the usual names on `PATH`.
fn chromium_path() -> String {
    if let Ok(p) = std::env::var("CHROMIUM") {
        return p;
    }
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {name}")])
            .output()
            .is_ok_and(|o| o.status.success());
        if found {
            return name.to_owned();
        }
    }
    panic!(
        "no Chromium found: install Debian's `chromium` package (`apt-get install chromium`; \
         .ci/run does) or set CHROMIUM to its path"
    );
}

impl Browser {
    /// Starts headless Chromium with WebGL on SwiftShader (no GPU here) and connects to it.
    pub async fn launch() -> Self {
        let profile = tempfile::tempdir().expect("profile dir");
        let mut child = Command::new(chromium_path())
            .args([
                "--headless=new",
                "--no-sandbox",
                "--remote-debugging-port=0",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-extensions",
                "--disable-default-apps",
                "--mute-audio",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                "--window-size=1280,800",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start chromium");
        // Chromium prints its DevTools endpoint on stderr; the rest of stderr is drained.
        let stderr = child.stderr.take().expect("stderr");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(url) = line.strip_prefix("DevTools listening on ")
                    && let Some(tx) = tx.take()
                {
                    let _ = tx.send(url.trim().to_owned());
                }
            }
        });
        let url = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("chromium printed its DevTools endpoint within 30 s");
        let (ws, _) = tokio_tungstenite::connect_async(url.as_str())
            .await
            .expect("connect to DevTools");
        let (mut sink, mut stream) = ws.split();
        let (out, mut out_rx) = mpsc::unbounded_channel::<String>();
        tokio::spawn(async move {
            while let Some(text) = out_rx.recv().await {
                if sink.send(Message::text(text)).await.is_err() {
                    break;
                }
            }
        });
        let pending: Pending = Arc::default();
        let events: Events = Arc::default();
        let (p, e) = (pending.clone(), events.clone());
        tokio::spawn(async move {
            while let Some(Ok(msg)) = stream.next().await {
                let Message::Text(text) = msg else { continue };
                let Ok(v) = serde_json::from_str::<Value>(&text) else {
                    continue;
                };
                match v.get("id").and_then(Value::as_u64) {
                    Some(id) => {
                        if let Some(tx) = p.lock().unwrap().remove(&id) {
                            let _ = tx.send(v);
                        }
                    }
                    None => e.lock().unwrap().push(v),
                }
            }
        });
        Self {
            child,
            out,
            pending,
            events,
            next: Arc::new(Mutex::new(1)),
            _profile: profile,
        }
    }

    /// Sends `method` to the browser itself.
    pub async fn call(&self, method: &str, params: Value) -> Value {
        send(&self.out, &self.pending, &self.next, None, method, params).await
    }

    /// A new tab (its own `sessionStorage`), with the domains the tests listen to enabled.
    pub async fn tab(&self) -> Tab {
        let target = self
            .call("Target.createTarget", json!({"url": "about:blank"}))
            .await;
        let target_id = target["targetId"].as_str().expect("targetId").to_owned();
        let attached = self
            .call(
                "Target.attachToTarget",
                json!({"targetId": target_id, "flatten": true}),
            )
            .await;
        let tab = Tab {
            browser_out: self.out.clone(),
            pending: self.pending.clone(),
            events: self.events.clone(),
            next: self.next.clone(),
            session: attached["sessionId"]
                .as_str()
                .expect("sessionId")
                .to_owned(),
        };
        for domain in ["Page", "Runtime", "Network", "Log", "DOM"] {
            tab.call(&format!("{domain}.enable"), json!({})).await;
        }
        tab.resize(1280, 800).await;
        tab
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn send(
    out: &mpsc::UnboundedSender<String>,
    pending: &Pending,
    next: &Arc<Mutex<u64>>,
    session: Option<&str>,
    method: &str,
    params: Value,
) -> Value {
    let id = {
        let mut n = next.lock().unwrap();
        *n += 1;
        *n
    };
    let (tx, rx) = oneshot::channel();
    pending.lock().unwrap().insert(id, tx);
    let mut msg = json!({"id": id, "method": method, "params": params});
    if let Some(s) = session {
        msg["sessionId"] = json!(s);
    }
    out.send(msg.to_string()).expect("DevTools connection open");
    let reply = tokio::time::timeout(Duration::from_secs(60), rx)
        .await
        .unwrap_or_else(|_| panic!("{method}: no answer in 60 s"))
        .expect("DevTools answered");
    if let Some(err) = reply.get("error") {
        panic!("{method} failed: {err}");
    }
    reply["result"].clone()
}

impl Tab {
    /// Sends `method` to this tab.
    pub async fn call(&self, method: &str, params: Value) -> Value {
        send(
            &self.browser_out,
            &self.pending,
            &self.next,
            Some(&self.session),
            method,
            params,
        )
        .await
    }

    /// Sets the viewport to `width` × `height` CSS pixels.
    pub async fn resize(&self, width: u32, height: u32) {
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": 1, "mobile": false}),
        )
        .await;
    }

    /// Loads `url` and waits for its `load` event.
    pub async fn goto(&self, url: &str) {
        self.call("Page.navigate", json!({"url": url})).await;
        self.wait_for(
            "document.readyState === 'complete'",
            Duration::from_secs(30),
        )
        .await;
    }

    /// The value of a JavaScript expression (promises awaited); panics on an exception.
    pub async fn eval(&self, expression: &str) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
            )
            .await;
        if let Some(e) = r.get("exceptionDetails") {
            panic!("`{expression}` threw: {e}");
        }
        r["result"]["value"].clone()
    }

    /// Polls `expression` until it is truthy; panics after `timeout` with what the page logged.
    pub async fn wait_for(&self, expression: &str, timeout: Duration) -> Value {
        let start = Instant::now();
        loop {
            let r = self
                .call(
                    "Runtime.evaluate",
                    json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
                )
                .await;
            let v = r["result"]["value"].clone();
            let truthy = match &v {
                Value::Null => false,
                Value::Bool(b) => *b,
                Value::Number(n) => n.as_f64() != Some(0.0),
                Value::String(s) => !s.is_empty(),
                _ => true,
            };
            if truthy && r.get("exceptionDetails").is_none() {
                return v;
            }
            if start.elapsed() > timeout {
                panic!(
                    "waited {timeout:?} for `{expression}` (last {v}); the page logged: {:#?}",
                    self.problems()
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Sets the files of the `<input type=file>` that `selector` names.
    pub async fn set_files(&self, selector: &str, files: &[&std::path::Path]) {
        let doc = self.call("DOM.getDocument", json!({"depth": 0})).await;
        let node = self
            .call(
                "DOM.querySelector",
                json!({"nodeId": doc["root"]["nodeId"], "selector": selector}),
            )
            .await;
        let files: Vec<String> = files
            .iter()
            .map(|p| {
                std::fs::canonicalize(p)
                    .expect("file exists")
                    .display()
                    .to_string()
            })
            .collect();
        self.call(
            "DOM.setFileInputFiles",
            json!({"nodeId": node["nodeId"], "files": files}),
        )
        .await;
    }

    /// A PNG screenshot of the viewport.
    pub async fn screenshot(&self) -> Vec<u8> {
        let r = self
            .call("Page.captureScreenshot", json!({"format": "png"}))
            .await;
        base64::engine::general_purpose::STANDARD
            .decode(r["data"].as_str().expect("data"))
            .expect("base64 PNG")
    }

    fn own_events(&self) -> Vec<Value> {
        self.events
            .lock()
            .unwrap()
            .iter()
            .filter(|e| e["sessionId"].as_str() == Some(&self.session))
            .cloned()
            .collect()
    }

    /// Console errors and warnings, uncaught exceptions and error log entries, as text.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        for e in self.own_events() {
            let p = &e["params"];
            match e["method"].as_str() {
                Some("Runtime.consoleAPICalled")
                    if matches!(p["type"].as_str(), Some("error" | "warning" | "assert")) =>
                {
                    let args: Vec<String> = p["args"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|a| {
                            a["value"]
                                .as_str()
                                .map(str::to_owned)
                                .or_else(|| a["description"].as_str().map(str::to_owned))
                                .unwrap_or_else(|| a.to_string())
                        })
                        .collect();
                    out.push(format!("console.{}: {}", p["type"], args.join(" ")));
                }
                Some("Runtime.exceptionThrown") => {
                    out.push(format!("exception: {}", p["exceptionDetails"]));
                }
                Some("Log.entryAdded") if p["entry"]["level"] == "error" => {
                    out.push(format!(
                        "log: {} {}",
                        p["entry"]["text"],
                        p["entry"]["url"].as_str().unwrap_or_default()
                    ));
                }
                _ => {}
            }
        }
        out
    }

    /// Every URL this tab requested.
    pub fn requests(&self) -> Vec<String> {
        self.own_events()
            .iter()
            .filter(|e| e["method"] == "Network.requestWillBeSent")
            .filter_map(|e| e["params"]["request"]["url"].as_str().map(str::to_owned))
            .collect()
    }

    /// Forgets what was recorded so far (to judge one page at a time).
    pub fn clear(&self) {
        let mut events = self.events.lock().unwrap();
        events.retain(|e| e["sessionId"].as_str() != Some(&self.session));
    }
}
