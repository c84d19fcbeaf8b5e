//! The whole loop as users run it: the real `servo-server` process and the real `sim-robot`
//! process on loopback (ephemeral ports, multicast scouting off). Verdicts come from the
//! simulated clock (`--fast`) or from counts, never from wall-clock speed.

use std::time::Duration;

use servo_e2e::*;

/// Runs one scenario to the end and returns its summary.
fn run(scenario: &str, door: &[&str], out: &std::path::Path) -> serde_json::Value {
    let mut args = vec!["--scenario", scenario, "--fast"];
    args.extend_from_slice(door);
    let robot = robot(&args, out);
    let status = robot
        .wait(Duration::from_secs(300))
        .expect("sim-robot finished within 5 minutes");
    assert!(status.success(), "sim-robot {scenario} failed: {status}");
    summary(out, scenario)
}

fn assert_converged(s: &serde_json::Value) {
    assert_eq!(s["converged"], true, "{s}");
    let t = s["time_to_converge"].as_f64().expect("a convergence time");
    assert!(t <= 20.0, "converged only after {t} s: {s}");
    assert!(s["final_rms_px"].as_f64().unwrap() < 0.5, "{s}");
    assert_eq!(s["timeouts"], 0, "{s}");
}

#[test]
fn every_scenario_converges_through_the_real_service_over_zenoh_and_http() {
    let server = server(free_port(), free_port(), None);
    let dir = temp_dir("closed-loop");
    let zenoh = ["--connect", server.zenoh.as_str()];
    let http = ["--http", server.http.as_str()];
    // Compact measurements carry the known depths too.
    let compact = ["--connect", server.zenoh.as_str(), "--compact"];
    let runs: Vec<(&str, &[&str], &str)> = vec![
        ("paper-fig2", &zenoh, "z"),
        ("paper-fig2", &http, "h"),
        ("known-depth", &zenoh, "z"),
        ("known-depth", &compact, "c"),
        ("fixed-depth", &zenoh, "z"),
    ];
    let handles: Vec<_> = runs
        .into_iter()
        .map(|(scenario, door, tag)| {
            let out = dir.join(format!("{scenario}-{tag}"));
            let door: Vec<String> = door.iter().map(|s| s.to_string()).collect();
            std::thread::spawn(move || {
                let door: Vec<&str> = door.iter().map(String::as_str).collect();
                let mut args = door.clone();
                let session = format!("{scenario}-{tag}");
                args.extend_from_slice(&["--session", session.as_str()]);
                (scenario, run(scenario, &args, &out))
            })
        })
        .collect();
    for h in handles {
        let (scenario, s) = h.join().expect("run thread");
        assert_converged(&s);
        if scenario == "paper-fig2" {
            let e = s["final_depth_error_percent"].as_f64().unwrap();
            assert!(
                e < 10.0,
                "the estimates came within 10 % of the true depths: {e}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
