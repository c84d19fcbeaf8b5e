//! The tokio runtime the client's calls run on, made on first use, and the wait on a call
//! with the GIL released, so that other Python threads run while one waits on the network.

use std::future::Future;
use std::sync::OnceLock;
use std::time::Duration;

use pyo3::prelude::*;

fn runtime() -> &'static tokio::runtime::Runtime {
    static RUNTIME: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RUNTIME.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("servo-client")
            .enable_all()
            .build()
            .expect("a tokio runtime")
    })
}

/// Runs `call` to its end with the GIL released.
pub fn wait<F>(py: Python<'_>, call: F) -> F::Output
where
    F: Future + Send,
    F::Output: Send,
{
    py.detach(|| runtime().block_on(call))
}

/// Runs `call` for at most `limit` with the GIL released; `None` when it did not end.
pub fn wait_for<F>(py: Python<'_>, limit: Duration, call: F) -> Option<F::Output>
where
    F: Future + Send,
    F::Output: Send,
{
    py.detach(|| runtime().block_on(async { tokio::time::timeout(limit, call).await.ok() }))
}
