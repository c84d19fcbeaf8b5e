//! The whole loop as users run it: the real `servo-server` process and the real `sim-robot`
//! process on loopback (ephemeral ports, multicast scouting off). Verdicts come from the
//! simulated clock (`--fast`) or from counts, never from wall-clock speed.

use std::time::Duration;

use servo_e2e::*;

/// Runs one scenario (a built-in name or a file) to the end and returns the summary of the
/// scenario called `name`.
fn run(scenario: &str, door: &[&str], out: &std::path::Path, name: &str) -> serde_json::Value {
    let mut args = vec!["--scenario", scenario, "--fast"];
    args.extend_from_slice(door);
    let robot = robot(&args, out);
    let status = robot
        .wait(Duration::from_secs(300))
        .expect("sim-robot finished within 5 minutes");
    assert!(status.success(), "sim-robot {scenario} failed: {status}");
    summary(out, name)
}

fn assert_converged(s: &serde_json::Value) {
    assert_eq!(s["converged"], true, "{s}");
    let t = s["time_to_converge"].as_f64().expect("a convergence time");
    assert!(t <= 20.0, "converged only after {t} s: {s}");
    assert!(s["final_true_rms_px"].as_f64().unwrap() < 0.5, "{s}");
    assert_eq!(s["timeouts"], 0, "{s}");
}

/// A copy of a built-in scenario's file with 0.5 px of pixel noise.
fn noisy(name: &str, dir: &std::path::Path) -> String {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../sim-robot/scenarios")
            .join(format!("{name}.toml")),
    )
    .expect("the built-in scenario file");
    let path = dir.join(format!("{name}-noisy.toml"));
    std::fs::write(
        &path,
        text.replace(
            &format!("name = \"{name}\""),
            &format!("name = \"{name}-noisy\""),
        ) + "\n[noise]\npixels = 0.5\n",
    )
    .unwrap();
    path.to_string_lossy().into_owned()
}

#[test]
fn every_law_converges_through_the_real_service_over_zenoh_and_http() {
    let server = server(free_port(), free_port(), None);
    let dir = temp_dir("closed-loop");
    // `--connect`, the old name of the flag, still works.
    let zenoh = ["--connect", server.zenoh.as_str()];
    let http = ["--http", server.http.as_str()];
    // Compact measurements carry the known depths and the measured velocity too.
    let compact = ["--zenoh-connect", server.zenoh.as_str(), "--compact"];
    let paper_noisy = noisy("paper-fig2", &dir);
    let known_noisy = noisy("known-depth", &dir);
    let runs: Vec<(&str, &[&str], &str)> = vec![
        ("paper-fig2", &zenoh, "z"),
        ("paper-fig2", &http, "h"),
        (&paper_noisy, &zenoh, "z"),
        ("observer", &zenoh, "z"),
        ("observer", &http, "h"),
        ("observer", &compact, "c"),
        ("known-depth", &zenoh, "z"),
        ("known-depth", &compact, "c"),
        (&known_noisy, &http, "h"),
        ("fixed-depth", &zenoh, "z"),
        ("fixed-depth", &http, "h"),
    ];
    let mut summaries = std::collections::HashMap::new();
    // Two at a time: the host has two cores and each run is a process of its own.
    for pair in runs.chunks(2) {
        let handles: Vec<_> = pair
            .iter()
            .map(|(scenario, door, tag)| {
                let name = std::path::Path::new(scenario)
                    .file_stem()
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                let out = dir.join(format!("{name}-{tag}"));
                let mut args: Vec<String> = door.iter().map(|s| s.to_string()).collect();
                args.extend(["--session".to_string(), format!("{name}-{tag}")]);
                let scenario = scenario.to_string();
                std::thread::spawn(move || {
                    let args: Vec<&str> = args.iter().map(String::as_str).collect();
                    let s = run(&scenario, &args, &out, &name);
                    (format!("{name}-{}", out.display()), name, s)
                })
            })
            .collect();
        for h in handles {
            let (key, name, s) = h.join().expect("run thread");
            assert_converged(&s);
            summaries.insert(key, (name, s));
        }
    }
    let time = |name: &str| {
        summaries
            .values()
            .find(|(n, _)| n == name)
            .map(|(_, s)| s["time_to_converge"].as_f64().unwrap())
            .unwrap()
    };
    for (name, s) in summaries.values() {
        let e = s["final_depth_error_percent"].as_f64();
        match name.as_str() {
            "paper-fig2" | "paper-fig2-noisy" => {
                let e = e.unwrap();
                assert!(
                    e < 10.0,
                    "{name}: the estimates within 10 % of the depths: {e}"
                );
            }
            "observer" => {
                // With 0.5 px of noise: within 3 % of the depths, and as fast as knowing them
                // (to 10 %) with the same noise.
                let e = e.unwrap();
                assert!(e < 3.0, "observer: depth error {e} %");
                let (t, known) = (time("observer"), time("known-depth-noisy"));
                assert!(t <= 1.1 * known, "observer {t} s, known depth {known} s");
            }
            _ => {}
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
