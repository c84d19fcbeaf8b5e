//! The simulated robot through an in-process service: limits respected at every step,
//! points that leave the image reported missing, and a robot that stops without twists.

use std::time::Duration;

use nalgebra::{Isometry3, Translation3};
use servo_client::{Client, ZenohOptions};
use servo_server::service::Service;
use sim_robot::noise::Gaussian;
use sim_robot::puma560::QD_MAX;
use sim_robot::run::{Pace, Setup, run};
use sim_robot::scenario::Scenario;

async fn service() -> (Service, Client) {
    let port = servo_testkit::free_port();
    let mut s = servo_server::settings::Settings::loopback(0, port);
    s.http.enabled = false;
    let service = Service::start(&s).await.unwrap();
    let client = Client::zenoh(&ZenohOptions::connect(servo_testkit::zenoh_endpoint(port)))
        .await
        .unwrap();
    (service, client)
}

/// The scenario `s` configured as session `id` and run as fast as the service answers.
async fn servo_fast(client: &Client, id: &str, s: &Scenario) -> sim_robot::run::Outcome {
    run(
        client,
        id,
        s,
        Setup::Configure,
        Pace::Fast,
        Duration::from_secs(5),
    )
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn joint_velocity_limits_hold_at_every_step() {
    let (service, client) = service().await;
    let mut s = Scenario::load("known-depth").unwrap();
    // Gains and camera limits far beyond what the arm can follow.
    s.session.sigma = 1.5;
    s.session.limits = proto::Limits {
        max_linear: 5.0,
        max_angular: 20.0,
    };
    s.duration = 3.0;
    let outcome = servo_fast(&client, "fast-arm", &s).await;
    assert!(
        outcome.summary.velocity_limit_hits > 0,
        "the limits were reached"
    );
    for r in &outcome.records {
        for (i, (qd, max)) in r.qd.iter().zip(QD_MAX).enumerate() {
            assert!(
                qd.abs() <= max * (1.0 + 1e-12),
                "t {}: joint {i} at {qd} rad/s",
                r.t
            );
        }
    }
    for (peak, max) in outcome.summary.peak_joint_speed.iter().zip(QD_MAX) {
        assert!(*peak <= max * (1.0 + 1e-12));
    }
    client.close().await;
    service.shutdown().await.unwrap();
}

#[test]
fn points_outside_the_image_or_behind_are_missing() {
    let s = Scenario::load("paper-fig2").unwrap();
    let object = s.object_in_world();
    let goal = s.camera_pose(&s.robot.goal);
    let mut noise = Gaussian::new(1, 0.0);
    let (all, depths) = s.camera.observe(&goal, &object, &mut noise);
    assert!(all.iter().all(Option::is_some));
    assert!(depths.iter().all(|z| (0.2..0.34).contains(z)));
    // Slide the camera sideways: the points on one side leave the image.
    let aside = goal * Isometry3::from_parts(Translation3::new(0.09, 0.0, 0.0), Default::default());
    let (partial, _) = s.camera.observe(&aside, &object, &mut noise);
    let missing = partial.iter().filter(|p| p.is_none()).count();
    assert!(
        missing > 0 && missing < object.len(),
        "{missing} of {} missing",
        object.len()
    );
    for p in partial.iter().flatten() {
        assert!(
            (0.0..640.0).contains(&p[0]) && (0.0..480.0).contains(&p[1]),
            "never clamped: {p:?}"
        );
    }
    // Turn it around: everything is behind.
    let behind = goal * Isometry3::rotation(nalgebra::Vector3::new(0.0, std::f64::consts::PI, 0.0));
    assert!(
        s.camera
            .observe(&behind, &object, &mut noise)
            .0
            .iter()
            .all(Option::is_none)
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn servoing_goes_on_with_points_out_of_view() {
    let (service, client) = service().await;
    let mut s = Scenario::load("known-depth").unwrap();
    // Start far enough aside that some points begin out of the image.
    s.robot.start[0] += 0.05;
    s.duration = 12.0;
    let outcome = servo_fast(&client, "partial", &s).await;
    let first = &outcome.records[0];
    assert!(
        first.points.iter().any(Option::is_none),
        "some points start out of view"
    );
    assert!(
        outcome
            .records
            .last()
            .unwrap()
            .points
            .iter()
            .all(Option::is_some),
        "all back in view"
    );
    assert!(outcome.summary.converged, "{}", outcome.summary.line());
    client.close().await;
    service.shutdown().await.unwrap();
}

/// The service goes away in the middle of a run: from the first measurement that gets no
/// twist on, every joint is at rest and the arm does not move.
#[tokio::test(flavor = "multi_thread")]
async fn without_twists_the_arm_stops() {
    let (service, client) = service().await;
    let mut s = Scenario::load("paper-fig2").unwrap();
    s.duration = 2.0;
    let robot = tokio::spawn(async move {
        run(
            &client,
            "silent",
            &s,
            Setup::Configure,
            Pace::RealTime,
            Duration::from_millis(40),
        )
        .await
    });
    let engine = service.engine.clone();
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while engine.info("silent").map_or(0, |i| i.steps) < 5 {
        assert!(
            std::time::Instant::now() < deadline,
            "the robot never stepped"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    service.shutdown().await.unwrap();
    let outcome = robot.await.unwrap().unwrap();
    let records = &outcome.records;
    let silent = records
        .iter()
        .position(|r| r.status == "no_twist")
        .expect("measurements after the service went away get no twist");
    assert!(silent >= 5 && silent < records.len());
    assert!(
        records[..silent]
            .iter()
            .any(|r| r.qd.iter().any(|v| *v != 0.0)),
        "the arm was moving before"
    );
    for (before, r) in records[silent - 1..].iter().zip(&records[silent..]) {
        assert_eq!(r.status, "no_twist", "t {}", r.t);
        assert_eq!(r.qd, [0.0; 6], "t {}: a joint moved", r.t);
        assert_eq!(r.q, before.q, "t {}: the arm moved", r.t);
    }
    assert_eq!(outcome.summary.timeouts as usize, records.len() - silent);
}

#[tokio::test(flavor = "multi_thread")]
async fn paper_fig2_keeps_every_point_in_view_from_start_to_goal() {
    let (service, client) = service().await;
    let s = Scenario::load("paper-fig2").unwrap();
    let outcome = servo_fast(&client, "in-view", &s).await;
    assert_eq!(outcome.records.len(), 250);
    for r in &outcome.records {
        assert!(
            r.points.iter().all(Option::is_some),
            "t {}: a point left the image",
            r.t
        );
        for (z, estimate) in r.true_depths.iter().zip(&r.estimated_depths) {
            assert!(estimate.is_some(), "t {}: an estimate is missing", r.t);
            assert!((0.2..0.34).contains(z));
        }
    }
    // The initial estimates are 0.2 m, up to 50 % from the true depths.
    let worst = outcome.records[0]
        .true_depths
        .iter()
        .map(|z| (z - 0.2) / 0.2)
        .fold(0.0, f64::max);
    assert!(
        worst > 0.4 && worst <= 0.65,
        "largest initial error {worst}"
    );
    client.close().await;
    service.shutdown().await.unwrap();
}

/// `sim-robot eval --quick`'s size: the observer converges at least as often as every law
/// that does not know the depths, about as fast as the one that does, and learns the depths
/// to within 5 % (median, 0.5 px of noise, starts that moved 2 cm across the rays).
#[test]
fn the_evaluation_ranks_the_observer_with_known_depth() {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let evaluation =
        sim_robot::eval::evaluate(sim_robot::eval::QUICK_STARTS, 2026, threads, &|_| {});
    let summaries = evaluation.summaries();
    let of = |law: &str| summaries.iter().find(|s| s.law == law).unwrap().clone();
    let (observer, known) = (of("observer"), of("known_depth"));
    assert_eq!(observer.runs, 8 * sim_robot::eval::QUICK_STARTS);
    for other in ["fixed_current", "fixed_desired", "fixed_mean", "adaptive"] {
        assert!(
            observer.success_rate >= of(other).success_rate,
            "observer {} vs {other} {}",
            observer.success_rate,
            of(other).success_rate
        );
    }
    let (o, k) = (observer.median_steps.unwrap(), known.median_steps.unwrap());
    assert!(o <= 1.1 * k, "median steps: observer {o}, known depth {k}");
    let e = observer.noisy_depth_error.unwrap();
    assert!(e <= 5.0, "median depth error with noise {e} %");
    // The table has a row per law.
    let table = evaluation.table();
    for law in sim_robot::eval::LAWS {
        assert!(table.contains(&format!("| {law} |")), "{table}");
    }
}
