//! Prometheus text exposition of the service's counters (hand-written, format 0.0.4).

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Upper bounds (seconds) of the job duration histogram.
const DURATION_BUCKETS: [f64; 10] = [0.5, 1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 300.0, 900.0, 3600.0];

/// Counters kept in memory since the process started.
#[derive(Debug, Default)]
pub struct Metrics {
    /// HTTP requests by (method, matched route, status).
    http: Mutex<BTreeMap<(String, String, u16), u64>>,
    /// Solver runs finished, by outcome.
    runs: Mutex<BTreeMap<String, u64>>,
    /// Job run durations: bucket counts (cumulative at render), sum in µs, count.
    duration_buckets: [AtomicU64; DURATION_BUCKETS.len()],
    duration_sum_micros: AtomicU64,
    duration_count: AtomicU64,
}

/// Figures added at each scrape: the store's, and what this process is.
#[derive(Debug, Default, Clone)]
pub struct JobCounts {
    /// Jobs by status (every status present, 0 included), across every process.
    pub by_status: Vec<(String, i64)>,
    /// This process's role (`all`, `api`, `worker`).
    pub role: &'static str,
    /// The store's engine (`sqlite`, `postgres`).
    pub engine: &'static str,
    /// Worker tasks this process runs.
    pub workers: usize,
    /// Jobs this process's workers run now.
    pub running_here: usize,
}

impl Metrics {
    /// Counts one HTTP answer.
    pub fn record_request(&self, method: &str, route: &str, status: u16) {
        if let Ok(mut m) = self.http.lock() {
            *m.entry((method.to_string(), route.to_string(), status))
                .or_insert(0) += 1;
        }
    }

    /// Counts one finished solver run of `seconds` with its outcome.
    pub fn record_run(&self, outcome: &str, seconds: f64) {
        if let Ok(mut m) = self.runs.lock() {
            *m.entry(outcome.to_string()).or_insert(0) += 1;
        }
        if let Some(i) = DURATION_BUCKETS.iter().position(|b| seconds <= *b) {
            self.duration_buckets[i].fetch_add(1, Ordering::Relaxed);
        }
        self.duration_sum_micros
            .fetch_add((seconds * 1e6) as u64, Ordering::Relaxed);
        self.duration_count.fetch_add(1, Ordering::Relaxed);
    }

    /// The exposition text.
    pub fn render(&self, jobs: &JobCounts) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# HELP rigidity_process This process: its role and its store's engine (always 1)."
        );
        let _ = writeln!(s, "# TYPE rigidity_process gauge");
        let _ = writeln!(
            s,
            "rigidity_process{{role=\"{}\",engine=\"{}\"}} 1",
            jobs.role, jobs.engine
        );
        let _ = writeln!(s, "# HELP rigidity_workers Worker tasks of this process.");
        let _ = writeln!(s, "# TYPE rigidity_workers gauge");
        let _ = writeln!(s, "rigidity_workers {}", jobs.workers);
        let _ = writeln!(
            s,
            "# HELP rigidity_jobs_running_here Jobs this process's workers run now."
        );
        let _ = writeln!(s, "# TYPE rigidity_jobs_running_here gauge");
        let _ = writeln!(s, "rigidity_jobs_running_here {}", jobs.running_here);
        let _ = writeln!(s, "# HELP rigidity_jobs Jobs in the store by status.");
        let _ = writeln!(s, "# TYPE rigidity_jobs gauge");
        let mut queued = 0;
        for (status, n) in &jobs.by_status {
            let _ = writeln!(s, "rigidity_jobs{{status=\"{status}\"}} {n}");
            if status == "queued" {
                queued = *n;
            }
        }
        let _ = writeln!(s, "# HELP rigidity_queue_depth Jobs waiting for a worker.");
        let _ = writeln!(s, "# TYPE rigidity_queue_depth gauge");
        let _ = writeln!(s, "rigidity_queue_depth {queued}");

        let _ = writeln!(
            s,
            "# HELP rigidity_solver_runs_total Solver runs finished by this process, by outcome."
        );
        let _ = writeln!(s, "# TYPE rigidity_solver_runs_total counter");
        if let Ok(m) = self.runs.lock() {
            for (outcome, n) in m.iter() {
                let _ = writeln!(s, "rigidity_solver_runs_total{{outcome=\"{outcome}\"}} {n}");
            }
        }

        let _ = writeln!(
            s,
            "# HELP rigidity_job_duration_seconds Wall-clock time of solver runs."
        );
        let _ = writeln!(s, "# TYPE rigidity_job_duration_seconds histogram");
        let mut cumulative = 0;
        for (bound, count) in DURATION_BUCKETS.iter().zip(&self.duration_buckets) {
            cumulative += count.load(Ordering::Relaxed);
            let _ = writeln!(
                s,
                "rigidity_job_duration_seconds_bucket{{le=\"{bound}\"}} {cumulative}"
            );
        }
        let total = self.duration_count.load(Ordering::Relaxed);
        let _ = writeln!(
            s,
            "rigidity_job_duration_seconds_bucket{{le=\"+Inf\"}} {total}"
        );
        let sum = self.duration_sum_micros.load(Ordering::Relaxed) as f64 / 1e6;
        let _ = writeln!(s, "rigidity_job_duration_seconds_sum {sum}");
        let _ = writeln!(s, "rigidity_job_duration_seconds_count {total}");

        let _ = writeln!(
            s,
            "# HELP rigidity_http_requests_total HTTP requests answered, by route and status."
        );
        let _ = writeln!(s, "# TYPE rigidity_http_requests_total counter");
        if let Ok(m) = self.http.lock() {
            for ((method, route, status), n) in m.iter() {
                let _ = writeln!(
                    s,
                    "rigidity_http_requests_total{{method=\"{method}\",route=\"{}\",status=\"{status}\"}} {n}",
                    escape(route)
                );
            }
        }
        s
    }
}

/// Escapes a label value.
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_counts_and_histogram() {
        let m = Metrics::default();
        m.record_request("GET", "/v1/jobs/{id}", 200);
        m.record_request("GET", "/v1/jobs/{id}", 200);
        m.record_run("succeeded", 1.5);
        let text = m.render(&JobCounts {
            by_status: vec![("queued".into(), 4), ("running".into(), 1)],
            role: "worker",
            engine: "postgres",
            workers: 2,
            running_here: 1,
        });
        assert!(text.contains("rigidity_jobs_running_here 1"));
        assert!(text.contains("rigidity_process{role=\"worker\",engine=\"postgres\"} 1"));
        assert!(text.contains("rigidity_workers 2"));
        assert!(text.contains(
            "rigidity_http_requests_total{method=\"GET\",route=\"/v1/jobs/{id}\",status=\"200\"} 2"
        ));
        assert!(text.contains("rigidity_queue_depth 4"));
        assert!(text.contains("rigidity_job_duration_seconds_bucket{le=\"1\"} 0"));
        assert!(text.contains("rigidity_job_duration_seconds_bucket{le=\"2\"} 1"));
        assert!(text.contains("rigidity_job_duration_seconds_count 1"));
    }
}
