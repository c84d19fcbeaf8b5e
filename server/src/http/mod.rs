//! The HTTP door (axum): JSON routes under `/v1`, `/healthz`, `/metrics`, and the OpenAPI
//! document generated from the types. A thin adapter: every route is one engine call, and
//! answers its own request and nothing more (a step's twist reaches the other doors and
//! watchers through the engine's outbox).
//! `events` has the live streams, `dashboard` the page at `/` that shows them.
//!
//! Errors are `{"error": {"code", "message"}}` with the same [`ErrorCode`] the zenoh door
//! gives for the same fault ([`crate::payload`] reads bodies for both); the status follows
//! the code: 400 unreadable JSON or query, 401 missing or wrong token, 403 a viewer's token
//! on a route that changes something, 404 unknown session or route, 409 duplicate id, 413
//! body over the limit, 415 not JSON, 421 a session another service serves (the message says
//! which, and where its HTTP door is), 422 well-formed but invalid values, 429 a service
//! limit reached.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, FromRequest, FromRequestParts, Path, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use proto::{
    Access, ErrorBody, ErrorCode, History, HistoryQuery, Measurement, Role, SessionConfig,
    SessionInfo, SessionList, Setpoint, SetpointAccepted, StepResult,
};
use utoipa::OpenApi;

use crate::cluster::OtherServices;
use crate::engine::Engine;
use crate::error::ServiceError;
use crate::frames::{Frames, MAX_FRAME_BYTES};
use crate::log_gate::LogGate;
use crate::metrics::Gauges;
use crate::payload::{self, Payload};
use crate::security::audit::REFUSED;
use crate::settings::secret::Secret;
use proto::compact::Reply;

mod dashboard;
mod events;
mod images;

/// What the routes share.
#[derive(Clone)]
pub struct HttpState {
    pub engine: Arc<Engine>,
    /// Who may use the `/v1` routes.
    pub tokens: Arc<Tokens>,
    /// The other services on the zenoh network, whose sessions the list includes.
    pub others: Option<Arc<dyn OtherServices>>,
    /// Where camera frames are read.
    pub frames: Arc<Frames>,
    /// Ownership on the consensus store, when sessions are owned there (`/healthz` says how
    /// it stands).
    pub consensus: Option<Arc<crate::consensus::Consensus>>,
}

/// The bearer tokens and the role each gives. With no operator token every request is the
/// operator's (a service on loopback only, [`crate::security::exposure`]).
#[derive(Debug, Default)]
pub struct Tokens {
    pub operator: Option<Secret>,
    pub viewer: Option<Secret>,
}

impl Tokens {
    /// The role `given` (the bearer token, if any) has; `None` when it has none.
    fn role(&self, given: Option<&[u8]>) -> Option<Role> {
        let Some(operator) = &self.operator else {
            return Some(Role::Operator);
        };
        let given = given?;
        // Both compared whichever matches, so the time says nothing of which one it was.
        let is_operator = operator.matches(given);
        let is_viewer = self.viewer.as_ref().is_some_and(|v| v.matches(given));
        if is_operator {
            Some(Role::Operator)
        } else if is_viewer {
            Some(Role::Viewer)
        } else {
            None
        }
    }
}

/// An error response: the status for its code, and the body every door reports.
pub struct ApiError(StatusCode, ErrorBody);

impl ApiError {
    fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self(status_of(code), ErrorBody::new(code, message))
    }
}

/// The HTTP status of each error code.
fn status_of(code: ErrorCode) -> StatusCode {
    match code {
        ErrorCode::BadJson | ErrorCode::BadCompact | ErrorCode::BadQuery | ErrorCode::BadImage => {
            StatusCode::BAD_REQUEST
        }
        ErrorCode::Superseded => StatusCode::CONFLICT,
        ErrorCode::NotOwner => StatusCode::SERVICE_UNAVAILABLE,
        ErrorCode::InvalidInput | ErrorCode::InvalidConfig => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorCode::UnknownSession | ErrorCode::NotFound => StatusCode::NOT_FOUND,
        ErrorCode::DuplicateSession => StatusCode::CONFLICT,
        ErrorCode::ServedElsewhere => StatusCode::MISDIRECTED_REQUEST,
        ErrorCode::TooLarge => StatusCode::PAYLOAD_TOO_LARGE,
        ErrorCode::Unauthorized => StatusCode::UNAUTHORIZED,
        ErrorCode::Forbidden => StatusCode::FORBIDDEN,
        ErrorCode::LimitReached => StatusCode::TOO_MANY_REQUESTS,
        ErrorCode::Internal | ErrorCode::Unknown => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(self.1)).into_response()
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        let detail = e.detail();
        Self(status_of(detail.code), ErrorBody { error: detail })
    }
}

