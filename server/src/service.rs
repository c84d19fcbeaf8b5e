//! The whole service in one value: engine, store, HTTP and zenoh doors, and the background
//! work (watchdog sweep, periodic flush of depth estimates). `servo-server` runs one; the
//! simulated robot embeds one; tests start and stop them.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use tokio::sync::watch;

use crate::cluster::OtherServices;
use crate::consensus::Consensus;
use crate::engine::{Engine, EngineLimits};
use crate::frames::Frames;
use crate::http::{HttpState, router};
use crate::settings::Settings;
use crate::store::{Change, RedbDisk, StoreWriter};
use crate::zenoh_transport::{self, ZenohDoor};

/// A running service.
pub struct Service {
    pub engine: Arc<Engine>,
    /// Where HTTP listens (the real port when 0 was asked for).
    pub http_addr: Option<SocketAddr>,
    stop: watch::Sender<bool>,
    frames: Arc<Frames>,
    http: Option<tokio::task::JoinHandle<()>>,
    background: Vec<tokio::task::JoinHandle<()>>,
    zenoh: Option<ZenohDoor>,
    /// Ownership on the consensus store, and the task that keeps it.
    consensus: Option<(Arc<Consensus>, tokio::task::JoinHandle<()>)>,
}

impl Service {
    /// Opens the store, the doors the settings ask for, and the background work.
    pub async fn start(settings: &Settings) -> anyhow::Result<Self> {
        let zenoh_config = match settings.zenoh.enabled {
            true => Some(zenoh_transport::config::config(&settings.zenoh)?),
            false => None,
        };
        crate::security::exposure::check(settings, zenoh_config.as_ref())?;
        let limits = EngineLimits::from(&settings.limits);
        let (mut saved, store) = match settings.store.path.clone() {
            Some(path) => open_store(path).await?,
            None => (Vec::new(), None),
        };
        // Bound first, so that the other services can be told where it is.
        let listener = if settings.http.enabled {
            let listener = tokio::net::TcpListener::bind(settings.http.listen)
                .await
                .with_context(|| format!("binding HTTP to {}", settings.http.listen))?;
            Some(listener)
        } else {
            None
        };
        let http_addr = listener.as_ref().map(|l| l.local_addr()).transpose()?;
        // Before any stored session is restored: one that another service took over while
        // this one was away stays with it.
        let joined = if let Some(config) = zenoh_config {
            let advertised = settings.cluster.advertise_http.clone().or_else(|| {
                http_addr
                    .filter(|a| !a.ip().is_unspecified())
                    .map(|a| format!("http://{a}"))
            });
            let joined =
                zenoh_transport::join(config, &settings.zenoh, &settings.cluster, advertised)
                    .await
                    .context("joining zenoh")?;
            saved.retain(|s| {
                let id = s.config.id.as_deref().unwrap_or_default();
                let Some(owner) = joined.cluster.owner(id) else {
                    return true;
                };
                tracing::warn!(session = %id, service = %owner.service, "stored session served by another service now: not restored");
                if let Some(store) = &store {
                    store.send(Change::Remove(id.to_string()));
                }
                false
            });
            Some(joined)
        } else {
            None
        };
        let consensus = match &joined {
            Some(joined) if !settings.cluster.etcd.is_empty() => {
                let consensus = Consensus::new(
                    &settings.cluster.etcd,
                    joined.cluster.me(),
                    &settings.zenoh.prefix,
                    Duration::from_secs(settings.cluster.lease.max(1)),
                    Default::default(),
                )
                .context("[cluster] etcd")?;
                // Whatever epoch a stored session had, it is claimed anew on the store.
                saved.iter_mut().for_each(|s| s.epoch = 0);
                Some(Arc::new(consensus))
            }
            None if !settings.cluster.etcd.is_empty() => {
                anyhow::bail!(
                    "[cluster] etcd needs the zenoh door: replicas of sessions travel on it"
                )
            }
            _ => None,
        };
        let engine = Engine::new(limits, saved, store, settings.store.recordings.clone())?;
        let engine = match &joined {
            Some(joined) => engine.in_cluster(joined.cluster.clone()),
            None => engine,
        };
        let engine = Arc::new(match &consensus {
            Some(c) => engine.fenced_by(c.fence().clone()),
            None => engine,
        });
        let (stop, stopped) = watch::channel(false);
        let frames = Frames::start(engine.clone(), settings.vision.threads())
            .context("starting the threads that read camera frames")?;
        let zenoh = match joined {
            Some(joined) => Some(
                ZenohDoor::start(
                    engine.clone(),
                    frames.clone(),
                    &settings.zenoh,
                    joined,
                    consensus.clone(),
                )
                .await?,
            ),
            None => None,
        };
        let consensus = consensus.map(|c| {
            let task = tokio::spawn(c.clone().run(engine.clone()));
            (c, task)
        });
        let others = zenoh.as_ref().map(ZenohDoor::others);
        let http = match listener {
            Some(listener) => Some(
                serve_http(
                    &engine,
                    &frames,
                    settings,
                    listener,
                    others,
                    consensus.as_ref().map(|(c, _)| c.clone()),
                    stopped.clone(),
                )
                .await?,
            ),
            None => None,
        };
        let watchdog = every(Duration::from_millis(100), stopped.clone(), {
            let engine = engine.clone();
            move || {
                let stale = engine.sweep_watchdogs(Instant::now());
                if stale > 0 {
                    tracing::info!(sessions = stale, "sessions went stale");
                }
            }
        });
        let interval = Duration::from_secs_f64(settings.store.flush_interval.clamp(0.01, 3600.0));
        let flush = every(interval, stopped.clone(), {
            let engine = engine.clone();
            move || {
                engine.flush(false);
            }
        });
        let audit = every(
            Duration::from_secs(1),
            stopped,
            crate::security::audit::report,
        );
        Ok(Self {
            engine,
            http_addr,
            stop,
            frames,
            http,
            background: vec![watchdog, flush, audit],
            zenoh,
            consensus,
        })
    }

