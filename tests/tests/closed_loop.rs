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

/// The `tag` scenario's file with `[render]` settings changed, named `name`.
fn tag_variant(name: &str, dir: &std::path::Path, render: &str) -> String {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-robot/scenarios/tag.toml"),
    )
    .expect("the built-in scenario file");
    let path = dir.join(format!("{name}.toml"));
    let text = text
        .replace("name = \"tag\"", &format!("name = \"{name}\""))
        .replace("[render]\n", &format!("[render]\n{render}\n"));
    std::fs::write(&path, text).unwrap();
    path.to_string_lossy().into_owned()
}

/// A robot with only a camera, through the real processes: raw frames over zenoh, PNG
/// frames with motion blur over HTTP. The service finds the tags, servoes as on the exact
/// corners, and counts every frame it stepped on.
#[tokio::test(flavor = "multi_thread")]
async fn a_camera_servoes_through_the_real_service_over_zenoh_and_http() {
    let server = server(free_port(), free_port(), None);
    let dir = temp_dir("frames");
    let png = tag_variant("tag-png", &dir, "encoding = \"png\"\nexposure = 0.02");
    let runs = [
        (
            "tag".to_string(),
            "tag",
            vec!["--zenoh-connect", server.zenoh.as_str()],
        ),
        (png, "tag-png", vec!["--http", server.http.as_str()]),
    ];
    let handles: Vec<_> = runs
        .iter()
        .map(|(scenario, name, door)| {
            let out = dir.join(name);
            let mut args: Vec<String> = door.iter().map(|s| s.to_string()).collect();
            args.extend([
                "--session".into(),
                name.to_string(),
                "--duration".into(),
                "6".into(),
            ]);
            let (scenario, name) = (scenario.clone(), name.to_string());
            std::thread::spawn(move || {
                let args: Vec<&str> = args.iter().map(String::as_str).collect();
                (run(&scenario, &args, &out, &name), out, name)
            })
        })
        .collect();
    let http = servo_client::Client::http(&server.http, None).unwrap();
    let mut times = Vec::new();
    for h in handles {
        let (s, out, name) = h.join().expect("run thread");
        assert_converged(&s);
        times.push(s["time_to_converge"].as_f64().unwrap());
        let e = s["final_depth_error_percent"].as_f64().unwrap();
        assert!(e < 2.0, "{name}: depth error {e} %");
        // The frame the README shows: a PNG the run wrote.
        let picture = std::fs::read(out.join(format!("{name}-frame.png"))).unwrap();
        assert_eq!(&picture[1..4], b"PNG");
        let info = http.state(&name).await.unwrap();
        let counts = info
            .frames
            .expect("a session that takes frames counts them");
        let steps = std::fs::read_to_string(out.join(format!("{name}.jsonl")))
            .unwrap()
            .lines()
            .count() as u64;
        assert_eq!(counts.received, steps, "{name}: {counts:?}");
        assert_eq!(counts.stepped, steps, "{name}: {counts:?}");
        assert_eq!(counts.dropped + counts.refused, 0, "{name}: {counts:?}");
    }
    // The same run on the exact corners: through frames it is as fast, to 10 %.
    let out = dir.join("tag-points");
    let door = ["--camera", "points", "--http", &server.http];
    let points = run(
        "tag",
        &[&door[..], &["--session", "tag-points", "--duration", "6"]].concat(),
        &out,
        "tag",
    );
    assert_converged(&points);
    let exact = points["time_to_converge"].as_f64().unwrap();
    for t in times {
        assert!(
            t <= 1.1 * exact,
            "through frames {t} s, on the corners {exact} s"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
