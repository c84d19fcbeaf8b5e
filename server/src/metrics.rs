//! Counters and a step-latency histogram, with the engine's gauges rendered as Prometheus
//! text for `GET /metrics`. One [`Metrics`] per service, shared by the engine and the doors.
//! Everything is a relaxed atomic: counting costs the measurement path a few nanoseconds and
//! takes no lock (the `prometheus-client` crate's histogram locks a mutex per observation;
//! docs/performance-log.md has the measurement that keeps these).

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::store::StoreGauges;

/// Upper bounds of the latency buckets, seconds.
const BUCKETS: [f64; 10] = [1e-6, 2e-6, 5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 1e-3, 1e-2, 1e-1];

/// What the engine knows of itself now, shown beside the counters.
#[derive(Debug, Clone, Copy, Default)]
pub struct Gauges {
    pub sessions: usize,
    /// The store's, when the service has one.
    pub store: Option<StoreGauges>,
    /// With other services: the replicas held of their sessions, and how many are live.
    pub replicas_held: Option<usize>,
    pub services_live: Option<usize>,
    /// With sessions owned on a consensus store: whether this service commands now.
    pub commanding: Option<bool>,
    /// What zenoh refused (`crate::security::audit`): logins, and messages denied.
    pub zenoh_refused_logins: u64,
    pub zenoh_denied: u64,
}

#[derive(Debug, Default)]
pub struct Metrics {
    steps: AtomicU64,
    errors: AtomicU64,
    buckets: [AtomicU64; BUCKETS.len()],
    latency_ns_sum: AtomicU64,
    zenoh_declared: AtomicU64,
    ros2_nodes: AtomicU64,
    ros2_twists: AtomicU64,
    ros2_refused: AtomicU64,
    viewers: AtomicU64,
    viewer_skipped: AtomicU64,
    replicas_sent: AtomicU64,
    takeovers: AtomicU64,
    yielded: AtomicU64,
    fenced: AtomicU64,
    http_unauthorized: AtomicU64,
    http_forbidden: AtomicU64,
    stalled: AtomicU64,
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

    /// A step whose status is `stalled`.
    pub fn count_stalled(&self) {
        self.stalled.fetch_add(1, Ordering::Relaxed);
    }

    /// An HTTP request without a valid token.
    pub fn count_unauthorized(&self) {
        self.http_unauthorized.fetch_add(1, Ordering::Relaxed);
    }

    /// An HTTP request whose token's role may not do what it asked.
    pub fn count_forbidden(&self) {
        self.http_forbidden.fetch_add(1, Ordering::Relaxed);
    }

    pub fn count_error(&self) {
        self.errors.fetch_add(1, Ordering::Relaxed);
    }

    /// How many sessions the zenoh door holds declared keys for.
    pub fn set_zenoh_declared(&self, sessions: usize) {
        self.zenoh_declared
            .store(sessions as u64, Ordering::Relaxed);
    }

    /// How many sessions the zenoh door holds a ROS 2 node for.
    pub fn set_ros2_nodes(&self, nodes: usize) {
        self.ros2_nodes.store(nodes as u64, Ordering::Relaxed);
    }

