//! The `servo` command as a user runs it: a spawned process against a real service on
//! loopback; its output and its exit codes.

use std::process::{Command, Output};
use std::time::Duration;

use servo_server::service::Service;
use servo_testkit::{free_port, loopback_settings};

async fn servo(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_servo"))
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
    let s = loopback_settings(hp, zp);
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
    let z = ["--zenoh", zenoh.as_str()];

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

    let out = servo(with(&z, &["--json", "show", "cam1"])).await;
    let info: proto::SessionInfo =
        serde_json::from_slice(&out.stdout).expect("show --json is a SessionInfo");
    assert_eq!(info.setpoint.unwrap()[1], [360.0, 205.0]);
    assert_eq!(info.config.sigma, 0.2);

    // watch (over zenoh): two steps made by a robot over HTTP while it runs. The process is
    // killed if it has not ended by the end of the loop, so nothing here can hang.
    let mut watch = Command::new(env!("CARGO_BIN_EXE_servo"))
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
