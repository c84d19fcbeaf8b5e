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
        ..proto::Limits::default()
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

/// The observer scenario (0.5 px of noise) with and without motion shaping, on the PUMA
/// 560. Both say `converged` at the goal, at every step once there, and never before the
/// true error is below the tolerance. With shaping each twist changes from the last by at
/// most the acceleration limit, the joints' peak accelerations fall, and it still
/// converges, a little later.
#[tokio::test(flavor = "multi_thread")]
async fn the_observer_says_converged_under_noise_and_shaping_smooths_the_arm() {
    let (service, client) = service().await;
    let free = Scenario::load("observer").unwrap();
    let shaped = Scenario::load("observer-shaped").unwrap();
    let limit = shaped.session.limits.acceleration.unwrap();
    assert_eq!(free.session.limits.acceleration, None);
    let run_free = servo_fast(&client, "free", &free).await;
    let run_shaped = servo_fast(&client, "shaped", &shaped).await;
    for run in [&run_free, &run_shaped] {
        let name = &run.summary.scenario;
        let tolerance = free.session.convergence_tolerance;
        for r in &run.records {
            if r.status == "converged" {
                assert!(
                    r.true_rms_px < tolerance,
                    "{name}, t {}: {} px",
                    r.t,
                    r.true_rms_px
                );
            }
        }
        // From a second after the true error settled, every step says so.
        let settled = run.summary.time_to_converge.unwrap() + 1.0;
        let after: Vec<&str> = run
            .records
            .iter()
            .filter(|r| r.t >= settled)
            .map(|r| r.status.as_str())
            .collect();
        assert!(after.len() > 100, "{name}");
        assert!(after.iter().all(|s| *s == "converged"), "{name}: {after:?}");
    }
    let a = &run_free.summary;
    let b = &run_shaped.summary;
    assert!(a.converged && b.converged, "{}\n{}", a.line(), b.line());
    let peak = |s: &[f64; 6]| s.iter().copied().fold(0.0, f64::max);
    let (pa, pb) = (
        peak(&a.peak_joint_acceleration),
        peak(&b.peak_joint_acceleration),
    );
    assert!(
        pb < pa / 3.0,
        "peak joint accelerations {pa} -> {pb} rad/s^2"
    );
    let (ta, tb) = (a.time_to_converge.unwrap(), b.time_to_converge.unwrap());
    assert!(tb >= ta && tb < 2.0 * ta, "converged in {ta} s -> {tb} s");
    let mut last = proto::Twist::ZERO;
    for r in &run_shaped.records {
        let change = |x: [f64; 3], y: [f64; 3]| {
            (0..3).map(|i| (x[i] - y[i]).powi(2)).sum::<f64>().sqrt() / 0.08
        };
        assert!(change(r.twist.linear, last.linear) <= limit.linear * 1.000001);
        assert!(change(r.twist.angular, last.angular) <= limit.angular * 1.000001);
        last = r.twist;
    }
    client.close().await;
    service.shutdown().await.unwrap();
}

