//! Server counters in the Prometheus text exposition format (`GET /metrics`): requests and
//! errors by endpoint, the step latency histogram, reasoning calls by mode, sessions, and
//! the batch sizes of the model's decision rounds.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;

/// Upper bounds of the step latency histogram, seconds.
const BUCKETS: [f64; 12] = [
    0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0,
];

#[derive(Debug, Default)]
struct Inner {
    requests: BTreeMap<&'static str, u64>,
    errors: BTreeMap<(&'static str, u16), u64>,
    latency_counts: [u64; BUCKETS.len()],
    latency_count: u64,
    latency_sum: f64,
    reasoning: BTreeMap<&'static str, u64>,
    sessions_created: u64,
    sessions_expired: u64,
    sessions_active: u64,
    decision_rounds: u64,
    decisions: u64,
}

/// The counters (one lock: updates are a few additions per request).
#[derive(Debug, Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
}

impl Metrics {
    fn with(&self, f: impl FnOnce(&mut Inner)) {
        // A panic elsewhere must not stop the counting.
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut g)
    }

    /// A request to `endpoint`.
    pub fn request(&self, endpoint: &'static str) {
        self.with(|m| *m.requests.entry(endpoint).or_insert(0) += 1);
    }

    /// An error reply of `endpoint`.
    pub fn error(&self, endpoint: &'static str, status: u16) {
        self.with(|m| *m.errors.entry((endpoint, status)).or_insert(0) += 1);
    }

    /// A served step and its latency.
    pub fn step_latency(&self, seconds: f64) {
        self.with(|m| {
            m.latency_count += 1;
            m.latency_sum += seconds;
            for (c, b) in m.latency_counts.iter_mut().zip(BUCKETS) {
                if seconds <= b {
                    *c += 1;
                }
            }
        });
    }

    /// A reasoning call in `mode`.
    pub fn reasoning(&self, mode: &'static str) {
        self.with(|m| *m.reasoning.entry(mode).or_insert(0) += 1);
    }

    /// A decision round of `n` sessions.
    pub fn decision_round(&self, n: usize) {
        self.with(|m| {
            m.decision_rounds += 1;
            m.decisions += n as u64;
        });
    }

    /// Session counts: `created` / `expired` are added, `active` is the current number.
    pub fn sessions(&self, created: u64, expired: u64, active: usize) {
        self.with(|m| {
            m.sessions_created += created;
            m.sessions_expired += expired;
            m.sessions_active = active as u64;
        });
    }

    /// Errors counted so far with a 5xx status.
    pub fn server_errors(&self) -> u64 {
        let g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        g.errors
            .iter()
            .filter(|((_, s), _)| *s >= 500)
            .map(|(_, n)| n)
            .sum()
    }

    /// The Prometheus text format.
    pub fn render(&self) -> String {
        let g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let mut s = String::new();
        let _ = writeln!(s, "# HELP adanav_requests_total Requests by endpoint.");
        let _ = writeln!(s, "# TYPE adanav_requests_total counter");
        for (e, n) in &g.requests {
            let _ = writeln!(s, "adanav_requests_total{{endpoint=\"{e}\"}} {n}");
        }
        let _ = writeln!(
            s,
            "# HELP adanav_errors_total Error replies by endpoint and status."
        );
        let _ = writeln!(s, "# TYPE adanav_errors_total counter");
        for ((e, st), n) in &g.errors {
            let _ = writeln!(
                s,
                "adanav_errors_total{{endpoint=\"{e}\",status=\"{st}\"}} {n}"
            );
        }
        let _ = writeln!(
            s,
            "# HELP adanav_step_latency_seconds Server time of a step."
        );
        let _ = writeln!(s, "# TYPE adanav_step_latency_seconds histogram");
        for (c, b) in g.latency_counts.iter().zip(BUCKETS) {
            let _ = writeln!(s, "adanav_step_latency_seconds_bucket{{le=\"{b}\"}} {c}");
        }
        let _ = writeln!(
            s,
            "adanav_step_latency_seconds_bucket{{le=\"+Inf\"}} {}",
            g.latency_count
        );
        let _ = writeln!(s, "adanav_step_latency_seconds_sum {}", g.latency_sum);
        let _ = writeln!(s, "adanav_step_latency_seconds_count {}", g.latency_count);
        let _ = writeln!(
            s,
            "# HELP adanav_reasoning_calls_total Reasoning calls by mode."
        );
        let _ = writeln!(s, "# TYPE adanav_reasoning_calls_total counter");
        for (m, n) in &g.reasoning {
            let _ = writeln!(s, "adanav_reasoning_calls_total{{mode=\"{m}\"}} {n}");
        }
        let _ = writeln!(s, "# HELP adanav_sessions_active Sessions held now.");
        let _ = writeln!(s, "# TYPE adanav_sessions_active gauge");
        let _ = writeln!(s, "adanav_sessions_active {}", g.sessions_active);
        let _ = writeln!(s, "# TYPE adanav_sessions_created_total counter");
        let _ = writeln!(s, "adanav_sessions_created_total {}", g.sessions_created);
        let _ = writeln!(s, "# TYPE adanav_sessions_expired_total counter");
        let _ = writeln!(s, "adanav_sessions_expired_total {}", g.sessions_expired);
        let _ = writeln!(
            s,
            "# HELP adanav_decision_rounds_total Batched model decision rounds (the sum of their sizes is adanav_decisions_total)."
        );
        let _ = writeln!(s, "# TYPE adanav_decision_rounds_total counter");
        let _ = writeln!(s, "adanav_decision_rounds_total {}", g.decision_rounds);
        let _ = writeln!(s, "# TYPE adanav_decisions_total counter");
        let _ = writeln!(s, "adanav_decisions_total {}", g.decisions);
        s
    }
}