/// A JSON body, read by [`payload::decode`] as the zenoh door reads the same payload; a body
/// that does not say it is JSON is 415.
pub struct ApiJson<T>(pub T);

impl<T: Payload, S: Send + Sync> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let json = says_json(req.headers());
        let bytes = Bytes::from_request(req, state).await;
        json_body(json, bytes).map(Self)
    }
}

/// Whether a request's `Content-Type` is JSON.
fn says_json(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|mime| mime.trim().eq_ignore_ascii_case("application/json"))
}

/// Whether the request says its body is JSON, read without copying its headers.
struct SaysJson(bool);

impl<S: Send + Sync> FromRequestParts<S> for SaysJson {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _: &S,
    ) -> Result<Self, Self::Rejection> {
        Ok(Self(says_json(&parts.headers)))
    }
}

/// A body that says it is JSON (415 otherwise), read by [`payload::decode`].
fn json_body<T: Payload>(json: bool, bytes: Result<Bytes, BytesRejection>) -> Result<T, ApiError> {
    if !json {
        let mut e = ApiError::new(ErrorCode::BadJson, "the body must be application/json");
        e.0 = StatusCode::UNSUPPORTED_MEDIA_TYPE;
        return Err(e);
    }
    let bytes = bytes.map_err(|r| {
        if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(ErrorCode::TooLarge, r.body_text())
        } else {
            ApiError::new(ErrorCode::BadJson, r.body_text())
        }
    })?;
    Ok(payload::decode(&bytes)?)
}

/// `axum::extract::Query` with errors in our shape.
pub struct ApiQuery<T>(pub T);

impl<T, S> FromRequestParts<S> for ApiQuery<T>
where
    axum::extract::Query<T>: FromRequestParts<S, Rejection = QueryRejection>,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, Self::Rejection> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(value)) => Ok(Self(value)),
            Err(r) => Err(ApiError::new(ErrorCode::BadQuery, r.body_text())),
        }
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "servo-server",
        description = "Adaptive image-based visual servoing (Conticelli and Allotta) as a service."
    ),
    paths(
        create_session,
        list_sessions,
        get_session,
        configure_session,
        delete_session,
        put_setpoint,
        post_measurement,
        images::post_image,
        images::get_frame,
        reset_session,
        get_history,
        events::session_events,
        events::all_events,
        healthz,
        metrics,
        openapi,
        access
    ),
    components(schemas(
        Access,
        Role,
        ErrorBody,
        SessionConfig,
        SessionInfo,
        SessionList,
        Setpoint,
        proto::TagGoal,
        proto::Pose,
        SetpointAccepted,
        Measurement,
        StepResult,
        History,
        proto::StepEvent,
        proto::Lagged,
        proto::TagDetection,
        proto::FrameCounts,
        proto::Features,
        proto::Distortion
    ))
)]
pub struct ApiDoc;

/// The router: `/v1` (behind the token when one is set), `/healthz`, `/metrics`.
pub fn router(state: HttpState, body_limit: usize) -> Router {
    let v1 = Router::new()
        .route("/v1/sessions", post(create_session).get(list_sessions))
        .route(
            "/v1/sessions/{id}",
            get(get_session)
                .put(configure_session)
                .delete(delete_session),
        )
        .route(
            "/v1/sessions/{id}/setpoint",
            put(put_setpoint).layer(DefaultBodyLimit::max(MAX_FRAME_BYTES)),
        )
        .route("/v1/sessions/{id}/measurements", post(post_measurement))
        .route(
            "/v1/sessions/{id}/images",
            post(images::post_image).layer(DefaultBodyLimit::max(MAX_FRAME_BYTES)),
        )
        .route("/v1/sessions/{id}/frame", get(images::get_frame))
        .route("/v1/sessions/{id}/reset", post(reset_session))
        .route("/v1/sessions/{id}/history", get(get_history))
        .route("/v1/sessions/{id}/events", get(events::session_events))
        .route("/v1/events", get(events::all_events))
        .route("/v1/openapi.json", get(openapi))
        .route("/v1/access", get(access))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    Router::new()
        .merge(v1)
        .route("/", get(dashboard::page))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .fallback(|| async { ApiError::new(ErrorCode::NotFound, "no such route") })
        .layer(DefaultBodyLimit::max(body_limit))
        .with_state(state)
}

