//! The few calls of etcd's v3 API that ownership needs, over its JSON gateway (`/v3/...`
//! on every member's client URL): the same API as its gRPC one, with keys and values in
//! base64, spoken with the hyper client the workspace builds anyway. A call goes to the
//! member that answered last and moves on to the next one when that member is down.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as B64;
use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use serde_json::{Value, json};

#[derive(Debug, thiserror::Error)]
pub enum EtcdError {
    /// No member answered within the call's time.
    #[error("no etcd member answered ({0})")]
    Unreachable(String),
    /// A member answered with an error.
    #[error("etcd refused: {0}")]
    Refused(String),
    #[error("an etcd endpoint that is not an http:// URL: {0:?}")]
    Endpoint(String),
}

/// A key as etcd holds it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Kv {
    pub key: String,
    pub value: String,
    /// The lease it is attached to (0: none).
    pub lease: i64,
    /// The revision of the write that gave it this value.
    pub mod_revision: u64,
}

/// What a write-if-absent came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Put {
    /// Written, at this revision.
    Written(u64),
    /// The key was there already, as it is.
    Held(Kv),
}

/// A lease granted: its id and the time to live etcd gave it (whole seconds, at least its
/// own minimum, which may be more than was asked).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lease {
    pub id: i64,
    pub ttl: Duration,
}

pub struct Etcd {
    endpoints: Vec<String>,
    client: Client<HttpConnector, Full<Bytes>>,
    /// The member that answered last.
    current: AtomicUsize,
    timeout: Duration,
}

fn b64(s: &str) -> String {
    B64.encode(s)
}

fn unb64(v: &Value) -> String {
    v.as_str()
        .and_then(|s| B64.decode(s).ok())
        .and_then(|b| String::from_utf8(b).ok())
        .unwrap_or_default()
}

/// etcd's JSON writes 64-bit numbers as strings, and leaves out fields that are zero.
fn number(v: &Value) -> i64 {
    match v {
        Value::String(s) => s.parse().unwrap_or(0),
        Value::Number(n) => n.as_i64().unwrap_or(0),
        _ => 0,
    }
}

fn kv(v: &Value) -> Kv {
    Kv {
        key: unb64(&v["key"]),
        value: unb64(&v["value"]),
        lease: number(&v["lease"]),
        mod_revision: number(&v["mod_revision"]).max(0) as u64,
    }
}

/// The first key after every key that starts with `prefix`.
fn range_end(prefix: &str) -> String {
    let mut end = prefix.as_bytes().to_vec();
    if let Some(last) = end.last_mut() {
        *last += 1;
    }
    B64.encode(end)
}

impl Etcd {
    /// A client of the members at `endpoints` (`http://host:port`), each call given up
    /// after `timeout` per member.
    pub fn new(endpoints: &[String], timeout: Duration) -> Result<Self, EtcdError> {
        for e in endpoints {
            if !e.starts_with("http://") {
                return Err(EtcdError::Endpoint(e.clone()));
            }
        }
        let mut http = HttpConnector::new();
        http.set_nodelay(true);
        http.set_connect_timeout(Some(timeout));
        Ok(Self {
            endpoints: endpoints
                .iter()
                .map(|e| e.trim_end_matches('/').to_string())
                .collect(),
            client: Client::builder(hyper_util::rt::TokioExecutor::new()).build(http),
            current: AtomicUsize::new(0),
            timeout,
        })
    }

    async fn call(&self, path: &str, body: Value) -> Result<Value, EtcdError> {
        let body = Bytes::from(body.to_string());
        let first = self.current.load(Ordering::Relaxed);
        let mut last = String::from("no endpoint");
        for i in 0..self.endpoints.len() {
            let at = (first + i) % self.endpoints.len();
            match self.call_one(&self.endpoints[at], path, body.clone()).await {
                Ok(v) => {
                    self.current.store(at, Ordering::Relaxed);
                    return Ok(v);
                }
                Err(EtcdError::Unreachable(e)) => last = format!("{}: {e}", self.endpoints[at]),
                Err(e) => return Err(e),
            }
        }
        Err(EtcdError::Unreachable(last))
    }

    async fn call_one(&self, endpoint: &str, path: &str, body: Bytes) -> Result<Value, EtcdError> {
        let request = hyper::Request::post(format!("{endpoint}{path}"))
            .header(hyper::header::CONTENT_TYPE, "application/json")
            .body(Full::new(body))
            .map_err(|e| EtcdError::Endpoint(e.to_string()))?;
        let answer = async {
            let response = self
                .client
                .request(request)
                .await
                .map_err(|e| EtcdError::Unreachable(e.to_string()))?;
            let status = response.status();
            let bytes = response
                .into_body()
                .collect()
                .await
                .map_err(|e| EtcdError::Unreachable(e.to_string()))?
                .to_bytes();
            let value: Value = serde_json::from_slice(&bytes)
                .map_err(|e| EtcdError::Refused(format!("an unreadable answer: {e}")))?;
            // A member without a leader (its quorum lost) answers an error: ask another.
            if !status.is_success() || value.get("error").is_some() {
                let message = value["error"]["message"]
                    .as_str()
                    .or(value["message"].as_str())
                    .or(value["error"].as_str())
                    .unwrap_or("an error")
                    .to_string();
                return Err(EtcdError::Unreachable(format!("{status}: {message}")));
            }
            Ok(value)
        };
        tokio::time::timeout(self.timeout, answer)
            .await
            .map_err(|_| EtcdError::Unreachable(format!("no answer within {:?}", self.timeout)))?
    }

