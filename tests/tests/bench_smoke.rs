//! The benchmark program keeps working: its small case (a few robots for a second, with
//! JSON and with compact measurements) runs to the end and reports every figure. The heavy cases are a benchmark, not a test.

use std::process::Command;

#[test]
fn servo_bench_quick_runs_and_reports() {
    let bench = servo_e2e::binary("servo-bench");
    let dir = servo_e2e::temp_dir("bench");
    let json = dir.join("bench.json");
    let out = Command::new(bench)
        .arg("--quick")
        .arg("--json")
        .arg(&json)
        .output()
        .expect("servo-bench runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for path in [
        "zenoh_floor",
        "zenoh_service",
        "zenoh_compact_floor",
        "zenoh_compact_service",
        "http_floor",
        "http_service",
    ] {
        assert!(
            report[path]["p50_us"].as_u64().unwrap() > 0,
            "{path}: {report}"
        );
    }
    // The small fleet ran once in each encoding, and none failed to start.
    assert_eq!(report["failed_fleets"], serde_json::json!([]), "{report}");
    let fleets = report["fleets"].as_array().unwrap();
    let encodings: Vec<&str> = fleets
        .iter()
        .map(|f| f["wire"]["encoding"].as_str().unwrap())
        .collect();
    assert_eq!(
        encodings,
        ["json", "compact-measurements", "compact"],
        "{report}"
    );
    for fleet in fleets {
        assert_eq!(fleet["robots"], 5);
        let sent = fleet["sent"].as_u64().unwrap();
        assert!(sent >= 60, "{fleet}");
        assert!(fleet["service_steps"].as_u64().unwrap() <= sent, "{fleet}");
        // Each encoding's measurements reached the service and were stepped.
        assert!(fleet["steps_per_second"].as_f64().unwrap() > 0.0, "{fleet}");
        assert!(
            fleet["round_trip"]["p50_us"].as_u64().unwrap() > 0,
            "{fleet}"
        );
        // The clock started only once the service had declared all five sessions' keys.
        assert_eq!(fleet["declared_sessions"], 5, "{fleet}");
        assert!(
            fleet["keys_ready_s"].as_f64().is_some_and(|s| s > 0.0),
            "{fleet}"
        );
    }
    // Ten dashboards read the watched session's steps; the dashboard fleets ran watched by
    // nobody, by the list, and on every session, and the watchers read events.
    // The same round trip to a service whose robots log in, under access control.
    let guarded = &report["access_control_round_trips"];
    for side in ["open", "guarded"] {
        assert!(guarded[side]["p50_us"].as_u64().unwrap() > 0, "{guarded}");
    }
    let watched = &report["watched_round_trips"];
    assert!(watched["ten"]["p50_us"].as_u64().unwrap() > 0, "{watched}");
    assert!(watched["events"].as_u64().unwrap() >= 10 * 200, "{watched}");
    // Four cameras sent frames through the blocks with load, and their frames were stepped:
    // each camera starts on its first tick, so at least one frame a block each.
    let filmed = &report["filmed_round_trips"];
    assert!(
        filmed["cameras"]["p50_us"].as_u64().unwrap() > 0,
        "{filmed}"
    );
    assert_eq!(filmed["camera_count"], 4, "{filmed}");
    assert!(
        filmed["frames_stepped"].as_u64().unwrap() >= 4 * 10,
        "{filmed}"
    );
    let dashboards = report["dashboard_fleets"].as_array().unwrap();
    let viewing: Vec<&str> = dashboards
        .iter()
        .map(|f| f["viewing"].as_str().unwrap())
        .collect();
    assert_eq!(viewing, ["none", "list", "every-session"], "{report}");
    assert_eq!(dashboards[0]["viewer_events"], 0);
    for f in &dashboards[1..] {
        assert!(f["viewer_events"].as_u64().unwrap() > 0, "{f}");
    }
    // The recorded fleets alternate unrecorded and recorded runs, and the recorded ones wrote.
    let recorded = report["recorded_fleets"].as_array().unwrap();
    let flags: Vec<bool> = recorded
        .iter()
        .map(|f| f["recorded"].as_bool().unwrap())
        .collect();
    assert_eq!(flags, [false, true, false, true], "{report}");
    for f in recorded {
        let bytes = f["recorded_bytes"].as_u64().unwrap();
        assert_eq!(bytes > 0, f["recorded"] == true, "{f}");
        assert_eq!(f["lost"], 0, "{f}");
    }
    // The spread fleets: one service, then two replicating often and as good as never, then
    // two with ownership on etcd; the sessions were served (nothing lost), and the
    // replicating pairs replicated.
    let spread = report["spread_fleets"].as_array().unwrap();
    let services: Vec<(u64, bool)> = spread
        .iter()
        .map(|f| {
            let s = &f["spread"];
            (
                s["services"].as_u64().unwrap(),
                s["etcd"].as_bool().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        services,
        [(1, false), (2, false), (2, false), (2, true)],
        "{report}"
    );
    for f in spread {
        assert_eq!(f["lost"], 0, "{f}");
        assert!(f["service_steps"].as_u64().unwrap() > 0, "{f}");
    }
    // An hour's interval sends, at most, the one replica each session gets when it is created
    // (if that falls into the measured run).
    let robots = spread[2]["robots"].as_u64().unwrap();
    assert!(
        spread[1]["replicas_sent"].as_u64().unwrap() > robots,
        "{report}"
    );
    assert!(
        spread[2]["replicas_sent"].as_u64().unwrap() <= robots,
        "{report}"
    );
    assert!(
        spread[3]["replicas_sent"].as_u64().unwrap() > robots,
        "{report}"
    );
    let _ = std::fs::remove_dir_all(dir);
}
