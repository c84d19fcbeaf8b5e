//! Ownership on a real three-member etcd cluster (Debian's `etcd-server`, on loopback):
//! three `servo-server` processes and six robots, through one fault after another. A plain
//! zenoh observer records every twist, who sent it and at which epoch; after each fault the
//! test counts the sequence numbers two services answered (as the observer saw them, and as
//! a client that obeys the highest epoch would have taken them), the longest time a session
//! went unanswered, and the sessions never answered again.
//!
//! Faults, in order: SIGKILL of the owner of every session, a second and a third kill (the
//! killed services restarted in between), SIGSTOP of an owner past its lease and SIGCONT,
//! an etcd member killed, the whole store down and back.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::placement::place;
use servo_client::{Client, ZenohOptions};
use servo_e2e::*;

/// One twist the observer saw.
#[derive(Debug, Clone)]
struct Seen {
    at: Instant,
    session: String,
    seq: u64,
    sender: String,
    epoch: u64,
    rejected: bool,
}

type Log = Arc<Mutex<Vec<Seen>>>;

/// A blocking `GET` of `url` on loopback: the status line and the body.
fn get(url: &str) -> Option<(u16, String)> {
    let rest = url.strip_prefix("http://")?;
    let (host, path) = rest.split_once('/').map_or((rest, "/"), |(h, p)| (h, p));
    let mut stream = std::net::TcpStream::connect(host).ok()?;
    stream.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    write!(
        stream,
        "GET /{} HTTP/1.0\r\nHost: {host}\r\n\r\n",
        path.trim_start_matches('/')
    )
    .ok()?;
    let mut text = String::new();
    stream.read_to_string(&mut text).ok()?;
    let status = text.split(' ').nth(1)?.parse().ok()?;
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string())?;
    Some((status, body))
}

/// A member of the test's etcd cluster.
struct Member {
    name: String,
    client: u16,
    peer: u16,
    dir: PathBuf,
    process: Option<Process>,
}

/// Three etcd members on loopback (election timeout 500 ms, `servo_testkit::etcd_member`).
struct Etcd {
    members: Vec<Member>,
    /// An address besides loopback the members' clients also listen on.
    also: Option<&'static str>,
}

impl Etcd {
    fn start(dir: &Path) -> Etcd {
        Etcd::start_on(dir, None)
    }

    fn start_on(dir: &Path, also: Option<&'static str>) -> Etcd {
        let members: Vec<Member> = (0..3)
            .map(|i| Member {
                name: format!("m{i}"),
                client: free_port(),
                peer: free_port(),
                dir: dir.join(format!("etcd-{i}")),
                process: None,
            })
            .collect();
        let mut etcd = Etcd { members, also };
        for i in 0..3 {
            etcd.start_member(i);
        }
        assert!(
            wait_until(Duration::from_secs(30), || etcd.healthy() == 3),
            "etcd did not come up: is Debian's etcd-server installed (.ci/run installs it)?"
        );
        etcd
    }

    fn cluster(&self) -> String {
        self.members
            .iter()
            .map(|m| format!("{}=http://127.0.0.1:{}", m.name, m.peer))
            .collect::<Vec<_>>()
            .join(",")
    }

    fn endpoints(&self) -> String {
        self.endpoints_on("127.0.0.1")
    }

    fn endpoints_on(&self, host: &str) -> String {
        self.members
            .iter()
            .map(|m| format!("http://{host}:{}", m.client))
            .collect::<Vec<_>>()
            .join(",")
    }

    fn start_member(&mut self, i: usize) {
        let cluster = self.cluster();
        let also = self.also;
        let m = &mut self.members[i];
        let mut clients = format!("http://127.0.0.1:{}", m.client);
        if let Some(host) = also {
            clients.push_str(&format!(",http://{host}:{}", m.client));
        }
        let log = std::fs::File::create(m.dir.with_extension("log")).expect("etcd log");
        let peer = format!("http://127.0.0.1:{}", m.peer);
        let child = servo_testkit::etcd_member(&m.name, &m.dir, &clients, &peer, &cluster)
            .stderr(log)
            .spawn()
            .expect("etcd starts (Debian's etcd-server)");
        m.process = Some(Process { child });
    }