    pub fn count_ros2_twist(&self) {
        self.ros2_twists.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a sample on a ROS 2 features topic that was not a measurement; returns the
    /// count so far.
    pub fn count_ros2_refused(&self) -> u64 {
        self.ros2_refused.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// A live stream opened (`viewer_closed` when it ends).
    pub fn viewer_opened(&self) {
        self.viewers.fetch_add(1, Ordering::Relaxed);
    }

    pub fn viewer_closed(&self) {
        self.viewers.fetch_sub(1, Ordering::Relaxed);
    }

    pub fn count_replicas_sent(&self, n: usize) {
        self.replicas_sent.fetch_add(n as u64, Ordering::Relaxed);
    }

    pub fn count_takeover(&self) {
        self.takeovers.fetch_add(1, Ordering::Relaxed);
    }

    pub fn count_yielded(&self) {
        self.yielded.fetch_add(1, Ordering::Relaxed);
    }

    /// A measurement not stepped because this service may not command (`crate::fence`).
    pub fn count_fenced(&self) {
        self.fenced.fetch_add(1, Ordering::Relaxed);
    }

    /// Events a slow viewer did not get.
    pub fn count_viewer_skipped(&self, skipped: u64) {
        self.viewer_skipped.fetch_add(skipped, Ordering::Relaxed);
    }

    pub fn steps(&self) -> u64 {
        self.steps.load(Ordering::Relaxed)
    }

    pub fn errors(&self) -> u64 {
        self.errors.load(Ordering::Relaxed)
    }

    /// The Prometheus text exposition, with the engine's `gauges`.
    pub fn render(&self, gauges: &Gauges) -> String {
        let mut out = String::new();
        if let Some(store) = &gauges.store {
            render_store(&mut out, store);
        }
        let o = &mut out;
        metric(
            o,
            "servo_sessions",
            "gauge",
            "Sessions held by the service.",
            gauges.sessions,
        );
        if let Some(held) = gauges.replicas_held {
            metric(
                o,
                "servo_replicas_held",
                "gauge",
                "Replicas this service keeps of sessions other services serve.",
                held,
            );
        }
        if let Some(live) = gauges.services_live {
            metric(
                o,
                "servo_services_live",
                "gauge",
                "Services on the zenoh network under this prefix, this one among them.",
                live,
            );
        }
        metric(
            o,
            "servo_zenoh_declared_sessions",
            "gauge",
            "Sessions whose twist publisher and features key the zenoh door has declared.",
            self.zenoh_declared.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_ros2_nodes",
            "gauge",
            "Sessions that are ROS 2 nodes on rmw_zenoh's keys.",
            self.ros2_nodes.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_ros2_twists_total",
            "counter",
            "TwistStamped messages published on ROS 2 twist topics.",
            self.ros2_twists.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_ros2_refused_total",
            "counter",
            "Samples on ROS 2 features topics refused (undecodable, or refused by the session).",
            self.ros2_refused.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_viewers",
            "gauge",
            "Live event streams open on the HTTP door (dashboards, curl -N).",
            self.viewers.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_viewer_skipped_total",
            "counter",
            "Events that viewers too slow to take them did not get.",
            self.viewer_skipped.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_replicas_sent_total",
            "counter",
            "Session replicas this service sent to the others on its zenoh network.",
            self.replicas_sent.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_takeovers_total",
            "counter",
            "Sessions this service took over from a service that went.",
            self.takeovers.load(Ordering::Relaxed),
        );
        metric(
            o,
            "servo_yielded_total",
            "counter",
            "Sessions this service gave up to another that served them too (the higher epoch).",
            self.yielded.load(Ordering::Relaxed),
        );
        if let Some(commanding) = gauges.commanding {
            metric(
                o,
                "servo_commanding",
                "gauge",
                "1 while this service holds its lease on the consensus store and commands; 0 while it is fenced.",
                u64::from(commanding),
            );
            metric(
                o,
                "servo_fenced_steps_total",
                "counter",
                "Measurements not stepped (no twist sent) because this service was fenced or the session not yet claimed.",
                self.fenced.load(Ordering::Relaxed),
            );
        }
        metric(
            o,
            "servo_steps_total",
            "counter",
            "Measurements stepped.",
            self.steps(),
        );
        metric(
            o,
            "servo_errors_total",
            "counter",
            "Measurements refused.",
            self.errors(),
        );
        metric(
            o,
            "servo_stalled_steps_total",
            "counter",
            "Steps whose status was stalled: short of the goal, the law acting on almost none of the error.",
            self.stalled.load(Ordering::Relaxed),
        );
        by_door(
            o,
            "servo_auth_failures_total",
            "Requests or logins with no valid credentials, by door.",
            [
                self.http_unauthorized.load(Ordering::Relaxed),
                gauges.zenoh_refused_logins,
            ],
        );
        by_door(
            o,
            "servo_denied_total",
            "Requests or messages whose credentials' role does not allow them, by door.",
            [
                self.http_forbidden.load(Ordering::Relaxed),
                gauges.zenoh_denied,
            ],
        );
        self.render_histogram(o);
        out
    }

    fn render_histogram(&self, out: &mut String) {
        let name = "servo_step_seconds";
        family(
            out,
            name,
            "histogram",
            "Time to step one measurement in the engine.",
        );
        let mut cumulative = 0;
        for (bound, count) in BUCKETS.iter().zip(&self.buckets) {
            cumulative += count.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{bound}\"}} {cumulative}");
        }
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {}", self.steps());
        let sum = self.latency_ns_sum.load(Ordering::Relaxed) as f64 * 1e-9;
        let _ = writeln!(out, "{name}_sum {sum}");
        let _ = writeln!(out, "{name}_count {}", self.steps());
    }
}

fn render_store(out: &mut String, store: &StoreGauges) {
    let (commits, failures) = (store.commits, store.failures);
    let help = "Transactions the store writer committed.";
    metric(out, "servo_store_commits_total", "counter", help, commits);
    let help = "Transactions the store writer could not commit.";
    metric(out, "servo_store_failures_total", "counter", help, failures);
    let help = "Unix time up to which every change is on disk.";
    let synced = format!("{:.3}", store.synced_seconds);
    metric(out, "servo_store_synced_seconds", "gauge", help, synced);
}

/// One metric without labels: its family's lines and its value.
fn metric(out: &mut String, name: &str, kind: &str, help: &str, value: impl std::fmt::Display) {
    family(out, name, kind, help);
    let _ = writeln!(out, "{name} {value}");
}

/// The `# HELP` and `# TYPE` lines of a metric family.
/// A counter with an HTTP and a zenoh value.
fn by_door(out: &mut String, name: &str, help: &str, [http, zenoh]: [u64; 2]) {
    family(out, name, "counter", help);
    let _ = writeln!(out, "{name}{{door=\"http\"}} {http}");
    let _ = writeln!(out, "{name}{{door=\"zenoh\"}} {zenoh}");
}

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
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
        let text = m.render(&Gauges {
            sessions: 3,
            ..Gauges::default()
        });
        assert!(text.contains("servo_sessions 3"));
        assert!(text.contains("servo_steps_total 2"));
        assert!(text.contains("servo_errors_total 1"));
        assert!(text.contains("servo_stalled_steps_total 0"));
        assert!(text.contains("servo_step_seconds_bucket{le=\"0.000002\"} 1"));
        assert!(text.contains("servo_step_seconds_bucket{le=\"0.00005\"} 2"));
        assert!(text.contains("servo_step_seconds_count 2"));
        assert!(
            !text.contains("servo_replicas_held"),
            "alone, no cluster gauges"
        );
    }
}
