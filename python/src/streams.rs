//! A session's live results (`Client.subscribe`) and live events (`Client.events`), as
//! Python iterators: `next()` waits with the GIL released, and wakes every
//! [`SIGNAL_CHECK`] so that Ctrl-C interrupts it. `_poll` is the bounded wait the asyncio
//! side (`servo_client._aio`) runs in a worker thread.

use std::sync::Arc;
use std::time::Duration;

use pyo3::exceptions::PyStopIteration;
use pyo3::prelude::*;
use servo_client::http::EventStream;
use tokio::sync::Mutex;

use crate::errors::{OrRaise, to_py};
use crate::result::StepResult;
use crate::runtime::wait_for;

/// How often a waiting `next()` lets Python look at its signals.
const SIGNAL_CHECK: Duration = Duration::from_millis(100);

/// What a bounded wait on a stream found.
enum Polled<T> {
    Item(T),
    Ended,
    Pending,
}

/// The next item, waiting [`SIGNAL_CHECK`] at a time (a Ctrl-C raises between two waits).
fn next_item<T>(
    py: Python<'_>,
    mut poll: impl FnMut(Duration) -> PyResult<Polled<T>>,
) -> PyResult<T> {
    loop {
        match poll(SIGNAL_CHECK)? {
            Polled::Item(item) => return Ok(item),
            Polled::Ended => return Err(PyStopIteration::new_err(())),
            Polled::Pending => py.check_signals()?,
        }
    }
}

/// One wait of at most `timeout` s, as `_poll` answers it: `(ended, item)`.
fn poll_item<T>(
    timeout: f64,
    poll: impl FnOnce(Duration) -> PyResult<Polled<T>>,
) -> PyResult<(bool, Option<T>)> {
    Ok(match poll(Duration::from_secs_f64(timeout.max(0.0)))? {
        Polled::Item(item) => (false, Some(item)),
        Polled::Ended => (true, None),
        Polled::Pending => (false, None),
    })
}

/// The results of one session as they are produced, over either door.
#[pyclass(module = "servo_client")]
pub struct Results {
    stream: Arc<Mutex<servo_client::TwistStream>>,
}

impl Results {
    pub fn new(stream: servo_client::TwistStream) -> Results {
        Results {
            stream: Arc::new(Mutex::new(stream)),
        }
    }

    fn poll(&self, py: Python<'_>, limit: Duration) -> PyResult<Polled<StepResult>> {
        let stream = self.stream.clone();
        Ok(
            match wait_for(py, limit, async move { stream.lock().await.next().await }) {
                Some(Some(r)) => Polled::Item(StepResult::new(py, r)),
                Some(None) => Polled::Ended,
                None => Polled::Pending,
            },
        )
    }
}

/// One event of a session's live stream (docs/protocol.md, "Live streams"): its `name`
/// (`session`, `step`, `setpoint`, `reset`, `deleted`, ...) and its `data`, the event's
/// JSON as Python values.
#[pyclass(module = "servo_client", frozen)]
pub struct Event {
    #[pyo3(get)]
    name: String,
    #[pyo3(get)]
    data: Py<PyAny>,
}

#[pymethods]
impl Event {
    fn __repr__(&self) -> String {
        format!("Event(name={:?})", self.name)
    }
}

/// A session's live events, over the HTTP door.
#[pyclass(module = "servo_client")]
pub struct Events {
    stream: Arc<Mutex<EventStream>>,
}

impl Events {
    pub fn new(stream: EventStream) -> Events {
        Events {
            stream: Arc::new(Mutex::new(stream)),
        }
    }

    fn poll(&self, py: Python<'_>, limit: Duration) -> PyResult<Polled<Event>> {
        let stream = self.stream.clone();
        let next = wait_for(py, limit, async move { stream.lock().await.next().await });
        match next {
            None => Ok(Polled::Pending),
            Some(next) => match next.or_raise(py)? {
                None => Ok(Polled::Ended),
                Some(e) => {
                    let data = py
                        .import("json")?
                        .call_method1("loads", (e.data,))
                        .map_err(|err| {
                            to_py(py, servo_client::ClientError::Protocol(err.to_string()))
                        })?;
                    Ok(Polled::Item(Event {
                        name: e.name,
                        data: data.unbind(),
                    }))
                }
            },
        }
    }
}

/// Python's iterator and async iterator protocols for a stream class whose `poll` waits a
/// bounded time for its next item.
macro_rules! stream_protocol {
    ($class:ty, $item:ty) => {
        #[pymethods]
        impl $class {
            fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
                slf
            }

            fn __next__(&self, py: Python<'_>) -> PyResult<$item> {
                next_item(py, |limit| self.poll(py, limit))
            }

            fn __aiter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
                slf
            }

            fn __anext__<'py>(
                slf: PyRef<'py, Self>,
                py: Python<'py>,
            ) -> PyResult<Bound<'py, PyAny>> {
                py.import("servo_client._aio")?
                    .call_method1("anext", (slf,))
            }

            /// At most `timeout` s for the next item: `(False, item)`, `(False, None)` when
            /// none came in time, `(True, None)` when the stream ended.
            fn _poll(&self, py: Python<'_>, timeout: f64) -> PyResult<(bool, Option<$item>)> {
                poll_item(timeout, |limit| self.poll(py, limit))
            }
        }
    };
}

stream_protocol!(Results, StepResult);
stream_protocol!(Events, Event);