    fn kill_member(&mut self, i: usize) {
        if let Some(p) = self.members[i].process.take() {
            p.signal("-KILL");
            let _ = p.wait(Duration::from_secs(5));
        }
    }

    fn healthy(&self) -> usize {
        self.members
            .iter()
            .filter(|m| {
                get(&format!("http://127.0.0.1:{}/health", m.client))
                    .is_some_and(|(s, body)| s == 200 && body.contains("\"true\""))
            })
            .count()
    }
}

fn wait_until(limit: Duration, mut ok: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

const SERVICES: [&str; 3] = ["a", "b", "c"];
const PERIOD: Duration = Duration::from_millis(40);

/// The longest a session may go without a stepped twist after a crash, a pause or a
/// partition: the lease (1 s) and the 0.5 s etcd may take to act on its expiry, which is
/// the goal, and one robot period, since a gap is measured between twists.
const OWNERLESS: Duration = Duration::from_millis(1540);

struct Node {
    http: u16,
    zenoh: u16,
}

/// What the twists since `from` came to.
#[derive(Debug, Default)]
struct Tally {
    /// Sequence numbers answered by two services, as the observer saw them.
    doubled: usize,
    /// ... and as a client that drops a twist below the highest epoch it has seen.
    doubled_obeyed: usize,
    /// The longest time a session went without a stepped twist, around the fault.
    longest_gap: Duration,
    /// Sessions not stepped again by the end.
    orphaned: usize,
    /// Sequence numbers sent and never stepped.
    lost: usize,
    owners: BTreeMap<String, String>,
}

/// What the twists from `from` on came to; `sent[seq]` is when measurement `seq` of every
/// session went out.
fn tally(log: &[Seen], ids: &[String], from: Instant, sent: &[Instant]) -> Tally {
    let mut t = Tally::default();
    let mut highest: HashMap<&str, u64> = HashMap::new();
    let mut by_seq: HashMap<(&str, u64), BTreeSet<&str>> = HashMap::new();
    let mut obeyed: HashMap<(&str, u64), BTreeSet<&str>> = HashMap::new();
    for s in log {
        let top = highest.entry(&s.session).or_insert(0);
        let accepted = s.epoch >= *top;
        *top = (*top).max(s.epoch);
        if s.at < from {
            continue;
        }
        by_seq
            .entry((&s.session, s.seq))
            .or_default()
            .insert(&s.sender);
        if accepted {
            obeyed
                .entry((&s.session, s.seq))
                .or_default()
                .insert(&s.sender);
        }
    }
    t.doubled = by_seq.values().filter(|s| s.len() > 1).count();
    for (k, v) in by_seq.iter().filter(|(_, s)| s.len() > 1).take(5) {
        eprintln!("answered by two: {k:?} by {v:?}");
    }
    t.doubled_obeyed = obeyed.values().filter(|s| s.len() > 1).count();
    for id in ids {
        let stepped: Vec<&Seen> = log
            .iter()
            .filter(|s| &s.session == id && !s.rejected)
            .collect();
        let mut last = from;
        for s in stepped.iter().filter(|s| s.at >= from) {
            t.longest_gap = t.longest_gap.max(s.at - last);
            last = s.at;
        }
        // Stepped in the last half second: it has an owner.
        match stepped.last() {
            Some(s) if s.at.elapsed() < Duration::from_millis(500) => {
                t.owners.insert(id.clone(), s.sender.clone());
            }
            _ => t.orphaned += 1,
        }
        // Sent after `from`, and long enough ago to have been answered.
        let answered: BTreeSet<u64> = stepped.iter().map(|s| s.seq).collect();
        t.lost += sent
            .iter()
            .enumerate()
            .filter(|(seq, at)| {
                **at >= from
                    && at.elapsed() > Duration::from_millis(300)
                    && !answered.contains(&(*seq as u64))
            })
            .count();
    }
    t
}

/// Records every twist on `z` into `log`, with its sender and epoch.
async fn observe(z: &zenoh::Session, log: Log) -> zenoh::pubsub::Subscriber<()> {
    z.declare_subscriber("servo/sessions/*/twist")
        .callback(move |sample| {
            let session = proto::keys::session_of("servo", sample.key_expr().as_str())
                .unwrap_or_default()
                .to_string();
            let (epoch, sender) = sample
                .attachment()
                .and_then(|a| {
                    let bytes = a.to_bytes();
                    proto::twist_attachment::decode(&bytes).map(|(e, id)| (e, id.to_string()))
                })
                .unwrap_or_default();
            let result: serde_json::Value =
                serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
            log.lock().unwrap().push(Seen {
                at: Instant::now(),
                session,
                seq: result["seq"].as_u64().unwrap_or(u64::MAX),
                sender,
                epoch,
                rejected: result["status"] == "rejected",
            });
        })
        .await
        .unwrap()
}

fn session_config(id: &str) -> proto::SessionConfig {
    let mut config = proto::SessionConfig::new(camera(), 4);
    config.id = Some(id.to_string());
    config.setpoint = Some(vec![[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]);
    config
}

fn measurement(seq: u64) -> proto::Measurement {
    proto::Measurement {
        seq,
        points: vec![
            Some([-0.12, -0.1]),
            Some([0.09, -0.11]),
            Some([0.1, 0.12]),
            Some([-0.1, 0.1]),
        ],
        depths: Some(vec![Some(0.5); 4]),
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

/// The robots: a measurement of every session every 40 ms, numbered, until `stop` (at most
/// five minutes); `sent[seq]` is when measurement `seq` went out.
async fn drive(
    z: zenoh::Session,
    ids: Vec<String>,
    sent: Arc<Mutex<Vec<Instant>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) {
    let mut tick = tokio::time::interval(PERIOD);
    for seq in 0..7500u64 {
        tick.tick().await;
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        sent.lock().unwrap().push(Instant::now());
        let bytes = serde_json::to_vec(&measurement(seq)).unwrap();
        for id in &ids {
            let _ = z
                .put(proto::keys::features("servo", id), bytes.clone())
                .await;
        }
    }
}

/// Sessions made on one service, the robots that drive them and the observer of their
/// twists.
struct Fleet {
    ids: Vec<String>,
    log: Log,
    sent: Arc<Mutex<Vec<Instant>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    robots: tokio::task::JoinHandle<()>,
    _twists: zenoh::pubsub::Subscriber<()>,
}

impl Fleet {
    /// `n` sessions `<stem>-<i>` made over HTTP on `maker`, driven and watched over `z`,
    /// once every one has stepped.
    async fn start(z: &zenoh::Session, maker: &Client, stem: &str, n: usize) -> Fleet {
        let log: Log = Arc::default();
        let _twists = observe(z, log.clone()).await;
        let ids: Vec<String> = (0..n).map(|i| format!("{stem}-{i}")).collect();
        for id in &ids {
            maker.create(&session_config(id)).await.unwrap();
        }
        let sent: Arc<Mutex<Vec<Instant>>> = Arc::default();
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let robots = tokio::spawn(drive(z.clone(), ids.clone(), sent.clone(), stop.clone()));
        let fleet = Fleet {
            ids,
            log,
            sent,
            stop,
            robots,
            _twists,
        };
        let t0 = Instant::now() + Duration::from_millis(500);
        assert!(
            wait_until(Duration::from_secs(10), || fleet.everyone_stepped(t0)),
            "every session stepped"
        );
        fleet
    }

    fn seen(&self) -> Vec<Seen> {
        self.log.lock().unwrap().clone()
    }

    fn sent(&self) -> Vec<Instant> {
        self.sent.lock().unwrap().clone()
    }

    /// Whether every session has had a stepped twist since `since`.
    fn everyone_stepped(&self, since: Instant) -> bool {
        let log = self.seen();
        self.ids.iter().all(|id| {
            log.iter()
                .any(|s| &s.session == id && s.at > since && !s.rejected)
        })
    }

    /// What the twists from `from` on came to.
    fn tally(&self, from: Instant) -> Tally {
        tally(&self.seen(), &self.ids, from, &self.sent())
    }

    async fn stop(self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let _ = self.robots.await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn no_session_ever_has_two_controllers_through_crashes_pauses_and_store_faults() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = temp_dir("ownership");
    let mut etcd = Etcd::start(&dir);
    let nodes: Vec<Node> = (0..3)
        .map(|_| Node {
            http: free_port(),
            zenoh: free_port(),
        })
        .collect();
    let zenoh: Vec<String> = nodes
        .iter()
        .map(|n| format!("tcp/127.0.0.1:{}", n.zenoh))
        .collect();
    let endpoints = etcd.endpoints();
    let start = |i: usize| {
        let others: Vec<String> = (0..3)
            .filter(|j| *j != i)
            .map(|j| zenoh[j].clone())
            .collect();
        server_with(
            nodes[i].http,
            nodes[i].zenoh,
            None,
            &[
                "--service-id",
                SERVICES[i],
                "--zenoh-connect",
                &others.join(","),
                "--replicate-interval",
                "0.1",
                "--etcd",
                &endpoints,
                "--lease",
                "1",
            ],
        )
    };
    let http = |i: usize| format!("http://127.0.0.1:{}", nodes[i].http);
    let health = |i: usize| -> serde_json::Value {
        get(&format!("{}/healthz", http(i)))
            .and_then(|(_, b)| serde_json::from_str(&b).ok())
            .unwrap_or_default()
    };
    let mut servers: Vec<Option<Server>> = (0..3).map(|i| Some(start(i))).collect();
    assert!(
        wait_until(Duration::from_secs(20), || (0..3).all(|i| {
            let h = health(i);
            h["ownership"]["commanding"] == true && h["ownership"]["services_live"] == 3
        })),
        "the three services leased on etcd: {:?}",
        (0..3).map(health).collect::<Vec<_>>()
    );

    // The observer and the robots' side: one zenoh session connected to every service.
    let robot = Client::zenoh(&ZenohOptions {
        connect: zenoh.clone(),
        ..ZenohOptions::connect(zenoh[0].clone())
    })
    .await
    .unwrap();
    let z = robot.zenoh_transport().unwrap().session().clone();
    // Six sessions, all made on `a`: it owns them all.
    let a = Client::http(&http(0), None).unwrap();
    let fleet = Fleet::start(&z, &a, "arm", 6).await;
    let ids = fleet.ids.clone();
    let seen = || fleet.seen();
    let everyone_stepped = |since: Instant| fleet.everyone_stepped(since);
    let mut report = Vec::new();
    let mut check = |name: &str, from: Instant, bound: Duration| {
        let t = fleet.tally(from);
        eprintln!(
            "{name}: doubled {} (obeyed {}), longest without an owner {:?}, orphaned {}, steps lost {}, owners {:?}",
            t.doubled, t.doubled_obeyed, t.longest_gap, t.orphaned, t.lost, t.owners
        );
        assert_eq!(t.doubled, 0, "{name}: sequence numbers answered twice");
        assert_eq!(t.doubled_obeyed, 0, "{name}");
        assert_eq!(t.orphaned, 0, "{name}: sessions without an owner");
        assert!(
            t.longest_gap <= bound,
            "{name}: {:?} without an owner",
            t.longest_gap
        );
        report.push((name.to_string(), t.longest_gap));
        t.owners
    };
    // Counted from when every session has stepped: before, a service that has not yet
    // heard of a session made on another may answer its first measurement with a refusal
    // (`unknown_session`, a zero twist at epoch 0), as without a store.
    let established = Instant::now();
    std::thread::sleep(Duration::from_secs(1));
    let owners = check("steady", established, Duration::from_millis(500));
    assert!(owners.values().all(|o| o == "a"), "{owners:?}");
    // The epoch every twist carries is the revision of the write on etcd: the same for one
    // owner's twists, never 0.
    assert!(seen().iter().filter(|s| !s.rejected).all(|s| s.epoch > 0));

    // 1. SIGKILL of the owner of every session. Lease 1 s; etcd revokes expired leases
    //    every 500 ms; a survivor looks every 50 ms.
    let kill = |servers: &mut Vec<Option<Server>>, i: usize| {
        let s = servers[i].take().unwrap();
        s.process.signal("-KILL");
        let _ = s.process.wait(Duration::from_secs(5));
        Instant::now()
    };
    let settle = |since: Instant| {
        assert!(
            wait_until(Duration::from_secs(5), || everyone_stepped(since)),
            "every session stepped again"
        );
        std::thread::sleep(Duration::from_millis(600));
    };
    let at = kill(&mut servers, 0);
    settle(at);
    let owners = check("kill a", at, OWNERLESS);
    assert!(owners.values().all(|o| o == "b" || o == "c"), "{owners:?}");
    assert!(
        owners.values().collect::<BTreeSet<_>>().len() == 2,
        "spread over both survivors by placement: {owners:?}"
    );
    for id in &ids {
        assert_eq!(owners[id], place(id, ["b", "c"]).unwrap(), "{id}");
    }
    // The state came along: the heir went on from the step count `a` had replicated, at
    // most a replication interval (0.1 s, 2.5 measurements) and a twist in flight short of
    // what `a` stepped.
    for id in &ids {
        let heir = &owners[id];
        let heir_http = http(SERVICES.iter().position(|s| s == heir).unwrap());
        let state = Client::http(&heir_http, None)
            .unwrap()
            .state(id)
            .await
            .unwrap();
        // Read after the state: every twist of the steps it counts is in.
        let log = seen();
        let stepped_by = |id: &str, sender: &str| {
            log.iter()
                .filter(|s| s.session == id && s.sender == sender && !s.rejected)
                .count() as u64
        };
        let by_a = stepped_by(id, "a");
        let adopted = state.steps.saturating_sub(stepped_by(id, heir));
        assert!(
            adopted + 4 >= by_a && adopted <= by_a + 2,
            "{id}: a stepped {by_a}, {heir} went on from about {adopted}"
        );
        assert!(state.epoch > 0);
    }

    // 2. `a` back (it takes nothing), then the second kill: `b`.
    servers[0] = Some(start(0));
    assert!(wait_until(
        Duration::from_secs(10),
        || health(0)["ownership"]["services_live"] == 3
    ));
    std::thread::sleep(Duration::from_millis(500));
    let back = tally(
        &seen(),
        &ids,
        Instant::now() - Duration::from_millis(400),
        &[],
    );
    assert!(
        back.owners.values().all(|o| o != "a"),
        "a took a session back: {:?}",
        back.owners
    );
    let at = kill(&mut servers, 1);
    settle(at);
    let owners = check("kill b (second)", at, OWNERLESS);
    assert!(owners.values().all(|o| o == "a" || o == "c"), "{owners:?}");

    // 3. `b` back, then the third kill: `c`.
    servers[1] = Some(start(1));
    assert!(wait_until(
        Duration::from_secs(10),
        || health(1)["ownership"]["services_live"] == 3
    ));
    std::thread::sleep(Duration::from_millis(500));
    let at = kill(&mut servers, 2);
    settle(at);
    let owners = check("kill c (third)", at, OWNERLESS);
    assert!(owners.values().all(|o| o == "a" || o == "b"), "{owners:?}");
    servers[2] = Some(start(2));
    assert!(wait_until(
        Duration::from_secs(10),
        || health(2)["ownership"]["services_live"] == 3
    ));

    // 4. SIGSTOP of the owner of most sessions for three leases, then SIGCONT: the others
    //    take its sessions; back, it commands none of them, and gives them up.
    let owners = tally(&seen(), &ids, Instant::now(), &[]).owners;
    let paused = if owners.values().filter(|o| *o == "a").count() >= 3 {
        0
    } else {
        1
    };
    let paused_id = SERVICES[paused];
    let had: Vec<String> = owners
        .iter()
        .filter(|(_, o)| *o == paused_id)
        .map(|(id, _)| id.clone())
        .collect();
    let at = Instant::now();
    let last_before_pause = fleet.sent().len() as u64;
    servers[paused].as_ref().unwrap().process.signal("-STOP");
    std::thread::sleep(Duration::from_secs(3));
    servers[paused].as_ref().unwrap().process.signal("-CONT");
    settle(at);
    std::thread::sleep(Duration::from_secs(1));
    let owners = check("SIGSTOP 3 s", at, OWNERLESS);
    for id in &had {
        assert_ne!(
            owners[id], paused_id,
            "{id}: the paused service took it back"
        );
    }
    let after: Vec<Seen> = seen()
        .into_iter()
        .filter(|s| s.sender == paused_id && s.seq >= last_before_pause && had.contains(&s.session))
        .collect();
    assert!(
        after.is_empty(),
        "the paused service answered a session it lost: {after:?}"
    );
    assert!(
        wait_until(
            Duration::from_secs(5),
            || health(paused)["ownership"]["commanding"] == true
        ),
        "the paused service leased again"
    );
    assert_eq!(health(paused)["sessions"], 0, "it gave up what it lost");

    // 5. An etcd member killed (whichever): sessions keep their owners.
    let at = Instant::now();
    etcd.kill_member(0);
    std::thread::sleep(Duration::from_secs(3));
    let before = tally(&seen(), &ids, at, &[]).owners;
    let owners = check("an etcd member killed", at, OWNERLESS);
    assert_eq!(owners, before);
    etcd.start_member(0);
    assert!(wait_until(Duration::from_secs(20), || etcd.healthy() == 3));

    // 6. The whole store down: every service stops commanding within its lease and says so;
    //    back, they command again by themselves, the same sessions.
    let owners_before = tally(&seen(), &ids, Instant::now(), &[]).owners;
    for i in 0..3 {
        etcd.kill_member(i);
    }
    let down = Instant::now();
    assert!(
        wait_until(Duration::from_secs(3), || (0..3).all(|i| {
            let h = health(i);
            h["status"] == "fenced" && h["ownership"]["store"] == "unreachable"
        })),
        "fenced: {:?}",
        (0..3).map(health).collect::<Vec<_>>()
    );
    let fenced_after = down.elapsed();
    std::thread::sleep(Duration::from_millis(300));
    let quiet = Instant::now();
    std::thread::sleep(Duration::from_millis(700));
    assert!(
        !seen().iter().any(|s| s.at > quiet),
        "a twist while the store was down"
    );
    assert_eq!(metric(&http(0), "servo_commanding").await, Some(0.0));
    // Over HTTP the step of a fenced service is refused, and says why.
    let owner_of_0 = &owners_before["arm-0"];
    let owner = SERVICES.iter().position(|s| s == owner_of_0).unwrap();
    let m = measurement(1_000_000);
    match Client::http(&http(owner), None)
        .unwrap()
        .step("arm-0", &m, Duration::from_secs(2))
        .await
    {
        Err(servo_client::ClientError::Rejected { code, message }) => {
            assert_eq!(code, proto::ErrorCode::NotOwner, "{message}");
        }
        other => panic!("a fenced service stepped over HTTP: {other:?}"),
    }
    assert!(
        metric(&http(owner), "servo_fenced_steps_total")
            .await
            .unwrap_or(0.0)
            > 0.0
    );
    for i in 0..3 {
        etcd.start_member(i);
    }
    let up = Instant::now();
    assert!(
        wait_until(Duration::from_secs(20), || everyone_stepped(up)),
        "commanding again"
    );
    let back_after = up.elapsed();
    std::thread::sleep(Duration::from_millis(600));
    let t = tally(&seen(), &ids, up, &[]);
    eprintln!(
        "store down: fenced {fenced_after:?} after, commanding again {back_after:?} after it was back, owners {:?}",
        t.owners
    );
    assert_eq!(t.doubled, 0);
    assert_eq!(t.orphaned, 0);
    assert_eq!(
        t.owners, owners_before,
        "the same owners after the store came back"
    );

    fleet.stop().await;
    eprintln!("{report:?}");
    robot.close().await;
    drop(servers);
    drop(etcd);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The two tests here each start an etcd cluster, three services and a robot side: one at a
/// time, so that neither measures the other's load.
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// `ip` with `args`, which must succeed.
fn ip(args: &[&str]) {
    let status = Command::new("ip").args(args).status().expect("ip runs");
    assert!(
        status.success(),
        "ip {args:?}: the test runs as root (CI does)"
    );
}

/// A network namespace for one service, joined to the host's by two veth pairs: the
/// services' network (`10.231.0.1` on the host, `10.231.0.2` inside), over which it reaches
/// etcd and the other services, and the robots' network (`10.232.0.1`, `10.232.0.2`),
/// over which the robots and the observer reach it. Cutting the first leaves the second.
struct Namespace {
    name: String,
    services_link: String,
    robots_link: String,
}

impl Namespace {
    const HOST: &str = "10.231.0.1";
    const ROBOTS: &str = "10.232.0.2";

    fn new() -> Namespace {
        let tag = std::process::id() % 100_000;
        let ns = Namespace {
            name: format!("servo-own-{tag}"),
            services_link: format!("vs{tag}"),
            robots_link: format!("vr{tag}"),
        };
        ip(&["netns", "add", &ns.name]);
        for (link, net) in [
            (&ns.services_link, "10.231.0"),
            (&ns.robots_link, "10.232.0"),
        ] {
            let inside = format!("{link}i");
            ip(&["link", "add", link, "type", "veth", "peer", "name", &inside]);
            ip(&["link", "set", &inside, "netns", &ns.name]);
            ip(&["addr", "add", &format!("{net}.1/30"), "dev", link]);
            ip(&["link", "set", link, "up"]);
            ns.exec_ip(&["addr", "add", &format!("{net}.2/30"), "dev", &inside]);
            ns.exec_ip(&["link", "set", &inside, "up"]);
        }
        ns.exec_ip(&["link", "set", "lo", "up"]);
        ns
    }

    fn exec_ip(&self, args: &[&str]) {
        let mut all = vec!["netns", "exec", &self.name, "ip"];
        all.extend_from_slice(args);
        ip(&all);
    }

    /// The services' network, cut (`false`) or back (`true`), inside the namespace.
    fn services_link(&self, up: bool) {
        let inside = format!("{}i", self.services_link);
        self.exec_ip(&["link", "set", &inside, if up { "up" } else { "down" }]);
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        for link in [&self.services_link, &self.robots_link] {
            let _ = Command::new("ip").args(["link", "del", link]).status();
        }
        let _ = Command::new("ip")
            .args(["netns", "del", &self.name])
            .status();
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_service_cut_off_from_the_store_and_the_others_stops_and_gives_up_what_it_lost() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = temp_dir("partition");
    let ns = Namespace::new();
    // etcd on loopback, and on the host's end of the services' network for the one inside.
    let etcd = Etcd::start_on(&dir, Some(Namespace::HOST));
    // No gossip: a service learns no other path to another than the one it is given, so
    // that a cut link is a cut.
    let zenoh_config = dir.join("zenoh.json5");
    std::fs::write(
        &zenoh_config,
        "{ scouting: { gossip: { enabled: false } } }",
    )
    .unwrap();
    let zenoh_config = zenoh_config.to_string_lossy().to_string();
    let (zb, zc) = (free_port(), free_port());
    let (hb, hc) = (free_port(), free_port());
    let (za, ha) = (free_port(), free_port());
    let outside = |id: &str, http: u16, zenoh: u16, other: u16| {
        server_with(
            http,
            zenoh,
            None,
            &[
                "--service-id",
                id,
                "--zenoh-config",
                &zenoh_config,
                "--zenoh-listen",
                &format!("tcp/{}:{zenoh}", Namespace::HOST),
                "--zenoh-connect",
                &format!("tcp/127.0.0.1:{other}"),
                "--replicate-interval",
                "0.1",
                "--etcd",
                &etcd.endpoints(),
                "--lease",
                "1",
                "--allow-unauthenticated",
            ],
        )
    };
    let b = outside("b", hb, zb, zc);
    let c = outside("c", hc, zc, zb);
    // `a`, inside: its robots reach it on the robots' network, it reaches etcd and the others
    // on the services' network.
    let inside_etcd = etcd.endpoints_on(Namespace::HOST);
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &ns.name])
        .arg(binary("servo-server"))
        .args(["--service-id", "a", "--zenoh-config", &zenoh_config])
        .args(["--http-listen", &format!("{}:{ha}", Namespace::ROBOTS)])
        .args(["--zenoh-listen", &format!("tcp/{}:{za}", Namespace::ROBOTS)])
        .args([
            "--zenoh-connect",
            &format!("tcp/{h}:{zb},tcp/{h}:{zc}", h = Namespace::HOST),
        ])
        .args([
            "--etcd",
            &inside_etcd,
            "--lease",
            "1",
            "--replicate-interval",
            "0.1",
        ])
        .args([
            "--multicast-scouting",
            "false",
            "--no-store",
            "--allow-unauthenticated",
        ])
        .env("RUST_LOG", "warn");
    let (child, _) = servo_testkit::spawn_until_ready_keeping(
        &mut cmd,
        "servo-server ready",
        Duration::from_secs(30),
        Arc::default(),
    );
    let a = Process { child };
    let a_http = format!("http://{}:{ha}", Namespace::ROBOTS);
    let health = |url: &str| -> serde_json::Value {
        get(&format!("{url}/healthz"))
            .and_then(|(_, body)| serde_json::from_str(&body).ok())
            .unwrap_or_default()
    };
    assert!(
        wait_until(Duration::from_secs(20), || [&a_http, &b.http, &c.http]
            .iter()
            .all(|u| health(u)["ownership"]["services_live"] == 3)),
        "the three services leased: {} {} {}",
        health(&a_http),
        health(&b.http),
        health(&c.http)
    );

    let robot = Client::zenoh(&ZenohOptions {
        connect: vec![
            format!("tcp/{}:{za}", Namespace::ROBOTS),
            b.zenoh.clone(),
            c.zenoh.clone(),
        ],
        ..ZenohOptions::connect(b.zenoh.clone())
    })
    .await
    .unwrap();
    let z = robot.zenoh_transport().unwrap().session().clone();
    let on_a = Client::http(&a_http, None).unwrap();
    let fleet = Fleet::start(&z, &on_a, "cut", 4).await;
    let ids = fleet.ids.clone();
    let seen = || fleet.seen();
    let everyone_stepped = |since: Instant| fleet.everyone_stepped(since);
    let t = tally(
        &seen(),
        &ids,
        Instant::now() - Duration::from_millis(400),
        &[],
    );
    assert!(t.owners.values().all(|o| o == "a"), "{:?}", t.owners);

    // The cut: `a` keeps its robots, loses etcd and the others.
    let cut = Instant::now();
    let first_after_cut = fleet.sent().len() as u64;
    ns.services_link(false);
    assert!(
        wait_until(Duration::from_secs(3), || health(&a_http)["status"]
            == "fenced"),
        "a fenced itself: {}",
        health(&a_http)
    );
    let fenced_after = cut.elapsed();
    assert!(
        wait_until(Duration::from_secs(5), || everyone_stepped(cut)),
        "b and c took the sessions over"
    );
    std::thread::sleep(Duration::from_secs(2));
    let during = fleet.tally(cut);
    eprintln!(
        "cut: a fenced {fenced_after:?} after; doubled {} (obeyed {}), longest without an owner {:?}, orphaned {}, owners {:?}",
        during.doubled, during.doubled_obeyed, during.longest_gap, during.orphaned, during.owners
    );
    assert_eq!(during.doubled, 0);
    assert_eq!(during.doubled_obeyed, 0);
    assert_eq!(during.orphaned, 0);
    assert!(
        during.owners.values().all(|o| o == "b" || o == "c"),
        "{:?}",
        during.owners
    );
    // Lease + 0.5 s (etcd looks for expired leases every 500 ms), and a robot period.
    assert!(
        during.longest_gap <= Duration::from_millis(1600),
        "{:?}",
        during.longest_gap
    );
    assert!(fenced_after <= Duration::from_secs(1), "{fenced_after:?}");

    // Healed: `a` learns that its lease is gone, gives every session up, and commands none.
    let healed = Instant::now();
    ns.services_link(true);
    assert!(
        wait_until(Duration::from_secs(15), || {
            let h = health(&a_http);
            h["ownership"]["commanding"] == true && h["sessions"] == 0
        }),
        "a leased again, with nothing: {}",
        health(&a_http)
    );
    std::thread::sleep(Duration::from_secs(1));
    let after = tally(&seen(), &ids, healed, &[]);
    assert_eq!(after.doubled, 0);
    assert_eq!(after.owners, during.owners, "owners unchanged by the heal");
    // `a` commanded until its fence closed, before the lease it held could expire, and
    // never after an heir had spoken.
    let log = seen();
    for id in &ids {
        let heir_first = log
            .iter()
            .filter(|s| &s.session == id && s.sender != "a" && s.seq >= first_after_cut)
            .map(|s| s.seq)
            .min()
            .unwrap();
        let a_last = log
            .iter()
            .filter(|s| &s.session == id && s.sender == "a")
            .max_by_key(|s| s.at)
            .unwrap();
        assert!(
            a_last.seq < heir_first,
            "{id}: a answered {} after its heir's {heir_first}",
            a_last.seq
        );
        assert!(
            a_last.at < cut + Duration::from_secs(1),
            "{id}: a answered {:?} after the cut",
            a_last.at - cut
        );
    }
    eprintln!(
        "healed: a leased again with no session {:?} after",
        healed.elapsed()
    );

    fleet.stop().await;
    robot.close().await;
    drop((a, b, c));
    drop(etcd);
    drop(ns);
    let _ = std::fs::remove_dir_all(&dir);
}
