//! The whole service in one value: engine, store, HTTP and zenoh doors, and the background
//! work (watchdog sweep, periodic flush of depth estimates). `servo-server` runs one; the
//! simulated robot embeds one; tests start and stop them.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use tokio::sync::watch;

use crate::engine::{Engine, EngineLimits};
use crate::http::{HttpState, router};
use crate::settings::Settings;
use crate::store::Store;
use crate::zenoh_transport::ZenohDoor;

/// A running service.
pub struct Service {
    pub engine: Arc<Engine>,
    /// Where HTTP listens (the real port when 0 was asked for).
    pub http_addr: Option<SocketAddr>,
    stop: watch::Sender<bool>,
    http: Option<tokio::task::JoinHandle<()>>,
    background: Vec<tokio::task::JoinHandle<()>>,
    zenoh: Option<ZenohDoor>,
}

impl Service {
    pub async fn start(settings: &Settings) -> anyhow::Result<Self> {
        let store = match &settings.store.path {
            Some(path) => Some(
                Store::open(path)
                    .with_context(|| format!("opening the store {}", path.display()))?,
            ),
            None => None,
        };
        let limits = EngineLimits {
            max_sessions: settings.limits.max_sessions,
            max_points: settings.limits.max_points.min(crate::control::MAX_POINTS),
        };
        let engine = Arc::new(Engine::new(limits, store)?);
        let (stop, stopped) = watch::channel(false);

        let mut http_addr = None;
        let mut http = None;
        if settings.http.enabled {
            let listener = tokio::net::TcpListener::bind(settings.http.listen)
                .await
                .with_context(|| format!("binding HTTP to {}", settings.http.listen))?;
            let addr = listener.local_addr()?;
            let app = router(
                HttpState {
                    engine: engine.clone(),
                    token: settings.http.token.as_deref().map(Arc::from),
                },
                settings.http.body_limit,
            );
            let mut stopped = stopped.clone();
            http = Some(tokio::spawn(async move {
                let shutdown = async move {
                    let _ = stopped.wait_for(|s| *s).await;
                };
                if let Err(e) = axum::serve(listener, app)
                    .with_graceful_shutdown(shutdown)
                    .await
                {
                    tracing::error!(error = %e, "HTTP server failed");
                }
            }));
            tracing::info!(%addr, "HTTP door open");
            http_addr = Some(addr);
        }

        let zenoh = if settings.zenoh.enabled {
            Some(ZenohDoor::start(engine.clone(), &settings.zenoh.zenoh).await?)
        } else {
            None
        };

        let mut background = Vec::new();
        let eng = engine.clone();
        let mut stopped_w = stopped.clone();
        background.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(100));
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        let stale = eng.sweep_watchdogs(Instant::now());
                        if stale > 0 {
                            tracing::info!(sessions = stale, "sessions went stale");
                        }
                    }
                    _ = async { let _ = stopped_w.wait_for(|s| *s).await; } => break,
                }
            }
        }));
        let eng = engine.clone();
        let every = Duration::from_secs_f64(settings.store.flush_interval.clamp(0.01, 3600.0));
        let mut stopped_f = stopped;
        background.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        let eng = eng.clone();
                        match tokio::task::spawn_blocking(move || eng.flush(false)).await {
                            Ok(Err(e)) => tracing::error!(error = %e, "flushing estimates failed"),
                            Err(e) => tracing::error!(error = %e, "flush task failed"),
                            Ok(Ok(_)) => {}
                        }
                    }
                    _ = async { let _ = stopped_f.wait_for(|s| *s).await; } => break,
                }
            }
        }));
        Ok(Self {
            engine,
            http_addr,
            stop,
            http,
            background,
            zenoh,
        })
    }

    /// Stops taking requests, closes zenoh and writes every session to the store.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        if let Some(http) = self.http.take() {
            let _ = tokio::time::timeout(Duration::from_secs(5), http).await;
        }
        for task in self.background.drain(..) {
            let _ = task.await;
        }
        if let Some(zenoh) = self.zenoh.take() {
            zenoh.close().await;
        }
        let written = self.engine.flush(true)?;
        tracing::info!(sessions = written, "sessions saved; stopped");
        Ok(())
    }
}
