//! Counters and a step-latency histogram, rendered as Prometheus text for `GET /metrics`.
//! Everything is a relaxed atomic: counting costs the measurement path a few nanoseconds.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Upper bounds of the latency buckets, seconds.
const BUCKETS: [f64; 10] = [1e-6, 2e-6, 5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 1e-3, 1e-2, 1e-1];

#[derive(Debug, Default)]
pub struct Metrics {
    steps: AtomicU64,
    errors: AtomicU64,
    buckets: [AtomicU64; BUCKETS.len()],
    latency_ns_sum: AtomicU64,
    zenoh_declared: AtomicU64,
}

impl Metrics {
    pub fn count_step(&self, latency: Duration) {
        self.steps.fetch_add(1, Ordering::Relaxed);
        let secs = latency.as_secs_f64();
        if let Some(i) = BUCKETS.iter().position(|b| secs <= *b) {
            self.buckets[i].fetch_add(1, Ordering::Relaxed);
        }
        self.latency_ns_sum.fetch_add(
            latency.as_nanos().min(u64::MAX as u128) as u64,
            Ordering::Relaxed,
        );
    }

    pub fn count_error(&self) {
        self.errors.fetch_add(1, Ordering::Relaxed);
    }

    /// How many sessions the zenoh door holds declared keys for.
    pub fn set_zenoh_declared(&self, sessions: usize) {
        self.zenoh_declared
            .store(sessions as u64, Ordering::Relaxed);
    }

    pub fn steps(&self) -> u64 {
        self.steps.load(Ordering::Relaxed)
    }

    pub fn errors(&self) -> u64 {
        self.errors.load(Ordering::Relaxed)
    }

    /// The Prometheus text exposition.
    pub fn render(&self, sessions: usize) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "# HELP servo_sessions Sessions held by the service.");
        let _ = writeln!(out, "# TYPE servo_sessions gauge");
        let _ = writeln!(out, "servo_sessions {sessions}");
        let _ = writeln!(
            out,
            "# HELP servo_zenoh_declared_sessions Sessions whose twist publisher and features key the zenoh door has declared."
        );
        let _ = writeln!(out, "# TYPE servo_zenoh_declared_sessions gauge");
        let _ = writeln!(
            out,
            "servo_zenoh_declared_sessions {}",
            self.zenoh_declared.load(Ordering::Relaxed)
        );
        let _ = writeln!(out, "# HELP servo_steps_total Measurements stepped.");
        let _ = writeln!(out, "# TYPE servo_steps_total counter");
        let _ = writeln!(out, "servo_steps_total {}", self.steps());
        let _ = writeln!(out, "# HELP servo_errors_total Measurements refused.");
        let _ = writeln!(out, "# TYPE servo_errors_total counter");
        let _ = writeln!(out, "servo_errors_total {}", self.errors());
        let _ = writeln!(
            out,
            "# HELP servo_step_seconds Time to step one measurement in the engine."
        );
        let _ = writeln!(out, "# TYPE servo_step_seconds histogram");
        let mut cumulative = 0;
        for (bound, count) in BUCKETS.iter().zip(&self.buckets) {
            cumulative += count.load(Ordering::Relaxed);
            let _ = writeln!(
                out,
                "servo_step_seconds_bucket{{le=\"{bound}\"}} {cumulative}"
            );
        }
        let _ = writeln!(
            out,
            "servo_step_seconds_bucket{{le=\"+Inf\"}} {}",
            self.steps()
        );
        let sum = self.latency_ns_sum.load(Ordering::Relaxed) as f64 * 1e-9;
        let _ = writeln!(out, "servo_step_seconds_sum {sum}");
        let _ = writeln!(out, "servo_step_seconds_count {}", self.steps());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative() {
        let m = Metrics::default();
        m.count_step(Duration::from_nanos(1500));
        m.count_step(Duration::from_micros(30));
        m.count_error();
        let text = m.render(3);
        assert!(text.contains("servo_sessions 3"));
        assert!(text.contains("servo_steps_total 2"));
        assert!(text.contains("servo_errors_total 1"));
        assert!(text.contains("servo_step_seconds_bucket{le=\"0.000002\"} 1"));
        assert!(text.contains("servo_step_seconds_bucket{le=\"0.00005\"} 2"));
        assert!(text.contains("servo_step_seconds_count 2"));
    }
}