/// Lets a request through when its token's role allows its method: a viewer only reads
/// (GET). Refusals are counted and logged, at most once a second, with no token in them.
async fn require_token(
    State(state): State<HttpState>,
    headers: HeaderMap,
    mut request: Request,
    next: Next,
) -> Response {
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.as_bytes().strip_prefix(b"Bearer "));
    let metrics = state.engine.metrics();
    let Some(role) = state.tokens.role(given) else {
        metrics.count_unauthorized();
        if UNAUTHORIZED_LOGGED.admit() {
            tracing::warn!(method = %request.method(), path = %request.uri().path(), token = given.is_some(), "HTTP request refused: no valid token");
        }
        return ApiError::new(ErrorCode::Unauthorized, "a valid bearer token is required")
            .into_response();
    };
    if role == Role::Viewer && request.method() != axum::http::Method::GET {
        metrics.count_forbidden();
        if FORBIDDEN_LOGGED.admit() {
            tracing::warn!(method = %request.method(), path = %request.uri().path(), "HTTP request refused: a viewer's token");
        }
        return ApiError::new(
            ErrorCode::Forbidden,
            "this token may only read: changing a session needs the operator's token",
        )
        .into_response();
    }
    request.extensions_mut().insert(role);
    next.run(request).await
}

static UNAUTHORIZED_LOGGED: LogGate = LogGate::per_second();
static FORBIDDEN_LOGGED: LogGate = LogGate::per_second();

/// What the request's token may do: the dashboard asks, to offer only what works.
#[utoipa::path(get, path = "/v1/access", responses((status = 200, body = Access)))]
async fn access(axum::Extension(role): axum::Extension<Role>) -> Json<Access> {
    Json(Access { role })
}

#[utoipa::path(post, path = "/v1/sessions", request_body = SessionConfig,
    responses((status = 201, body = SessionInfo), (status = 409, body = ErrorBody), (status = 422, body = ErrorBody)))]
async fn create_session(
    State(s): State<HttpState>,
    ApiJson(config): ApiJson<SessionConfig>,
) -> Result<(StatusCode, Json<SessionInfo>), ApiError> {
    Ok((StatusCode::CREATED, Json(s.engine.create(config)?)))
}

/// Every session of every service on the zenoh network: each says which service serves
/// it (`service`).
#[utoipa::path(get, path = "/v1/sessions", responses((status = 200, body = SessionList)))]
async fn list_sessions(State(s): State<HttpState>) -> Json<SessionList> {
    let mut sessions = s.engine.list();
    if let Some(others) = &s.others {
        match others.sessions(REMOTE_LIST_TIMEOUT).await {
            Ok(others) => sessions.extend(others),
            Err(e) => tracing::warn!(error = %e, "the other services' sessions not listed"),
        }
        sessions.sort_by(|a, b| a.id.cmp(&b.id).then_with(|| a.service.cmp(&b.service)));
    }
    Json(SessionList { sessions })
}

/// How long the list waits for the other services' lists.
const REMOTE_LIST_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(1);

#[utoipa::path(get, path = "/v1/sessions/{id}", params(("id" = String, Path)),
    responses((status = 200, body = SessionInfo), (status = 404, body = ErrorBody)))]
async fn get_session(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Json<SessionInfo>, ApiError> {
    Ok(Json(s.engine.info(&id)?))
}

/// Replaces the session's configuration (and state), 200; or creates it, 201.
#[utoipa::path(put, path = "/v1/sessions/{id}", params(("id" = String, Path)), request_body = SessionConfig,
    responses((status = 200, body = SessionInfo), (status = 201, body = SessionInfo), (status = 422, body = ErrorBody)))]
async fn configure_session(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    ApiJson(config): ApiJson<SessionConfig>,
) -> Result<(StatusCode, Json<SessionInfo>), ApiError> {
    if !proto::keys::valid_session_id(&id) {
        return Err(ServiceError::InvalidId(id).into());
    }
    let (info, created) = s.engine.configure(&id, config)?;
    let status = if created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(info)))
}

#[utoipa::path(delete, path = "/v1/sessions/{id}", params(("id" = String, Path)),
    responses((status = 204), (status = 404, body = ErrorBody)))]
async fn delete_session(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    s.engine.delete(&id)?;
    Ok(StatusCode::NO_CONTENT)
}

