//! The HTTP transport: JSON over HTTP/1.1 to the service's `/v1` routes.
//!
//! Idempotent calls (GET, PUT, DELETE) are retried on connection failures with a bounded
//! backoff, so a restarting service is waited for; a measurement (POST) is sent once.

use std::time::Duration;

use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper::{Method, Request, StatusCode, header};
use hyper_util::client::legacy::Client as HyperClient;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::ClientError;

/// Waits between retries of an idempotent call: about 3.5 s in all.
const BACKOFF_MS: [u64; 5] = [50, 150, 400, 1000, 2000];

/// A connection to the service's HTTP door.
#[derive(Clone)]
pub struct HttpTransport {
    client: HyperClient<HttpConnector, Full<Bytes>>,
    base: String,
    token: Option<String>,
}

impl HttpTransport {
    /// `base` like `http://127.0.0.1:8700`.
    pub fn new(base: &str, token: Option<String>) -> Result<Self, ClientError> {
        let base = base.trim_end_matches('/').to_string();
        if !base.starts_with("http://") {
            return Err(ClientError::InvalidArgument(format!(
                "HTTP base URL must start with http:// (got {base:?})"
            )));
        }
        let mut connector = HttpConnector::new();
        connector.set_nodelay(true);
        connector.set_connect_timeout(Some(Duration::from_secs(2)));
        let client = HyperClient::builder(TokioExecutor::new()).build(connector);
        Ok(Self {
            client,
            base,
            token,
        })
    }

    async fn send_once(
        &self,
        method: &Method,
        path: &str,
        body: &Bytes,
        timeout: Duration,
    ) -> Result<(StatusCode, Bytes), ClientError> {
        let mut request = Request::builder()
            .method(method.clone())
            .uri(format!("{}{}", self.base, path))
            .header(header::CONTENT_TYPE, "application/json");
        if let Some(token) = &self.token {
            request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
        }
        let request = request
            .body(Full::new(body.clone()))
            .map_err(|e| ClientError::InvalidArgument(e.to_string()))?;
        let exchange = async {
            let response = self
                .client
                .request(request)
                .await
                .map_err(|e| ClientError::Unreachable(format!("{}: {e}", self.base)))?;
            let status = response.status();
            let bytes = response
                .into_body()
                .collect()
                .await
                .map_err(|e| ClientError::Unreachable(e.to_string()))?
                .to_bytes();
            Ok((status, bytes))
        };
        tokio::time::timeout(timeout, exchange)
            .await
            .map_err(|_| ClientError::Timeout(timeout))?
    }

    /// One call; `Ok(None)` for 204.
    pub async fn call<B: Serialize, T: DeserializeOwned>(
        &self,
        method: Method,
        path: &str,
        body: Option<&B>,
        session: Option<&str>,
        timeout: Duration,
    ) -> Result<Option<T>, ClientError> {
        let bytes = match body {
            Some(b) => Bytes::from(
                serde_json::to_vec(b).map_err(|e| ClientError::InvalidArgument(e.to_string()))?,
            ),
            None => Bytes::new(),
        };
        let idempotent = method != Method::POST;
        let mut attempt = 0;
        let (status, reply) = loop {
            match self.send_once(&method, path, &bytes, timeout).await {
                Err(ClientError::Unreachable(e)) if idempotent && attempt < BACKOFF_MS.len() => {
                    tracing::debug!(error = %e, attempt, "retrying");
                    tokio::time::sleep(Duration::from_millis(BACKOFF_MS[attempt])).await;
                    attempt += 1;
                }
                other => break other?,
            }
        };
        if status.is_success() {
            if status == StatusCode::NO_CONTENT || reply.is_empty() {
                return Ok(None);
            }
            return serde_json::from_slice(&reply).map(Some).map_err(|e| {
                ClientError::Protocol(format!("{e}: {}", String::from_utf8_lossy(&reply)))
            });
        }
        match serde_json::from_slice::<proto::ErrorBody>(&reply) {
            Ok(body) => Err(ClientError::from_detail(body.error, session)),
            Err(_) => Err(ClientError::Protocol(format!(
                "HTTP {status}: {}",
                String::from_utf8_lossy(&reply)
            ))),
        }
    }
}
