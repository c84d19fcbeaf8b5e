//! `servo-server`: runs the controller service until SIGINT or SIGTERM.

use std::io::IsTerminal;

use anyhow::Context;
use clap::Parser;
use servo_server::service::Service;
use servo_server::settings::args::Args;
use tracing_subscriber::prelude::*;
use tracing_subscriber::{EnvFilter, Layer};

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    // The log's own filter, and beside it the audit of what zenoh refuses.
    // Colour only for a person at a terminal, not in a file, a pipe or a journal.
    let log = tracing_subscriber::fmt::layer().with_ansi(std::io::stdout().is_terminal());
    let log = if args.log_json {
        log.json().with_filter(filter).boxed()
    } else {
        log.with_filter(filter).boxed()
    };
    tracing_subscriber::registry()
        .with(log)
        .with(servo_server::audit_layer())
        .init();
    let settings = args.settings()?;
    let service = Service::start(&settings)
        .await
        .context("starting servo-server")?;
    // One line on stdout that scripts and tests can wait for.
    println!(
        "servo-server ready http={} sessions={}",
        service
            .http_addr
            .map_or("off".to_string(), |a| a.to_string()),
        service.engine.len()
    );
    wait_for_signal().await?;
    tracing::info!("shutting down");
    service.shutdown().await
}

async fn wait_for_signal() -> anyhow::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
        _ = term.recv() => {}
    }
    Ok(())
}
