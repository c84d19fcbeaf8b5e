//! What the store and the other services hold of a session, and what they have not seen of
//! it yet: the flags the engine's flush and the cluster's replication take, and the
//! ownership epoch.

#[derive(Debug)]
pub(super) struct Copies {
    /// Its ownership epoch ([`proto::Replica::epoch`]): how many times the session changed
    /// service, or with ownership on etcd the revision of the write that gave it here (0:
    /// not claimed yet).
    pub(super) epoch: u64,
    /// Its estimates came from a copy (the store, a replica), not the law's initial values.
    pub(super) restored: bool,
    /// Its estimates changed since they were last written to the store.
    unsaved: bool,
    /// Anything a replica carries changed since the last replica was taken.
    unreplicated: bool,
    /// The configuration (or set-point) changed since the last replica was taken.
    config_unreplicated: bool,
}

impl Default for Copies {
    /// A new session: nobody has a replica of it yet.
    fn default() -> Self {
        Self {
            epoch: 0,
            restored: false,
            unsaved: false,
            unreplicated: true,
            config_unreplicated: true,
        }
    }
}

impl Copies {
    /// A step; `estimates` if it changed the estimates.
    pub(super) fn stepped(&mut self, estimates: bool) {
        self.unreplicated = true;
        self.unsaved |= estimates;
    }

    /// The estimates went back to their initial values.
    pub(super) fn reset(&mut self) {
        self.unsaved = true;
        self.unreplicated = true;
    }

    /// The set-point (part of the configuration) changed.
    pub(super) fn configured(&mut self) {
        self.unreplicated = true;
        self.config_unreplicated = true;
    }

    /// Whether the estimates changed since the last call.
    pub(super) fn take_unsaved(&mut self) -> bool {
        std::mem::take(&mut self.unsaved)
    }

    /// `None` if nothing changed since the last replica; else whether the configuration
    /// must go with it.
    pub(super) fn take_unreplicated(&mut self) -> Option<bool> {
        std::mem::take(&mut self.unreplicated)
            .then(|| std::mem::take(&mut self.config_unreplicated))
    }
}