/// The arm takes its twists in the tool's frame (its flange) or its base's, as a real
/// arm's interface does, through its own Jacobian, and sends its measured velocity in the
/// same frame; the camera sits off the flange. It converges as on camera twists.
#[tokio::test(flavor = "multi_thread")]
async fn the_arm_converges_on_tool_and_base_twists_as_on_camera_twists() {
    let (service, client) = service().await;
    let mut runs = Vec::new();
    for frame in proto::TwistFrame::ALL {
        let mut s = Scenario::load("observer").unwrap();
        s.hand_eye = sim_robot::scenario::HandEye {
            translation: [0.03, -0.02, 0.06],
            rpy: [0.05, -0.1, 0.4],
        };
        s.session.twist_frame = frame;
        let outcome = servo_fast(&client, &format!("frame-{}", frame.as_str()), &s).await;
        let summary = outcome.summary;
        assert!(summary.converged, "{frame:?}: {}", summary.line());
        assert_eq!((summary.rejected, summary.timeouts), (0, 0), "{frame:?}");
        assert!(
            summary.final_depth_error_percent.unwrap() < 1.0,
            "{frame:?}: {}",
            summary.line()
        );
        runs.push((frame, summary.time_to_converge.unwrap()));
    }
    let camera = runs[0].1;
    for (frame, t) in &runs[1..] {
        assert!(
            (t - camera).abs() <= 0.2 * camera,
            "{frame:?}: converged in {t} s, on camera twists in {camera} s"
        );
    }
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

/// `sim-robot eval --camera images --quick`'s size: through rendered frames and the
/// detector, each law converges as often as on exact points, within 1.1x their steps, and
/// the corners it is given are found to a tenth of a pixel.
#[test]
fn through_frames_the_loop_converges_as_on_exact_points() {
    use sim_robot::eval_frames as frames;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let pairs = frames::evaluate(frames::QUICK_STARTS, 7, threads, &|_| {});
    assert_eq!(
        pairs.len(),
        frames::QUICK_STARTS * frames::conditions().len() * frames::LAWS.len()
    );
    for p in &pairs {
        assert_eq!(p.frames.converged, p.points.converged, "{p:?}");
        if let (Some(f), Some(e)) = (p.frames.steps, p.points.steps) {
            assert!(f as f64 <= 1.1 * e as f64 + 1.0, "{p:?}");
        }
        assert!(p.points.converged, "{p:?}");
        assert!(p.frames.median_corner_error < 0.1, "{p:?}");
        assert_eq!(p.points.median_corner_error, 0.0, "{p:?}");
        // Seeded from the tags' poses, the observer starts within a per cent or two of the
        // true depths instead of 50 % off, and converges as a cold start does.
        assert!(p.seeded.converged, "{p:?}");
        if p.law == "observer" {
            assert!((p.frames.first_depth_error - 50.0).abs() < 1e-6, "{p:?}");
            assert!(p.seeded.first_depth_error < 2.0, "{p:?}");
        }
    }
    let summaries = frames::summaries(&pairs);
    let table = frames::table(&summaries);
    for law in frames::LAWS {
        assert!(table.contains(&format!("| {law} | frames |")), "{table}");
        assert!(
            table.contains(&format!("| {law} | frames, seeded |")),
            "{table}"
        );
    }
}

/// The `tag` scenario through the in-process service: the camera's frames, through its
/// lens, are what the service servoes on; the points it reports are where the tags'
/// corners really are, and the run converges as on the exact corners.
#[tokio::test(flavor = "multi_thread")]
async fn the_tag_scenario_servoes_on_frames_as_on_exact_corners() {
    let (service, client) = service().await;
    let mut s = Scenario::load("tag").unwrap();
    s.duration = 8.0;
    s.camera.distortion = Some(proto::Distortion {
        k1: -0.2,
        k2: 0.05,
        p1: 5e-4,
        p2: -2e-4,
        k3: 0.0,
    });
    let frames = servo_fast(&client, "frames", &s).await;
    let mut exact = s.clone();
    exact.render.images = false;
    let points = servo_fast(&client, "points", &exact).await;
    assert!(frames.summary.converged && points.summary.converged);
    let (tf, tp) = (
        frames.summary.time_to_converge.unwrap(),
        points.summary.time_to_converge.unwrap(),
    );
    assert!(tf <= 1.1 * tp, "frames {tf} s, points {tp} s");
    assert!(
        frames.summary.final_true_rms_px < 0.1,
        "{:?}",
        frames.summary
    );
    // What the service found is where the corners are, frame after frame.
    let mut off: Vec<f64> = frames
        .records
        .iter()
        .flat_map(|r| r.points.iter().zip(&r.true_points))
        .map(|(p, t)| match (p, t) {
            (Some(p), Some(t)) => (p[0] - t[0]).hypot(p[1] - t[1]),
            _ => f64::INFINITY,
        })
        .collect();
    off.sort_by(f64::total_cmp);
    let (median, p99) = (off[off.len() / 2], off[off.len() * 99 / 100]);
    assert!(
        median < 0.05 && p99 < 0.3,
        "median {median} px, p99 {p99} px"
    );
    let (image, found) = frames
        .first_frame
        .as_ref()
        .expect("the first frame is kept");
    assert_eq!((image.width(), image.height()), (640, 480));
    assert!(found.iter().all(Option::is_some), "{found:?}");
    let info = client.state("frames").await.unwrap();
    let counts = info.frames.expect("frame counts");
    assert_eq!(counts.received, frames.records.len() as u64);
    assert_eq!(counts.stepped, counts.received);
    assert_eq!(counts.dropped + counts.refused, 0);
    client.close().await;
    service.shutdown().await.unwrap();
}
