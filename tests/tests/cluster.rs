//! Three real `servo-server` processes on one zenoh network, and simulated robots: every
//! session is served by exactly one service at a time, any service lists them all, and when
//! the owner of some is killed in the middle of servoing, one survivor takes each over with
//! its replicated state; the killed service, restarted, takes none back.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::ErrorCode;
use proto::placement::place;
use servo_client::{Client, ClientError, ZenohOptions};
use servo_e2e::*;

const SERVICES: [&str; 3] = ["pc-1", "pc-2", "pc-3"];

/// One twist seen on a session's twist key.
#[derive(Debug, Clone)]
struct Seen {
    at: Instant,
    session: String,
    /// The service that sent it (the sample's attachment).
    sender: String,
    rejected: bool,
}

type Log = Arc<Mutex<Vec<Seen>>>;

fn seen(log: &Log) -> Vec<Seen> {
    log.lock().unwrap().clone()
}

/// Who sent twists for `session` in `[from, to)`.
fn senders(log: &[Seen], session: &str, from: Instant, to: Instant) -> BTreeSet<String> {
    log.iter()
        .filter(|s| s.session == session && s.at >= from && s.at < to)
        .map(|s| s.sender.clone())
        .collect()
}

fn stepped_by(log: &[Seen], session: &str, sender: &str) -> u64 {
    log.iter()
        .filter(|s| s.session == session && s.sender == sender && !s.rejected)
        .count() as u64
}

/// Session ids two of which go to each service.
fn ids() -> Vec<String> {
    let mut per: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    for i in 0..1000 {
        let id = format!("arm-{i}");
        let to = place(&id, SERVICES).unwrap();
        let chosen = per.entry(to).or_default();
        if chosen.len() < 2 {
            chosen.push(id);
        }
        if per.values().map(Vec::len).sum::<usize>() == 6 {
            break;
        }
    }
    per.into_values().flatten().collect()
}

struct Node {
    http_port: u16,
    zenoh_port: u16,
    store: std::path::PathBuf,
}

impl Node {
    fn start(&self, id: &str, others: &[String]) -> Server {
        server_with(
            self.http_port,
            self.zenoh_port,
            Some(&self.store),
            &[
                "--service-id",
                id,
                "--zenoh-connect",
                &others.join(","),
                "--replicate-interval",
                "0.2",
            ],
        )
    }
}

async fn live_services(z: &zenoh::Session) -> usize {
    let Ok(replies) = z.liveliness().get("servo/services/*").await else {
        return 0;
    };
    let mut n = 0;
    while let Ok(r) = replies.recv_async().await {
        n += usize::from(r.result().is_ok());
    }
    n
}

/// The owner tokens: session -> the services whose tokens say they serve it.
async fn owner_tokens(z: &zenoh::Session) -> BTreeMap<String, Vec<String>> {
    let mut owners: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let replies = z.liveliness().get("servo/owners/*/*/*").await.unwrap();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result()
            && let Some(o) = proto::keys::owner_of("servo", s.key_expr().as_str())
        {
            owners
                .entry(o.session.to_string())
                .or_default()
                .push(o.service.to_string());
        }
    }
    owners
}