    /// A new lease of `ttl` (whole seconds, at least 1).
    pub async fn grant(&self, ttl: Duration) -> Result<Lease, EtcdError> {
        let asked = ttl.as_secs().max(1);
        let v = self
            .call("/v3/lease/grant", json!({ "TTL": asked.to_string() }))
            .await?;
        let id = number(&v["ID"]);
        let ttl = number(&v["TTL"]);
        if id == 0 || ttl <= 0 {
            return Err(EtcdError::Refused(format!("no lease granted: {v}")));
        }
        Ok(Lease {
            id,
            ttl: Duration::from_secs(ttl as u64),
        })
    }

    /// Renews lease `id`; `None` if etcd has it no more (it expired, or was revoked).
    pub async fn keep_alive(&self, id: i64) -> Result<Option<Duration>, EtcdError> {
        let v = self
            .call("/v3/lease/keepalive", json!({ "ID": id.to_string() }))
            .await?;
        let ttl = number(&v["result"]["TTL"]);
        Ok((ttl > 0).then(|| Duration::from_secs(ttl as u64)))
    }

    /// Gives the lease up: its keys go at once.
    pub async fn revoke(&self, id: i64) -> Result<(), EtcdError> {
        self.call("/v3/lease/revoke", json!({ "ID": id.to_string() }))
            .await
            .map(drop)
    }

    /// Writes `key` = `value` on `lease` if the key does not exist.
    pub async fn put_if_absent(
        &self,
        key: &str,
        value: &str,
        lease: i64,
    ) -> Result<Put, EtcdError> {
        let k = b64(key);
        let v = self
            .call(
                "/v3/kv/txn",
                json!({
                    "compare": [{ "target": "CREATE", "key": k, "create_revision": "0" }],
                    "success": [{ "request_put": { "key": k, "value": b64(value), "lease": lease.to_string() } }],
                    "failure": [{ "request_range": { "key": k } }],
                }),
            )
            .await?;
        if v["succeeded"].as_bool() == Some(true) {
            return Ok(Put::Written(number(&v["header"]["revision"]).max(0) as u64));
        }
        match v["responses"][0]["response_range"]["kvs"].get(0) {
            Some(held) => Ok(Put::Held(kv(held))),
            // Gone between the compare and the range: cannot happen in one transaction.
            None => Err(EtcdError::Refused(format!(
                "a transaction without its key: {v}"
            ))),
        }
    }

    /// Deletes `key` if its value is `value`; whether it did.
    pub async fn delete_if(&self, key: &str, value: &str) -> Result<bool, EtcdError> {
        let k = b64(key);
        let v = self
            .call(
                "/v3/kv/txn",
                json!({
                    "compare": [{ "target": "VALUE", "key": k, "value": b64(value) }],
                    "success": [{ "request_delete_range": { "key": k } }],
                }),
            )
            .await?;
        Ok(v["succeeded"].as_bool() == Some(true))
    }

    /// Writes `key` = `value` on `lease`, whatever was there.
    pub async fn put(&self, key: &str, value: &str, lease: i64) -> Result<(), EtcdError> {
        self.call(
            "/v3/kv/put",
            json!({ "key": b64(key), "value": b64(value), "lease": lease.to_string() }),
        )
        .await
        .map(drop)
    }

    /// Every key that starts with `prefix`.
    pub async fn range(&self, prefix: &str) -> Result<Vec<Kv>, EtcdError> {
        let v = self
            .call(
                "/v3/kv/range",
                json!({ "key": b64(prefix), "range_end": range_end(prefix) }),
            )
            .await?;
        Ok(v["kvs"]
            .as_array()
            .map(|kvs| kvs.iter().map(kv).collect())
            .unwrap_or_default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prefix_range_ends_after_its_last_key() {
        assert_eq!(
            B64.decode(range_end("servo/owners/")).unwrap(),
            b"servo/owners0"
        );
    }

    #[test]
    fn etcds_numbers_are_read_as_it_writes_them() {
        let v =
            json!({"key": b64("a/b"), "value": b64("svc"), "lease": "7587", "mod_revision": "12"});
        assert_eq!(
            kv(&v),
            Kv {
                key: "a/b".into(),
                value: "svc".into(),
                lease: 7587,
                mod_revision: 12
            }
        );
        // Zero fields are left out.
        assert_eq!(kv(&json!({"key": b64("k")})).lease, 0);
    }

    #[test]
    fn only_http_endpoints_are_taken() {
        assert!(Etcd::new(&["127.0.0.1:2379".into()], Duration::from_secs(1)).is_err());
    }
}
