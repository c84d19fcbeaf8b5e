//! `servo_client` for Python: the Rust client of `servo-server` (`servo-client`), with
//! numpy arrays in and out. The Python package (`python/servo_client`) re-exports what this
//! extension module (`servo_client._native`) defines and adds the asyncio side.
//!
//! - `runtime`: the one tokio runtime every call waits on, with the GIL released;
//! - `errors`: the service's errors as the package's exceptions;
//! - `convert`: numpy arrays and Python dicts to and from the `proto` types;
//! - `client`: the `Client` class; `result`: `StepResult`; `streams`: live results and
//!   events, as iterators;
//! - `vision`: tags found in a numpy image, and numpy images as camera frames.

mod client;
mod convert;
mod errors;
mod result;
mod runtime;
mod streams;
mod vision;

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<client::Client>()?;
    m.add_class::<result::StepResult>()?;
    m.add_class::<streams::Results>()?;
    m.add_class::<streams::Events>()?;
    m.add_class::<streams::Event>()?;
    m.add_class::<vision::Detection>()?;
    m.add_function(wrap_pyfunction!(vision::detect, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