    /// Stops taking requests, closes zenoh, writes every session to the store and finishes
    /// every recording.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        if let Some(http) = self.http.take() {
            let _ = tokio::time::timeout(Duration::from_secs(5), http).await;
        }
        for task in self.background.drain(..) {
            let _ = task.await;
        }
        // Commanding stops first (and no renewal opens the fence again); the replicas go
        // out; then the lease, so that the others take the sessions over at once rather
        // than when it would have expired.
        let consensus = self.consensus.take().map(|(consensus, task)| {
            task.abort();
            consensus.fence().close(crate::fence::StoreState::Starting);
            consensus
        });
        if let Some(zenoh) = self.zenoh.take() {
            zenoh.close().await;
        }
        if let Some(consensus) = consensus {
            consensus.resign().await;
        }
        let frames = self.frames.clone();
        tokio::task::spawn_blocking(move || frames.stop()).await?;
        let engine = self.engine.clone();
        let written = tokio::task::spawn_blocking(move || {
            let written = engine.flush(true);
            engine.sync_store();
            engine.finish_recordings();
            written
        })
        .await?;
        tracing::info!(sessions = written, "sessions saved; stopped");
        Ok(())
    }
}

/// Opens the store and reads its sessions, off the async workers.
async fn open_store(
    path: std::path::PathBuf,
) -> anyhow::Result<(Vec<crate::store::PersistedSession>, Option<StoreWriter>)> {
    tokio::task::spawn_blocking(move || {
        let disk = RedbDisk::open(&path)
            .with_context(|| format!("opening the store {}", path.display()))?;
        let saved = disk
            .load_all()
            .with_context(|| format!("reading the store {}", path.display()))?;
        Ok((saved, Some(StoreWriter::start(disk)?)))
    })
    .await?
}

/// Serves the HTTP door on `listener` until `stopped`.
async fn serve_http(
    engine: &Arc<Engine>,
    frames: &Arc<Frames>,
    settings: &Settings,
    listener: tokio::net::TcpListener,
    others: Option<Arc<dyn OtherServices>>,
    consensus: Option<Arc<Consensus>>,
    mut stopped: watch::Receiver<bool>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let addr = listener.local_addr()?;
    let state = HttpState {
        consensus,
        engine: engine.clone(),
        tokens: Arc::new(crate::http::Tokens {
            operator: settings.http.token.clone(),
            viewer: settings.http.viewer_token.clone(),
        }),
        others,
        frames: frames.clone(),
    };
    let app = router(state, settings.http.body_limit);
    if let Some(files) = &settings.http.tls {
        return serve_https(listener, app, files, stopped);
    }
    let task = tokio::spawn(async move {
        let shutdown = async move {
            let _ = stopped.wait_for(|s| *s).await;
        };
        if let Err(e) = axum::serve(listener, app)
            .with_graceful_shutdown(shutdown)
            .await
        {
            tracing::error!(error = %e, "HTTP server failed");
        }
    });
    tracing::info!(%addr, "HTTP door open");
    Ok(task)
}

#[cfg(feature = "tls")]
fn serve_https(
    listener: tokio::net::TcpListener,
    app: axum::Router,
    files: &crate::settings::TlsFiles,
    stopped: watch::Receiver<bool>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let addr = listener.local_addr()?;
    let config = crate::security::tls::config(files)?;
    let task = tokio::spawn(crate::security::tls::serve(listener, app, config, stopped));
    tracing::info!(%addr, "HTTPS door open");
    Ok(task)
}

#[cfg(not(feature = "tls"))]
fn serve_https(
    _: tokio::net::TcpListener,
    _: axum::Router,
    _: &crate::settings::TlsFiles,
    _: watch::Receiver<bool>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    anyhow::bail!("[http] tls needs servo-server built with the cargo feature `tls`")
}

/// Runs `work` every `period` until `stopped`, each time on a blocking thread: the watchdog
/// sweep and the flush visit every session, which is linear in sessions.
fn every(
    period: Duration,
    mut stopped: watch::Receiver<bool>,
    work: impl Fn() + Clone + Send + Sync + 'static,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(period);
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    if let Err(e) = tokio::task::spawn_blocking(work.clone()).await {
                        tracing::error!(error = %e, "background task failed");
                    }
                }
                // The guard `wait_for` returns is not `Send`: dropped inside.
                _ = async { let _ = stopped.wait_for(|s| *s).await; } => break,
            }
        }
    })
}