#[tokio::test(flavor = "multi_thread")]
async fn sessions_have_one_owner_and_are_taken_over_when_it_is_killed() {
    let dir = temp_dir("cluster");
    let nodes: Vec<Node> = (0..3)
        .map(|i| Node {
            http_port: free_port(),
            zenoh_port: free_port(),
            store: dir.join(format!("pc-{}.redb", i + 1)),
        })
        .collect();
    let endpoints: Vec<String> = nodes
        .iter()
        .map(|n| format!("tcp/127.0.0.1:{}", n.zenoh_port))
        .collect();
    let others = |i: usize| -> Vec<String> {
        (0..3)
            .filter(|j| *j != i)
            .map(|j| endpoints[j].clone())
            .collect()
    };
    let mut servers: Vec<Option<Server>> = (0..3)
        .map(|i| Some(nodes[i].start(SERVICES[i], &others(i))))
        .collect();

    // A watcher connected to every service, counting who sends each twist.
    let watcher = Client::zenoh(&ZenohOptions {
        connect: endpoints.clone(),
        ..ZenohOptions::connect(endpoints[0].clone())
    })
    .await
    .unwrap();
    let z = watcher.zenoh_transport().unwrap().session().clone();
    // Each service sees the other two before any session is placed, or two could both
    // take a new session for theirs.
    assert!(
        eventually(Duration::from_secs(20), async || {
            let mut all = live_services(&z).await == 3;
            for s in servers.iter().flatten() {
                all &= metric(&s.http, "servo_services_live").await == Some(3.0);
            }
            all
        })
        .await,
        "the three services see each other"
    );
    let log: Log = Arc::default();
    let sink = log.clone();
    let _twists = z
        .declare_subscriber("servo/sessions/*/twist")
        .callback(move |sample| {
            let session = proto::keys::session_of("servo", sample.key_expr().as_str())
                .unwrap_or_default()
                .to_string();
            let sender = sample
                .attachment()
                .and_then(|a| {
                    let bytes = a.to_bytes();
                    proto::twist_attachment::decode(&bytes).map(|(_, id)| id.to_string())
                })
                .unwrap_or_default();
            let result: serde_json::Value =
                serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
            sink.lock().unwrap().push(Seen {
                at: Instant::now(),
                session,
                sender,
                rejected: result["status"] == "rejected",
            });
        })
        .await
        .unwrap();

    // Six robots, two of whose sessions go to each service, each connected to all three.
    let ids = ids();
    let connect = endpoints.join(",");
    let robots: Vec<Process> = ids
        .iter()
        .map(|id| {
            robot(
                &[
                    "--scenario",
                    "paper-fig2",
                    "--zenoh-connect",
                    &connect,
                    "--session",
                    id,
                    "--duration",
                    "25",
                ],
                &dir.join(id),
            )
        })
        .collect();
    let pc2 = Client::http(&servers[1].as_ref().unwrap().http, None).unwrap();
    assert!(
        eventually(Duration::from_secs(30), async || {
            pc2.list()
                .await
                .is_ok_and(|l| l.sessions.len() == 6 && l.sessions.iter().all(|s| s.steps >= 25))
        })
        .await,
        "every robot servoing: {:?}",
        pc2.list().await
    );

    // Placement put each session where the rule says; every list, from any service over
    // HTTP or from zenoh, is the union and says where each lives.
    let expected: BTreeMap<String, String> = ids
        .iter()
        .map(|id| (id.clone(), place(id, SERVICES).unwrap().to_string()))
        .collect();
    for s in servers.iter().flatten() {
        let list = Client::http(&s.http, None).unwrap().list().await.unwrap();
        let listed: BTreeMap<String, String> = list
            .sessions
            .into_iter()
            .map(|s| (s.id, s.service.unwrap_or_default()))
            .collect();
        assert_eq!(listed, expected, "the list from {}", s.http);
    }
    let over_zenoh: BTreeMap<String, String> = watcher
        .list()
        .await
        .unwrap()
        .sessions
        .into_iter()
        .map(|s| (s.id, s.service.unwrap_or_default()))
        .collect();
    assert_eq!(over_zenoh, expected);
    // A service says where a session it does not serve lives.
    let elsewhere = ids.iter().find(|id| expected[*id] != "pc-2").unwrap();
    match pc2.state(elsewhere).await {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, ErrorCode::ServedElsewhere);
            assert!(message.contains(&expected[elsewhere]), "{message}");
            assert!(message.contains("http://127.0.0.1:"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    // One sender per session, the owner, and nothing refused.
    let start = Instant::now() - Duration::from_secs(3600);
    let now = Instant::now();
    let log_now = seen(&log);
    for id in &ids {
        assert_eq!(
            senders(&log_now, id, start, now),
            BTreeSet::from([expected[id].clone()]),
            "{id}"
        );
    }
    assert!(!log_now.iter().any(|s| s.rejected), "something was refused");

    // Kill -9 pc-1 in the middle of servoing.
    let moved: Vec<String> = ids
        .iter()
        .filter(|id| expected[*id] == "pc-1")
        .cloned()
        .collect();
    let before: BTreeMap<String, Vec<Option<f64>>> = {
        let pc1 = Client::http(&servers[0].as_ref().unwrap().http, None).unwrap();
        let mut b = BTreeMap::new();
        for id in &moved {
            b.insert(id.clone(), pc1.state(id).await.unwrap().depths);
        }
        b
    };
    let killed = servers[0].take().unwrap();
    killed.process.signal("-KILL");
    let killed_at = Instant::now();
    drop(killed);
    let survivors = ["pc-2", "pc-3"];
    let heir = |id: &str| place(id, survivors).unwrap().to_string();
    assert!(
        eventually(Duration::from_secs(3), async || {
            let log = seen(&log);
            moved.iter().all(|id| {
                log.iter().any(|s| {
                    &s.session == id && s.at > killed_at && s.sender == heir(id) && !s.rejected
                })
            })
        })
        .await,
        "the sessions were taken over"
    );
    // Half a second more of twists (six steps of each robot) for the checks below, which
    // are of what was sent in that window: a fixed one is the claim.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let log_now = seen(&log);
    let survivor_http: BTreeMap<&str, String> = [
        ("pc-2", servers[1].as_ref().unwrap().http.clone()),
        ("pc-3", servers[2].as_ref().unwrap().http.clone()),
    ]
    .into();
    for id in &moved {
        let heir = heir(id);
        let first = log_now
            .iter()
            .find(|s| &s.session == id && s.at > killed_at && s.sender == heir && !s.rejected)
            .unwrap();
        let gap = first.at - killed_at;
        assert!(
            gap < Duration::from_secs(1),
            "{id}: twists again after {gap:?}"
        );
        // From one survivor only, refusals included.
        assert_eq!(
            senders(
                &log_now,
                id,
                killed_at + Duration::from_millis(100),
                Instant::now()
            ),
            BTreeSet::from([heir.clone()]),
            "{id}"
        );
        // The state the survivor took over is at most one replication interval (2.5 steps
        // at 12.5 Hz) behind the last step pc-1 made, give or take a twist in flight.
        let by_owner = stepped_by(&log_now, id, "pc-1");
        let client = Client::http(&survivor_http[heir.as_str()], None).unwrap();
        let state = client.state(id).await.unwrap();
        let since = stepped_by(&seen(&log), id, &heir);
        let adopted = state.steps.saturating_sub(since);
        eprintln!(
            "{id}: taken over by {heir}, twists again {gap:?} after the kill; pc-1 stepped {by_owner}, {heir} went on from about {adopted}"
        );
        assert!(
            adopted + 5 >= by_owner && adopted <= by_owner + 2,
            "{id}: pc-1 stepped {by_owner}, the survivor went on from about {adopted}"
        );
        assert_eq!(state.epoch, 1);
        assert_eq!(state.service.as_deref(), Some(heir.as_str()));
        // The depth estimates came along: not back at the initial 0.2 m, and near where
        // pc-1 had them shortly before it died.
        for (now, then) in state.depths.iter().zip(&before[id]) {
            let (now, then) = (now.unwrap(), then.unwrap());
            assert!((now - 0.2).abs() > 1e-6, "{id}: estimates lost");
            assert!((now - then).abs() < 0.05, "{id}: {now} vs {then}");
        }
    }

    // pc-1 comes back on its ports with its store: it takes nothing back.
    let back_at = Instant::now();
    let back = nodes[0].start("pc-1", &others(0));
    servers[0] = Some(back);
    // Two seconds with it back (its start, its store read, a replication round, 25 steps of
    // each robot): what it would take back, it would have by then. The window is the claim.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let log_now = seen(&log);
    for id in &ids {
        let owner = if moved.contains(id) {
            heir(id)
        } else {
            expected[id].clone()
        };
        assert_eq!(
            senders(&log_now, id, back_at, Instant::now()),
            BTreeSet::from([owner.clone()]),
            "{id} after pc-1 came back"
        );
    }
    assert!(
        !log_now.iter().any(|s| s.at >= back_at && s.rejected),
        "a refusal after pc-1 came back"
    );
    let owners = owner_tokens(&z).await;
    assert_eq!(owners.len(), 6, "{owners:?}");
    assert!(owners.values().all(|o| o.len() == 1), "{owners:?}");
    let pc1 = Client::http(&servers[0].as_ref().unwrap().http, None).unwrap();
    assert_eq!(pc1.list().await.unwrap().sessions.len(), 6, "none lost");

    // Every loop converges.
    for (id, robot) in ids.iter().zip(robots) {
        let status = robot
            .wait(Duration::from_secs(120))
            .expect("sim-robot finished");
        assert!(status.success(), "{id}: {status}");
        let s = summary(&dir.join(id), "paper-fig2");
        assert_eq!(s["converged"], true, "{id}: {s}");
    }
    watcher.close().await;
    drop(servers);
    let _ = std::fs::remove_dir_all(&dir);
}
