//! What this service knows of the other services on its zenoh network, and the decisions
//! that follow from it: who serves a session, who answers for a session nobody serves, who
//! takes over the sessions of a service that went, and who yields when two serve one.
//!
//! The zenoh door keeps it up to date from liveliness tokens (`<prefix>/services/*`,
//! `<prefix>/owners/*/*/*`) and replicas (`<prefix>/replication/*`); every decision is
//! [`proto::placement`] over the live services, so that all services reach the same one
//! without talking to each other. Nothing here does I/O. The per-measurement path of a
//! session this service serves never comes here; only sessions it does not have do.

use std::collections::{BTreeSet, HashMap};
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::Duration;

use futures_util::future::BoxFuture;

use proto::placement::{place, score};
use proto::{Replica, SessionSummary};

/// The other services as a door asks them, over whatever reaches them (the zenoh door's
/// queries): for the HTTP door's list of every service's sessions.
pub trait OtherServices: Send + Sync {
    /// The sessions the other live services serve, each at most `timeout` away.
    fn sessions(&self, timeout: Duration) -> BoxFuture<'_, anyhow::Result<Vec<SessionSummary>>>;
}

/// Another live service that serves a session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Owner {
    pub service: String,
    /// Its HTTP door, as its replicas tell it.
    pub http: Option<String>,
}

/// This service's view of the others.
#[derive(Debug)]
pub struct Cluster {
    me: String,
    http: Option<String>,
    view: RwLock<View>,
}

#[derive(Debug, Default)]
struct View {
    /// Live services other than this one.
    services: BTreeSet<String>,
    /// For each session, the other services whose owner tokens for it are live, with the
    /// epoch each token carries.
    owners: HashMap<String, Vec<(String, u64)>>,
    /// The last replica of each session served elsewhere.
    replicas: HashMap<String, Replica>,
    /// Sessions this service gave up because the consensus store says another service
    /// owns them, and that one, until its owner token is heard: meanwhile this service is
    /// not the one to refuse their measurements.
    yielded: HashMap<String, String>,
}

impl Cluster {
    /// The view of service `me`, whose HTTP door (if any) is `http`.
    pub fn new(me: impl Into<String>, http: Option<String>) -> Self {
        Self {
            me: me.into(),
            http,
            view: RwLock::default(),
        }
    }

    pub fn me(&self) -> &str {
        &self.me
    }

    pub fn http(&self) -> Option<&str> {
        self.http.as_deref()
    }

