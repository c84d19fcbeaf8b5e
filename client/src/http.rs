//! The HTTP transport: JSON over HTTP/1.1 to the service's `/v1` routes.
//!
//! Idempotent calls (GET, PUT, DELETE) are retried on connection failures with a bounded
//! backoff, so a restarting service is waited for; a measurement (POST) is sent once.
//! `https://` needs the cargo feature `tls` and the certificate of the authority that
//! signed the service's ([`HttpTransport::with_ca`]).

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

pub use crate::event_stream::{EventStream, ServerEvent};

#[cfg(feature = "tls")]
type Connector = hyper_rustls::HttpsConnector<HttpConnector>;
#[cfg(not(feature = "tls"))]
type Connector = HttpConnector;

/// A connection to the service's HTTP door.
#[derive(Clone)]
pub struct HttpTransport {
    client: HyperClient<Connector, Full<Bytes>>,
    base: String,
    token: Option<String>,
}

impl HttpTransport {
    /// `base` like `http://127.0.0.1:8700`.
    pub fn new(base: &str, token: Option<String>) -> Result<Self, ClientError> {
        Self::with_ca(base, token, None)
    }

    /// `base` may also be `https://...`: the service's certificate must then be signed by
    /// the authority whose certificate (PEM) is the file `ca`.
    pub fn with_ca(
        base: &str,
        token: Option<String>,
        ca: Option<&std::path::Path>,
    ) -> Result<Self, ClientError> {
        let base = base.trim_end_matches('/').to_string();
        let https = base.starts_with("https://");
        if !https && !base.starts_with("http://") {
            return Err(ClientError::InvalidArgument(format!(
                "HTTP base URL must start with http:// or https:// (got {base:?})"
            )));
        }
        let mut http = HttpConnector::new();
        http.set_nodelay(true);
        http.set_connect_timeout(Some(Duration::from_secs(2)));
        let connector = connector(http, https, ca)?;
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
        (content_type, body): (&str, &Bytes),
        timeout: Duration,
    ) -> Result<(StatusCode, Bytes), ClientError> {
        let mut request = Request::builder()
            .method(method.clone())
            .uri(format!("{}{}", self.base, path))
            .header(header::CONTENT_TYPE, content_type);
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
            Ok((status, body_of(response).await?))
        };
        tokio::time::timeout(timeout, exchange)
            .await
            .map_err(|_| ClientError::Timeout(timeout))?
    }

    /// Opens a stream of server-sent events at `path`.
    pub async fn events(
        &self,
        path: &str,
        session: Option<&str>,
    ) -> Result<EventStream, ClientError> {
        let mut request = Request::builder()
            .uri(format!("{}{}", self.base, path))
            .header(header::ACCEPT, "text/event-stream");
        if let Some(token) = &self.token {
            request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
        }
        let request = request
            .body(Full::new(Bytes::new()))
            .map_err(|e| ClientError::InvalidArgument(e.to_string()))?;
        let response = tokio::time::timeout(Duration::from_secs(5), self.client.request(request))
            .await
            .map_err(|_| ClientError::Timeout(Duration::from_secs(5)))?
            .map_err(|e| ClientError::Unreachable(format!("{}: {e}", self.base)))?;
        let status = response.status();
        if !status.is_success() {
            let reply = body_of(response).await?;
            return Err(refusal(status, &reply, session));
        }
        Ok(EventStream::new(response.into_body()))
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
        self.call_with(method, path, ("application/json", bytes), session, timeout)
            .await
    }

    /// [`HttpTransport::call`] with a body of `content_type` as it is.
    pub async fn call_with<T: DeserializeOwned>(
        &self,
        method: Method,
        path: &str,
        (content_type, bytes): (&str, Bytes),
        session: Option<&str>,
        timeout: Duration,
    ) -> Result<Option<T>, ClientError> {
        let idempotent = method != Method::POST;
        let mut attempt = 0;
        let (status, reply) = loop {
            match self
                .send_once(&method, path, (content_type, &bytes), timeout)
                .await
            {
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
        Err(refusal(status, &reply, session))
    }
}

#[cfg(feature = "tls")]
fn connector(
    mut http: HttpConnector,
    https: bool,
    ca: Option<&std::path::Path>,
) -> Result<Connector, ClientError> {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject;
    http.enforce_http(false);
    let mut roots = rustls::RootCertStore::empty();
    match ca {
        Some(path) => {
            let bad = |e: &dyn std::fmt::Display| {
                ClientError::InvalidArgument(format!("the CA certificate {}: {e}", path.display()))
            };
            for cert in CertificateDer::pem_file_iter(path).map_err(|e| bad(&e))? {
                roots.add(cert.map_err(|e| bad(&e))?).map_err(|e| bad(&e))?;
            }
        }
        None if https => {
            return Err(ClientError::InvalidArgument(
                "https:// needs the certificate of the authority that signed the service's (--ca)"
                    .into(),
            ));
        }
        None => {}
    }
    // ring, as the service: see its security::tls.
    #[allow(deprecated)]
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let tls = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| ClientError::InvalidArgument(e.to_string()))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(hyper_rustls::HttpsConnectorBuilder::new()
        .with_tls_config(tls)
        .https_or_http()
        .enable_http1()
        .wrap_connector(http))
}

#[cfg(not(feature = "tls"))]
fn connector(
    http: HttpConnector,
    https: bool,
    _ca: Option<&std::path::Path>,
) -> Result<Connector, ClientError> {
    if https {
        return Err(ClientError::InvalidArgument(
            "https:// needs servo-client built with the cargo feature `tls`".into(),
        ));
    }
    Ok(http)
}

/// A whole response body.
async fn body_of(response: hyper::Response<hyper::body::Incoming>) -> Result<Bytes, ClientError> {
    Ok(response
        .into_body()
        .collect()
        .await
        .map_err(|e| ClientError::Unreachable(e.to_string()))?
        .to_bytes())
}

/// The error a refused request reports: the service's error body, or its status.
fn refusal(status: StatusCode, reply: &[u8], session: Option<&str>) -> ClientError {
    match serde_json::from_slice::<proto::ErrorBody>(reply) {
        Ok(body) => ClientError::from_detail(body.error, session),
        Err(_) => {
            ClientError::Protocol(format!("HTTP {status}: {}", String::from_utf8_lossy(reply)))
        }
    }
}
