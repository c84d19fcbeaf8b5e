//! What a real deployment survives: a robot that disappears, the service restarting in the
//! middle of servoing, and a burst of invalid messages. The robot stops safely, the session
//! resumes, nothing is lost.

use std::io::BufRead;
use std::time::Duration;

use proto::Liveness;
use servo_client::{Client, ZenohOptions};
use servo_e2e::*;

async fn steps(client: &Client, id: &str) -> u64 {
    client.state(id).await.map(|s| s.steps).unwrap_or(0)
}

fn records(out: &std::path::Path, scenario: &str) -> Vec<serde_json::Value> {
    let file = std::fs::File::open(out.join(format!("{scenario}.jsonl"))).expect("step log");
    std::io::BufReader::new(file)
        .lines()
        .map(|l| serde_json::from_str(&l.unwrap()).unwrap())
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_restart_and_a_burst_of_garbage_during_servoing_are_survived() {
    let dir = temp_dir("restart");
    let store = dir.join("sessions.redb");
    let (hp, zp) = (free_port(), free_port());
    let first = server(hp, zp, Some(&store));
    let http = Client::http(&first.http, None).unwrap();
    let zenoh_endpoint = first.zenoh.clone();
    let out = dir.join("run");
    // Real time at 12.5 Hz: the outage below lasts for real.
    let robot = robot(
        &[
            "--scenario",
            "paper-fig2",
            "--zenoh-connect",
            &zenoh_endpoint,
            "--session",
            "arm",
            "--duration",
            "20",
        ],
        &out,
    );
    assert!(
        eventually(Duration::from_secs(30), async || steps(&http, "arm").await
            >= 10)
        .await,
        "servoing started"
    );

    // A burst of invalid messages on the robot's own keys, over both doors.
    let vandal = Client::zenoh(&ZenohOptions::connect(zenoh_endpoint.clone()))
        .await
        .unwrap();
    let session = vandal.zenoh_transport().unwrap().session().clone();
    for i in 0..200u64 {
        let payload = match i % 4 {
            0 => "not json".to_string(),
            1 => format!("{{\"seq\": {}, \"points\": [[1, 2]]}}", 1_000_000 + i),
            2 => "{\"seq\": 3}".to_string(),
            _ => "[".to_string(),
        };
        session
            .put("servo/sessions/arm/features", payload)
            .await
            .unwrap();
    }
    for _ in 0..50 {
        let bad = proto::Measurement {
            seq: 9_000_000,
            points: vec![Some([f64::MAX, 0.0])],
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        assert!(
            http.step("arm", &bad, Duration::from_secs(2))
                .await
                .is_err()
        );
    }
    // 50 wrong point counts over zenoh and 50 over HTTP reach the session (the rest is not
    // even JSON of a measurement); zenoh's may still be on their way.
    assert!(
        eventually(Duration::from_secs(10), async || http
            .state("arm")
            .await
            .unwrap()
            .rejected
            >= 100)
        .await,
        "the refusals were counted: {}",
        http.state("arm").await.unwrap().rejected
    );
    let before = http.state("arm").await.unwrap();
    vandal.close().await;

    // The service dies in the middle of servoing, and comes back on the same ports.
    first.process.signal("-KILL");
    drop(first);
    // The outage itself, not a wait for a condition: long enough for the robot, stepping
    // every 80 ms, to miss several twists.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let second = server(hp, zp, Some(&store));
    let status = robot
        .wait(Duration::from_secs(120))
        .expect("sim-robot finished");
    assert!(status.success(), "sim-robot: {status}");
    let s = summary(&out, "paper-fig2");
    assert!(
        s["timeouts"].as_u64().unwrap() > 0,
        "the robot noticed the outage: {s}"
    );
    assert_eq!(s["converged"], true, "{s}");
    assert!(s["final_rms_px"].as_f64().unwrap() < 0.5, "{s}");
    // While no twist came, the arm did not move.
    let log = records(&out, "paper-fig2");
    let stopped: Vec<&serde_json::Value> =
        log.iter().filter(|r| r["status"] == "no_twist").collect();
    assert!(!stopped.is_empty());
    for r in stopped {
        assert!(
            r["qd"]
                .as_array()
                .unwrap()
                .iter()
                .all(|v| v.as_f64() == Some(0.0)),
            "moving without twists: {r}"
        );
    }
    // Nothing was lost: the session came back with its configuration and set-point.
    let http = Client::http(&second.http, None).unwrap();
    let after = http.state("arm").await.unwrap();
    assert_eq!(after.config, before.config);
    assert_eq!(after.setpoint, before.setpoint);
    drop(second);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_that_disappears_leaves_a_stale_session_that_resumes() {
    let dir = temp_dir("vanish");
    let server = server(free_port(), free_port(), None);
    let http = Client::http(&server.http, None).unwrap();
    let robot = robot(
        &[
            "--scenario",
            "paper-fig2",
            "--zenoh-connect",
            &server.zenoh,
            "--session",
            "arm2",
            "--duration",
            "20",
        ],
        &dir.join("a"),
    );
    // Long enough for the estimates to have moved away from their initial values.
    assert!(
        eventually(Duration::from_secs(30), async || steps(&http, "arm2").await
            >= 25)
        .await
    );
    assert_eq!(http.state("arm2").await.unwrap().liveness, Liveness::Active);
    robot.signal("-KILL");
    let _ = robot.wait(Duration::from_secs(10));
    assert!(
        eventually(Duration::from_secs(5), async || http
            .state("arm2")
            .await
            .unwrap()
            .liveness
            == Liveness::Stale)
        .await,
        "the session went stale"
    );
    let stale = http.state("arm2").await.unwrap();
    // A new robot attaches to the session as it is, and servos it to the goal: the same
    // session (its steps go on counting), with the estimates the first robot left.
    let again = servo_e2e::robot(
        &[
            "--scenario",
            "paper-fig2",
            "--zenoh-connect",
            &server.zenoh,
            "--session",
            "arm2",
            "--attach",
            "--fast",
        ],
        &dir.join("b"),
    );
    assert!(
        again
            .wait(Duration::from_secs(300))
            .expect("finished")
            .success()
    );
    assert_eq!(summary(&dir.join("b"), "paper-fig2")["converged"], true);
    let after = http.state("arm2").await.unwrap();
    let log = records(&dir.join("b"), "paper-fig2");
    let stepped = log
        .iter()
        .filter(|r| r["status"] != "rejected" && r["status"] != "no_twist")
        .count() as u64;
    assert_eq!(
        after.steps,
        stale.steps + stepped,
        "the session went on, it was not made anew"
    );
    assert_eq!(after.config, stale.config);
    // Its first step started from the estimates the first robot left, not from the
    // configuration's initial depths.
    let first: Vec<f64> = log[0]["estimated_depths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_f64().unwrap())
        .collect();
    let left: Vec<f64> = stale.depths.iter().map(|d| d.unwrap()).collect();
    let initial = match &stale.config.law {
        proto::LawConfig::Adaptive(a) => a
            .initial_depths
            .clone()
            .unwrap_or_else(|| vec![a.initial_depth; left.len()]),
        other => panic!("paper-fig2 runs the paper's law: {other:?}"),
    };
    let distance =
        |a: &[f64], b: &[f64]| -> f64 { a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() };
    assert!(
        distance(&first, &left) < 0.25 * distance(&left, &initial),
        "resumed from the estimates left: {first:?} against {left:?} (initial {initial:?})"
    );
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