    fn read(&self) -> RwLockReadGuard<'_, View> {
        self.view.read().unwrap_or_else(|p| p.into_inner())
    }

    fn write(&self) -> RwLockWriteGuard<'_, View> {
        self.view.write().unwrap_or_else(|p| p.into_inner())
    }

    pub fn service_up(&self, service: &str) {
        if service != self.me {
            self.write().services.insert(service.to_string());
        }
    }

    /// A service went: its owner tokens go with it, whatever order zenoh tells them in.
    pub fn service_down(&self, service: &str) {
        let mut view = self.write();
        view.services.remove(service);
        for owners in view.owners.values_mut() {
            owners.retain(|(s, _)| s != service);
        }
        view.owners.retain(|_, o| !o.is_empty());
    }

    pub fn owner_up(&self, session: &str, service: &str, epoch: u64) {
        if service == self.me {
            return;
        }
        let mut view = self.write();
        view.yielded.remove(session);
        let owners = view.owners.entry(session.to_string()).or_default();
        if !owners.iter().any(|(s, e)| s == service && *e == epoch) {
            owners.push((service.to_string(), epoch));
        }
    }

    pub fn owner_down(&self, session: &str, service: &str, epoch: u64) {
        let mut view = self.write();
        if let Some(owners) = view.owners.get_mut(session) {
            owners.retain(|(s, e)| !(s == service && *e == epoch));
            if owners.is_empty() {
                view.owners.remove(session);
            }
        }
    }

    /// Keeps a replica of a session served elsewhere. One without a configuration keeps the
    /// configuration of the one before, and is ignored if there was none (it could not be
    /// taken over); one of an older epoch than the one kept is ignored (a service that
    /// lost a conflict may still send one).
    pub fn replica_put(&self, mut replica: Replica) {
        if replica.service == self.me {
            return;
        }
        let mut view = self.write();
        match view.replicas.get_mut(&replica.id) {
            Some(kept) if kept.epoch > replica.epoch => {}
            Some(kept) => {
                if replica.config.is_none() {
                    replica.config = kept.config.take();
                }
                *kept = replica;
            }
            None if replica.config.is_some() => {
                view.replicas.insert(replica.id.clone(), replica);
            }
            None => {}
        }
    }

    /// The session was deleted by the service that served it.
    pub fn replica_delete(&self, session: &str) {
        let mut view = self.write();
        view.replicas.remove(session);
        view.yielded.remove(session);
    }

    /// This service gave `session` up to `service`, its owner on the consensus store.
    pub fn yielded_to(&self, session: &str, service: &str) {
        let mut view = self.write();
        if !view.owners.contains_key(session) {
            view.yielded
                .insert(session.to_string(), service.to_string());
        }
    }

    /// This service serves `session` now: nobody else's replica of it is kept.
    pub fn forget(&self, session: &str) {
        let mut view = self.write();
        view.replicas.remove(session);
        view.yielded.remove(session);
    }

    /// No other service is live: nobody to replicate to (a service that joins asks for
    /// every replica when it starts).
    pub fn alone(&self) -> bool {
        self.read().services.is_empty()
    }

    pub fn replicas_held(&self) -> usize {
        self.read().replicas.len()
    }

    /// Every live service, this one among them, sorted.
    pub fn live(&self) -> Vec<String> {
        let view = self.read();
        let mut live: Vec<String> = view.services.iter().cloned().collect();
        live.push(self.me.clone());
        live.sort();
        live
    }

    /// The live service other than this one that serves `session`, if any. When two do (a
    /// conflict not yet settled) it is the one that will keep it.
    pub fn owner(&self, session: &str) -> Option<Owner> {
        let view = self.read();
        let Some(owners) = view.owners.get(session) else {
            return view.yielded.get(session).map(|service| Owner {
                service: service.clone(),
                http: None,
            });
        };
        let (service, _) = owners.iter().max_by_key(|(s, e)| (*e, score(s, session)))?;
        let http = view
            .replicas
            .get(session)
            .filter(|r| &r.service == service)
            .and_then(|r| r.http.clone());
        Some(Owner {
            service: service.clone(),
            http,
        })
    }

    /// Whether another live service serves `session` ([`Cluster::owner`] without building
    /// the answer).
    pub fn served_elsewhere(&self, session: &str) -> bool {
        let view = self.read();
        view.owners.contains_key(session) || view.yielded.contains_key(session)
    }

    /// Whether a replica of `session` is held here: it is another service's session, maybe
    /// between two owners.
    pub fn holds_replica(&self, session: &str) -> bool {
        self.read().replicas.contains_key(session)
    }

    /// Whether `session` goes to this service among the live ones.
    pub fn places_here(&self, session: &str) -> bool {
        self.places_here_in(&self.read(), session)
    }

    fn places_here_in(&self, view: &View, session: &str) -> bool {
        let candidates = view
            .services
            .iter()
            .map(String::as_str)
            .chain([self.me.as_str()]);
        place(session, candidates) == Some(self.me.as_str())
    }

    /// Whether this service answers for a session it does not have: only when no live
    /// service serves it and it would go here, so that a refusal (or a creation) comes from
    /// one service, not from each.
    pub fn answers_for_absent(&self, session: &str) -> bool {
        let view = self.read();
        !view.owners.contains_key(session)
            && !view.yielded.contains_key(session)
            && self.places_here_in(&view, session)
    }

    /// Whether this service, serving `session` at `epoch`, must give it up to another live
    /// owner: the higher epoch keeps it (a service back from the dead has the older one),
    /// and between equal epochs the higher [`score`].
    pub fn yields(&self, session: &str, epoch: u64) -> bool {
        let mine = (epoch, score(&self.me, session));
        self.read()
            .owners
            .get(session)
            .is_some_and(|owners| owners.iter().any(|(s, e)| (*e, score(s, session)) > mine))
    }

    /// The sessions whose replicas name a service that is not among `live` (the services
    /// whose lease the consensus store holds): the ones to claim.
    pub fn replicas_not_of(&self, live: &BTreeSet<String>) -> BTreeSet<String> {
        self.read()
            .replicas
            .values()
            .filter(|r| r.service != self.me && !live.contains(&r.service))
            .map(|r| r.id.clone())
            .collect()
    }

    /// The replica of `session`, taken out of the view: this service owns it now.
    pub fn take_replica(&self, session: &str) -> Option<Replica> {
        self.write().replicas.remove(session)
    }

    /// Another service owns `session` now (the store says so before its first replica
    /// does): the replica held names it, so that it is taken over from here if that one
    /// goes too.
    pub fn reassign(&self, session: &str, service: &str) {
        if let Some(r) = self.write().replicas.get_mut(session) {
            r.service = service.to_string();
        }
    }

    /// The replicas of sessions that no live service serves any more, whose service has
    /// gone, and that go to this service: the ones to take over. Taken out of the view.
    pub fn orphans(&self) -> Vec<Replica> {
        let mut view = self.write();
        let live: Vec<&str> = view
            .services
            .iter()
            .map(String::as_str)
            .chain([self.me.as_str()])
            .collect();
        let mine: Vec<String> = view
            .replicas
            .iter()
            .filter(|(id, r)| {
                !view.owners.contains_key(*id)
                    && !view.services.contains(&r.service)
                    && r.service != self.me
                    && place(id, live.iter().copied()) == Some(self.me.as_str())
            })
            .map(|(id, _)| id.clone())
            .collect();
        mine.iter()
            .filter_map(|id| view.replicas.remove(id))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn replica(id: &str, service: &str, epoch: u64) -> Replica {
        let camera = servo_testkit::camera();
        let mut config = proto::SessionConfig::new(camera, 4);
        config.id = Some(id.into());
        Replica {
            id: id.into(),
            config: Some(config),
            inverse_depths: None,
            steps: 10,
            epoch,
            service: service.into(),
            http: Some(format!("http://{service}")),
        }
    }

    /// Three views of one cluster of `a`, `b` and `c`.
    fn cluster() -> [Cluster; 3] {
        let views = ["a", "b", "c"].map(|me| Cluster::new(me, None));
        for v in &views {
            for s in ["a", "b", "c"] {
                v.service_up(s);
            }
        }
        views
    }

    #[test]
    fn exactly_one_service_answers_for_a_session_nobody_serves() {
        let views = cluster();
        for i in 0..200 {
            let id = format!("s{i}");
            let answering = views.iter().filter(|v| v.answers_for_absent(&id)).count();
            assert_eq!(answering, 1, "{id}");
        }
    }

    #[test]
    fn nobody_answers_for_a_session_another_serves_but_its_owner() {
        let views = cluster();
        // Whichever service it would go to, `c` serves it.
        for v in &views {
            v.owner_up("arm", "c", 0);
            v.replica_put(replica("arm", "c", 0));
        }
        assert!(!views[0].answers_for_absent("arm"));
        assert!(!views[1].answers_for_absent("arm"));
        let owner = views[0].owner("arm").unwrap();
        assert_eq!(owner.service, "c");
        assert_eq!(owner.http.as_deref(), Some("http://c"));
        // `c` does not see its own token, so the engine's own map answers for it.
        assert_eq!(views[2].owner("arm"), None);
    }

    #[test]
    fn the_sessions_of_a_service_that_went_are_taken_over_once_each() {
        let views = cluster();
        let ids: Vec<String> = (0..60).map(|i| format!("s{i}")).collect();
        for v in &views {
            for id in &ids {
                v.owner_up(id, "a", 2);
                v.replica_put(replica(id, "a", 2));
            }
        }
        // `a` is still there: nothing is an orphan.
        assert!(views[1].orphans().is_empty());
        for v in &views[1..] {
            v.service_down("a");
        }
        let b = views[1].orphans();
        let c = views[2].orphans();
        assert_eq!(b.len() + c.len(), ids.len());
        assert!(!b.is_empty() && !c.is_empty(), "{} {}", b.len(), c.len());
        for r in &b {
            assert!(!c.iter().any(|o| o.id == r.id));
            assert_eq!(r.epoch, 2);
        }
        // Taken out: a second look finds none.
        assert!(views[1].orphans().is_empty());
    }

    #[test]
    fn a_deleted_session_is_not_taken_over() {
        let views = cluster();
        views[1].owner_up("arm", "a", 0);
        views[1].replica_put(replica("arm", "a", 0));
        views[1].replica_delete("arm");
        views[1].owner_down("arm", "a", 0);
        views[1].service_down("a");
        assert!(views[1].orphans().is_empty());
    }

    #[test]
    fn the_higher_epoch_keeps_a_session_two_serve() {
        let [a, b, _] = cluster();
        // `a` came back with the session at epoch 0; `b` took it over at epoch 1.
        a.owner_up("arm", "b", 1);
        b.owner_up("arm", "a", 0);
        assert!(a.yields("arm", 0));
        assert!(!b.yields("arm", 1));
        // Equal epochs: exactly one of the two yields.
        let (x, y) = (Cluster::new("a", None), Cluster::new("b", None));
        x.owner_up("s1", "b", 0);
        y.owner_up("s1", "a", 0);
        assert_ne!(x.yields("s1", 0), y.yields("s1", 0));
    }

    #[test]
    fn a_replica_without_its_configuration_keeps_the_one_before() {
        let v = Cluster::new("a", None);
        let mut light = replica("arm", "b", 0);
        light.config = None;
        // Nothing to take over from without a configuration.
        v.replica_put(light.clone());
        assert_eq!(v.replicas_held(), 0);
        v.replica_put(replica("arm", "b", 0));
        light.steps = 11;
        v.replica_put(light);
        v.service_up("b");
        v.service_down("b");
        let orphans = v.orphans();
        assert_eq!(orphans.len(), 1);
        assert_eq!(orphans[0].steps, 11);
        assert!(orphans[0].config.is_some());
    }

    #[test]
    fn the_replicas_of_services_the_store_does_not_hold_are_orphans_until_reassigned() {
        let v = Cluster::new("a", None);
        v.replica_put(replica("s1", "b", 5));
        v.replica_put(replica("s2", "c", 6));
        let live: BTreeSet<String> = ["a", "c"].map(String::from).into();
        assert_eq!(v.replicas_not_of(&live), ["s1".to_string()].into());
        // `c` claimed it before its replica came: it is `c`'s orphan if `c` goes.
        v.reassign("s1", "c");
        assert!(v.replicas_not_of(&live).is_empty());
        let only_a: BTreeSet<String> = ["a".to_string()].into();
        assert_eq!(v.replicas_not_of(&only_a).len(), 2);
        assert_eq!(v.take_replica("s1").map(|r| r.steps), Some(10));
        assert_eq!(v.replicas_not_of(&only_a), ["s2".to_string()].into());
    }

    #[test]
    fn a_session_given_up_to_the_stores_owner_is_not_refused_here_until_its_token_comes() {
        let [a, ..] = cluster();
        let id = (0..)
            .map(|i| format!("s{i}"))
            .find(|id| a.answers_for_absent(id))
            .unwrap();
        a.yielded_to(&id, "b");
        assert!(!a.answers_for_absent(&id));
        assert!(a.served_elsewhere(&id));
        assert_eq!(a.owner(&id).unwrap().service, "b");
        // Its token came, then went with its service: the usual rules again.
        a.owner_up(&id, "b", 9);
        a.owner_down(&id, "b", 9);
        assert!(a.answers_for_absent(&id));
    }

    #[test]
    fn an_older_replica_does_not_replace_a_newer_one() {
        let v = Cluster::new("a", None);
        v.replica_put(replica("arm", "b", 3));
        v.replica_put(replica("arm", "c", 2));
        v.owner_up("arm", "b", 3);
        assert_eq!(v.owner("arm").unwrap().http.as_deref(), Some("http://b"));
        // Its own replicas are never kept.
        v.replica_put(replica("own", "a", 0));
        assert_eq!(v.replicas_held(), 1);
    }
}