/// A set-point in: JSON (`points` in pixels, or `tags` at their poses), or a goal image
/// (`image/jpeg`, `image/png`, raw pixels as `application/octet-stream`) whose tags the
/// session's detector finds. The answer gives the desired points the session now has.
#[utoipa::path(put, path = "/v1/sessions/{id}/setpoint", params(("id" = String, Path), proto::frame::GoalImageQuery),
    request_body(content = Setpoint, description = "JSON; or a goal image: image/jpeg, image/png, or raw pixels (application/octet-stream)"),
    responses((status = 200, body = SetpointAccepted), (status = 404, body = ErrorBody), (status = 413, body = ErrorBody),
        (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
async fn put_setpoint(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    SaysJson(json): SaysJson,
    ApiQuery(q): ApiQuery<proto::frame::GoalImageQuery>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<SetpointAccepted>, ApiError> {
    let bytes = body.map_err(|r| {
        let code = if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ErrorCode::TooLarge
        } else {
            ErrorCode::BadJson
        };
        ApiError::new(code, r.body_text())
    })?;
    if images::says_image(&headers) {
        return Ok(Json(
            images::put_goal_image(&s, &id, &q, &headers, bytes).await?,
        ));
    }
    if !json {
        let mut e = ApiError::new(
            ErrorCode::BadJson,
            "a set-point is application/json, or a goal image: image/jpeg, image/png or application/octet-stream",
        );
        e.0 = StatusCode::UNSUPPORTED_MEDIA_TYPE;
        return Err(e);
    }
    // JSON is held to what any other JSON body may be; only images get the frame limit.
    let setpoint: Setpoint = payload::decode(payload::bounded(&bytes)?)?;
    let points = s.engine.set_setpoint(&id, &setpoint)?;
    Ok(Json(SetpointAccepted {
        setpoint: id,
        points,
    }))
}

/// One measurement in, the step's result out. A body that cannot be read is refused here
/// and, for a session this service has, on its twist key too (a zero twist), as any refusal.
#[utoipa::path(post, path = "/v1/sessions/{id}/measurements", params(("id" = String, Path)), request_body = Measurement,
    responses((status = 200, body = StepResult), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
async fn post_measurement(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    SaysJson(json): SaysJson,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<StepResult>, ApiError> {
    // Kept (a reference count) only for a refusal, which names the `seq` it can read.
    let kept = body.as_ref().ok().cloned();
    let m = json_body::<Measurement>(json, body).inspect_err(|e| {
        let seq = kept.as_deref().and_then(payload::seq_of);
        s.engine
            .refuse_unread(&id, seq, e.1.error.clone(), Reply::Json);
    })?;
    Ok(Json(s.engine.step(&id, &m)?))
}

/// Back to the initial depth estimates; the set-point is kept.
#[utoipa::path(post, path = "/v1/sessions/{id}/reset", params(("id" = String, Path)),
    responses((status = 204), (status = 404, body = ErrorBody)))]
async fn reset_session(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    s.engine.reset(&id)?;
    Ok(StatusCode::NO_CONTENT)
}

#[utoipa::path(get, path = "/v1/sessions/{id}/history", params(("id" = String, Path), HistoryQuery),
    responses((status = 200, body = History), (status = 404, body = ErrorBody)))]
async fn get_history(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<HistoryQuery>,
) -> Result<Json<History>, ApiError> {
    let steps = s.engine.history(&id, q.last.unwrap_or(usize::MAX))?;
    Ok(Json(History { session: id, steps }))
}

#[utoipa::path(get, path = "/healthz", responses((status = 200, body = proto::Health)))]
async fn healthz(State(s): State<HttpState>) -> Json<proto::Health> {
    let ownership = s.consensus.as_ref().map(|c| c.health());
    let fenced = ownership.as_ref().is_some_and(|o| !o.commanding);
    Json(proto::Health {
        status: if fenced { "fenced" } else { "ok" }.into(),
        sessions: s.engine.len(),
        version: env!("CARGO_PKG_VERSION").into(),
        ownership,
    })
}

/// Prometheus text: sessions, steps, errors, step latency.
#[utoipa::path(get, path = "/metrics", responses((status = 200, content_type = "text/plain")))]
async fn metrics(State(s): State<HttpState>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        s.engine.metrics().render(&Gauges {
            zenoh_refused_logins: REFUSED.logins(),
            zenoh_denied: REFUSED.denied(),
            ..s.engine.gauges()
        }),
    )
}

#[utoipa::path(get, path = "/v1/openapi.json", responses((status = 200, content_type = "application/json")))]
async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}
