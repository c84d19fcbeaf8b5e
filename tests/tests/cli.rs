//! The `servo` command as a user runs it: a spawned process against a real service on
//! loopback; its output and its exit codes.

use std::process::{Command, Output};
use std::time::Duration;

use servo_server::service::Service;
use servo_server::settings::Settings;
use servo_testkit::free_port;

async fn servo(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        Command::new(servo_e2e::binary("servo"))
            .args(&args)
            .output()
            .expect("servo runs")
    })
    .await
    .unwrap()
}

fn text(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

#[tokio::test(flavor = "multi_thread")]
async fn the_cli_over_both_doors() {
    let (hp, zp) = (free_port(), free_port());
    let s = Settings::loopback(hp, zp);
    let service = Service::start(&s).await.unwrap();
    let dir = std::env::temp_dir().join(format!("servo-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let toml = dir.join("session.toml");
    std::fs::write(
        &toml,
        "id = \"cam1\"\npoints = 4\nsigma = 0.2\n[camera]\nfx = 800.0\nfy = 800.0\ncx = 320.0\ncy = 240.0\n[law]\nkind = \"fixed_depth\"\ndepth = 0.4\n",
    )
    .unwrap();
    let points = dir.join("points.json");
    std::fs::write(&points, "[[280, 200], [360, 205], [355, 285], [275, 280]]").unwrap();
    let bad = dir.join("bad.json");
    std::fs::write(&bad, "{\"points\": [[1, 2]]}").unwrap();

    let http = format!("http://127.0.0.1:{hp}");
    let zenoh = format!("tcp/127.0.0.1:{zp}");
    let with = |door: &[&str], rest: &[&str]| {
        door.iter()
            .chain(rest)
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
    };
    let h = ["--http", http.as_str()];
    let z = ["--zenoh-connect", zenoh.as_str()];
    // `--zenoh`, the old name of the flag, still works.
    let old_z = ["--zenoh", zenoh.as_str()];

    let out = servo(with(&h, &["create", "--file", toml.to_str().unwrap()])).await;
    assert!(out.status.success(), "{out:?}");
    assert_eq!(text(&out).trim(), "created cam1");
    let out = servo(with(
        &z,
        &["setpoint", "cam1", "--file", points.to_str().unwrap()],
    ))
    .await;
    assert!(out.status.success(), "{out:?}");

    let out = servo(with(&h, &["sessions"])).await;
    let table = text(&out);
    assert!(table.starts_with("ID"), "{table}");
    assert!(
        table.lines().nth(1).unwrap().starts_with("cam1") && table.contains("fixed_depth"),
        "{table}"
    );

    let out = servo(with(&old_z, &["--json", "show", "cam1"])).await;
    let info: proto::SessionInfo =
        serde_json::from_slice(&out.stdout).expect("show --json is a SessionInfo");
    assert_eq!(info.setpoint.unwrap()[1], [360.0, 205.0]);
    assert_eq!(info.config.sigma, 0.2);

    // watch (over zenoh): two steps made by a robot over HTTP while it runs. The process is
    // killed if it has not ended by the end of the loop, so nothing here can hang.
    let mut watch = Command::new(servo_e2e::binary("servo"))
        .args(with(&z, &["--json", "watch", "cam1", "--count", "2"]))
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let robot = servo_client::Client::http(&http, None).unwrap();
    let mut got = None;
    for seq in 0..100u64 {
        let m = proto::Measurement {
            seq,
            points: vec![
                Some([285.0, 201.0]),
                Some([362.0, 207.0]),
                Some([356.0, 287.0]),
                Some([277.0, 283.0]),
            ],
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        robot
            .step("cam1", &m, Duration::from_secs(2))
            .await
            .unwrap();
        if let Some(status) = watch.try_wait().unwrap() {
            got = Some(status);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let Some(status) = got else {
        let _ = watch.kill();
        let _ = watch.wait();
        panic!("watch did not end after two steps");
    };
    assert!(status.success(), "{status:?}");
    let mut printed = String::new();
    std::io::Read::read_to_string(&mut watch.stdout.take().unwrap(), &mut printed).unwrap();
    let lines: Vec<proto::StepResult> = printed
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert!(lines[0].seq < lines[1].seq);

    // One measurement by hand (`servo step`), over both doors; then every text view spells
    // statuses and liveness as the wire does.
    let m = dir.join("m.json");
    std::fs::write(
        &m,
        r#"{"seq": 1000, "points": [[286, 202], [363, 208], [357, 288], [278, 284]]}"#,
    )
    .unwrap();
    let out = servo(with(&h, &["step", "cam1", "--file", m.to_str().unwrap()])).await;
    assert!(out.status.success(), "{out:?}");
    assert!(text(&out).starts_with("tracking: v = ("), "{}", text(&out));
    std::fs::write(
        &m,
        r#"{"seq": 1001, "points": [[286, 202], [363, 208], [357, 288], [278, 284]]}"#,
    )
    .unwrap();
    let out = servo(with(
        &z,
        &["--json", "step", "cam1", "--file", m.to_str().unwrap()],
    ))
    .await;
    let stepped: proto::StepResult =
        serde_json::from_slice(&out.stdout).expect("step --json is a StepResult");
    assert_eq!(stepped.seq, Some(1001));
    let out = servo(with(&h, &["step", "cam1", "--file", bad.to_str().unwrap()])).await;
    assert_eq!(out.status.code(), Some(1), "not a measurement: {out:?}");
    let shown = text(&servo(with(&h, &["show", "cam1"])).await);
    assert!(shown.contains("status       tracking\n"), "{shown}");
    assert!(shown.contains("liveness     active\n"), "{shown}");
    let table = text(&servo(with(&h, &["sessions"])).await);
    assert!(
        table.contains(" active ") && table.contains(" tracking "),
        "{table}"
    );
    let steps = text(&servo(with(&h, &["history", "cam1", "--last", "2"])).await);
    assert_eq!(steps.matches(" tracking ").count(), 2, "{steps}");

    // Exit codes.
    let code = |o: &Output| o.status.code().unwrap();
    assert_eq!(code(&servo(with(&h, &["show", "nobody"])).await), 4);
    assert_eq!(code(&servo(with(&z, &["delete", "nobody"])).await), 4);
    let rejected = servo(with(
        &h,
        &["setpoint", "cam1", "--file", bad.to_str().unwrap()],
    ))
    .await;
    assert_eq!(code(&rejected), 5);
    assert!(
        String::from_utf8_lossy(&rejected.stderr).contains("expected 4 points"),
        "{rejected:?}"
    );
    assert_eq!(
        code(&servo(with(&h, &["create", "--file", "/no/such/file.toml"])).await),
        1
    );
    let nowhere = format!("http://127.0.0.1:{}", free_port());
    let down = servo(vec!["--http".into(), nowhere, "sessions".into()]).await;
    assert_eq!(code(&down), 3);
    assert!(
        String::from_utf8_lossy(&down.stderr).contains("unreachable"),
        "{down:?}"
    );
    assert_eq!(code(&servo(vec!["frobnicate".into()]).await), 2);

    let out = servo(with(&h, &["delete", "cam1"])).await;
    assert!(out.status.success());
    assert!(text(&servo(with(&h, &["--json", "sessions"])).await).contains("\"sessions\": []"));
    service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// A PNG of tag `id` (0.1 m) at `z` m facing a 640 x 480 camera of focal 600 px, and
/// where its corners are.
fn goal_png(id: u32, z: f64) -> (Vec<u8>, Vec<[f64; 2]>) {
    use servo_vision::render::{Camera, PlacedTag, Renderer, Scene};
    let renderer = Renderer::new(
        Camera {
            intrinsics: servo_law::Intrinsics::new(600.0, 600.0, 319.5, 239.5).unwrap(),
            distortion: servo_law::Distortion::default(),
            width: 640,
            height: 480,
        },
        servo_vision::FamilyKind::Tag36h11,
    );
    let tag = PlacedTag {
        id,
        size: 0.1,
        rotation: *nalgebra::Rotation3::from_euler_angles(0.1, -0.1, 0.2).matrix(),
        translation: nalgebra::Vector3::new(0.01, -0.02, z),
    };
    let corners = tag
        .corners()
        .iter()
        .map(|p| renderer.project(p).unwrap())
        .collect();
    let scene = Scene {
        family: servo_vision::FamilyKind::Tag36h11,
        tags: vec![tag],
        background: 120.0,
        white: 225.0,
        black: 25.0,
    };
    let image = renderer.render(&scene, 1.0, 5);
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, 640, 480);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().unwrap();
    writer.write_image_data(image.pixels()).unwrap();
    writer.finish().unwrap();
    (out, corners)
}

#[tokio::test(flavor = "multi_thread")]
async fn servo_teach_sets_the_set_point_from_a_goal_image_over_both_doors() {
    let (hp, zp) = (free_port(), free_port());
    let service = Service::start(&Settings::loopback(hp, zp)).await.unwrap();
    let http = format!("http://127.0.0.1:{hp}");
    let zenoh = format!("tcp/127.0.0.1:{zp}");
    let dir = std::env::temp_dir().join(format!("servo-cli-teach-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let client = servo_client::Client::http(&http, None).unwrap();
    let config: proto::SessionConfig = serde_json::from_value(serde_json::json!({
        "id": "cam",
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5},
        "features": {"kind": "apriltag", "tags": [{"id": 7, "size": 0.1}]},
    }))
    .unwrap();
    client.create(&config).await.unwrap();

    for (door, z) in [
        (["--http", http.as_str()], 0.45),
        (["--zenoh-connect", zenoh.as_str()], 0.5),
    ] {
        let (png, corners) = goal_png(7, z);
        let file = dir.join(format!("goal-{z}.png"));
        std::fs::write(&file, png).unwrap();
        let mut args: Vec<String> = door.iter().map(|s| s.to_string()).collect();
        args.extend(["--json", "teach", "cam", "--image"].map(String::from));
        args.push(file.display().to_string());
        let out = servo(args).await;
        assert!(out.status.success(), "{out:?}");
        let taught: proto::SetpointAccepted = serde_json::from_slice(&out.stdout).unwrap();
        for (got, want) in taught.points.iter().zip(&corners) {
            assert!(
                (got[0] - want[0]).hypot(got[1] - want[1]) < 0.15,
                "{taught:?} {corners:?}"
            );
        }
        assert_eq!(
            client.state("cam").await.unwrap().setpoint.unwrap(),
            taught.points
        );
    }

    // Without --json it says what it set; a goal image without the tag is refused (exit 5);
    // a file that is no image is refused before anything is sent (exit 1).
    let (png, _) = goal_png(7, 0.4);
    let file = dir.join("goal.png");
    std::fs::write(&file, png).unwrap();
    let h = |rest: &[&str]| {
        let mut args = vec!["--http".to_string(), http.clone()];
        args.extend(rest.iter().map(|s| s.to_string()));
        args
    };
    let out = servo(h(&["teach", "cam", "--image", file.to_str().unwrap()])).await;
    assert!(text(&out).starts_with("set-point of cam set: ("), "{out:?}");
    let (png, _) = goal_png(3, 0.4);
    let wrong = dir.join("wrong.png");
    std::fs::write(&wrong, png).unwrap();
    let out = servo(h(&["teach", "cam", "--image", wrong.to_str().unwrap()])).await;
    assert_eq!(out.status.code(), Some(5), "{out:?}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("tag 7"),
        "{out:?}"
    );
    let not_image = dir.join("goal.txt");
    std::fs::write(&not_image, "hello").unwrap();
    let out = servo(h(&["teach", "cam", "--image", not_image.to_str().unwrap()])).await;
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a PNG or JPEG"),
        "{out:?}"
    );
    service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

fn box_points(shift: f64) -> Vec<Option<[f64; 2]>> {
    [[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]]
        .iter()
        .map(|[x, y]| Some([800.0 * (x + shift) / 0.4 + 320.0, 800.0 * y / 0.4 + 240.0]))
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn servo_record_then_replay_gives_back_the_twists_and_survives_a_cut_file() {
    let (hp, zp) = (free_port(), free_port());
    let service = Service::start(&Settings::loopback(hp, zp)).await.unwrap();
    let http = format!("http://127.0.0.1:{hp}");
    let dir = std::env::temp_dir().join(format!("servo-cli-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let client = servo_client::Client::http(&http, None).unwrap();
    let mut config = proto::SessionConfig::new(servo_testkit::camera(), 4);
    config.id = Some("rec".into());
    config.setpoint = Some(box_points(0.0).into_iter().flatten().collect());
    client.create(&config).await.unwrap();

    // Built before the recorder is started, so that the wait below is for it alone.
    tokio::task::spawn_blocking(|| servo_e2e::binary("servo"))
        .await
        .unwrap();
    // `servo record` joins before the first step and stops after 40.
    let file = dir.join("rec.mcap");
    let recorder = {
        let args = vec![
            "--http".to_string(),
            http.clone(),
            "record".into(),
            "rec".into(),
            "--out".into(),
            file.display().to_string(),
            "--steps".into(),
            "40".into(),
        ];
        tokio::spawn(servo(args))
    };
    let watched = async {
        for _ in 0..250 {
            if client.state("rec").await.is_ok()
                && servo_testkit::metric(&http, "servo_viewers").await >= Some(1.0)
            {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        false
    };
    assert!(watched.await, "the recorder is watching");
    let mut twists = Vec::new();
    for seq in 0..40u64 {
        let m = proto::Measurement {
            seq,
            points: box_points(0.02 * (1.0 - seq as f64 / 40.0)),
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        twists.push(
            client
                .step("rec", &m, Duration::from_secs(5))
                .await
                .unwrap()
                .twist,
        );
    }
    let out = tokio::time::timeout(Duration::from_secs(20), recorder)
        .await
        .expect("the recorder stops after its steps")
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    assert!(
        text(&out).starts_with("recorded 40 steps of rec"),
        "{}",
        text(&out)
    );

    let replay = |extra: &[&str]| {
        let mut args = vec!["replay".to_string(), file.display().to_string()];
        args.extend(extra.iter().map(|s| s.to_string()));
        servo(args)
    };
    let out = replay(&["--plot", dir.join("replay.png").to_str().unwrap()]).await;
    assert!(out.status.success(), "{out:?}");
    assert!(
        text(&out).contains("40 of 40 recorded twists reproduced bit for bit"),
        "{}",
        text(&out)
    );
    assert!(std::fs::metadata(dir.join("replay.png")).unwrap().len() > 10_000);
    let out = replay(&["--json"]).await;
    let lines: Vec<serde_json::Value> = text(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let replayed: Vec<proto::Twist> = lines
        .iter()
        .map(|l| serde_json::from_value(l["replayed"]["twist"].clone()).unwrap())
        .collect();
    assert_eq!(replayed, twists, "the twists the robot got");

    // Another law gives other twists; a bad override is refused as bad usage.
    let out = replay(&["--law", "observer", "--set", "sigma=0.3"]).await;
    assert!(out.status.success(), "{out:?}");
    assert!(
        text(&out).contains("with law observer; 0 of 40"),
        "{}",
        text(&out)
    );
    let out = replay(&["--set", "sigma=9"]).await;
    assert_eq!(out.status.code(), Some(2), "{out:?}");

    // Cut in the middle: refused, naming where; with --partial, what came before.
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let cut_args = |partial: bool| {
        let mut a = vec!["replay".to_string(), cut.display().to_string()];
        if partial {
            a.push("--partial".into());
        }
        a
    };
    let out = servo(cut_args(false)).await;
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        err.contains("is damaged at byte") && err.contains("--partial"),
        "{err}"
    );
    let out = servo(cut_args(true)).await;
    assert!(out.status.success(), "{out:?}");
    let summary = text(&out);
    let n: usize = summary
        .split(" of ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .expect("a count");
    assert!((10..40).contains(&n), "part of the steps: {summary}");
    assert!(summary.contains(&format!(
        "{n} of {n} recorded twists reproduced bit for bit"
    )));
    service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// `servo replay --redetect` finds the points again in a recording's frames: with the
/// recorded detector the twists come back to the bit; with another (`--set
/// features.fit_pattern=false`) they are that detector's.
#[tokio::test(flavor = "multi_thread")]
async fn servo_replay_redetect_finds_the_points_again_in_the_recorded_frames() {
    let dir = std::env::temp_dir().join(format!("servo-cli-redetect-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (hp, zp) = (free_port(), free_port());
    let mut settings = Settings::loopback(hp, zp);
    settings.store.recordings = Some(dir.join("rec"));
    let service = Service::start(&settings).await.unwrap();
    let http = format!("http://127.0.0.1:{hp}");
    let client = servo_client::Client::http(&http, None).unwrap();
    let (_, goal) = goal_png(7, 0.45);
    let config: proto::SessionConfig = serde_json::from_value(serde_json::json!({
        "id": "tags",
        "record": true,
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5},
        "features": {"kind": "apriltag", "tags": [{"id": 7, "size": 0.1}]},
        "setpoint": goal,
    }))
    .unwrap();
    client.create(&config).await.unwrap();
    for seq in 1..=5u64 {
        let (png, _) = goal_png(7, 0.5 - 0.01 * seq as f64);
        let header = proto::frame::FrameHeader::file(seq, proto::frame::ImageEncoding::Png);
        client
            .step_frame("tags", &header, &png, Duration::from_secs(5))
            .await
            .unwrap();
    }
    let written = servo_testkit::eventually(Duration::from_secs(5), async || {
        let r = client.state("tags").await.unwrap().recording.unwrap();
        r.messages == 1 + 5 * 5
    })
    .await;
    assert!(written);
    client.delete("tags").await.unwrap();
    let file = std::fs::read_dir(dir.join("rec"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let finished = servo_testkit::eventually(Duration::from_secs(5), async || {
        servo_record::read(&std::fs::read(&file).unwrap()).is_ok()
    })
    .await;
    assert!(finished);
    let replay = |extra: &[&str]| {
        let mut args = vec![
            "--json".to_string(),
            "replay".into(),
            file.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        servo(args)
    };
    let same = |out: &Output| -> Vec<bool> {
        assert!(out.status.success(), "{out:?}");
        text(out)
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["same_twist"] == true)
            .collect()
    };
    assert_eq!(same(&replay(&["--redetect"]).await), vec![true; 5]);
    let other = same(&replay(&["--redetect", "--set", "features.fit_pattern=false"]).await);
    assert_eq!(other.len(), 5);
    assert!(
        other.iter().any(|s| !s),
        "another detector, other twists: {other:?}"
    );
    service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The service's log into a pipe (as into a file or a journal) has no terminal colour codes.
#[test]
fn the_service_log_has_no_colour_off_a_terminal() {
    let (hp, zp) = (free_port(), free_port());
    let log = std::sync::Arc::default();
    let mut server = Command::new(servo_e2e::binary("servo-server"));
    server
        .args(["--http-listen", &format!("127.0.0.1:{hp}")])
        .args(["--zenoh-listen", &format!("tcp/127.0.0.1:{zp}")])
        .args(["--multicast-scouting", "false", "--no-store"])
        .env("RUST_LOG", "info");
    let (child, _) = servo_testkit::spawn_until_ready_keeping(
        &mut server,
        "servo-server ready",
        Duration::from_secs(30),
        std::sync::Arc::clone(&log),
    );
    let _running = servo_e2e::Process { child };
    let lines = log.lock().unwrap().clone();
    assert!(lines.iter().any(|l| l.contains("INFO")), "{lines:?}");
    assert!(!lines.iter().any(|l| l.contains('\u{1b}')), "{lines:?}");
}
