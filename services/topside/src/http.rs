//! The HTTP shell: routes, the event stream, token checks and security headers. Decisions are
//! made by [`crate::auth`] and [`crate::hub`]; this file maps them onto axum.
//!
//! | route | who | what |
//! |---|---|---|
//! | `GET /`, `/app.js`, `/style.css` | anyone | the dashboard, built into the binary |
//! | `GET /api/events` | viewer (or anyone, where allowed) | server-sent events, one JSON event per message |
//! | `GET /api/snapshot` | viewer (or anyone, where allowed) | the newest event of every stream |
//! | `GET /api/acks` | viewer (or anyone, where allowed) | recorded acknowledgements, newest first |
//! | `GET /api/whoami` | any token | the token's name and role |
//! | `POST /api/ack` | supervisor | acknowledge a diver's alerts: publishes `AlertAck` |
//! | `/api/recordings/...` | any token | the recordings API, when one is plugged in |
//! | `GET /healthz`, `GET /metrics` | anyone | liveness, Prometheus text |

use crate::acks::AckRecord;
use crate::auth::{AuthError, Principal, Role, token_in_query};
use crate::{AppState, now_ms};
use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderName, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use diverwatch_proto::{AlertAck, AlertKind, KeyExpr, Topic};
use serde::Deserialize;
use serde_json::json;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast::error::RecvError;
use tower_http::set_header::SetResponseHeaderLayer;
use tower_http::timeout::TimeoutLayer;

/// Content Security Policy: everything from this server, nothing inline, nothing elsewhere.
pub const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; \
                       object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

/// Largest request body accepted (an acknowledgement is a few dozen bytes).
pub const MAX_BODY: usize = 16 * 1024;

/// A comment line every so often keeps idle event streams open through proxies.
const KEEPALIVE: Duration = Duration::from_secs(15);

/// One event as the bytes of a server-sent event, encoded once for every browser.
pub fn sse_frame(ev: &str) -> Bytes {
    Bytes::from(format!("data: {ev}\n\n"))
}

/// A refusal, with the status the reason maps to and a JSON body saying what to do.
struct Refused(AuthError);

impl IntoResponse for Refused {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.0.status()).unwrap_or(StatusCode::UNAUTHORIZED);
        let mut r = (status, Json(json!({ "error": self.0.to_string() }))).into_response();
        if status == StatusCode::UNAUTHORIZED {
            r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        r
    }
}

fn reason(e: AuthError) -> &'static str {
    match e {
        AuthError::Missing => "missing",
        AuthError::Malformed => "malformed",
        AuthError::Unknown => "unknown",
        AuthError::Forbidden { .. } => "forbidden",
    }
}

fn authorization(headers: &HeaderMap) -> Option<&str> {
    headers.get(header::AUTHORIZATION).map(|v| v.to_str().unwrap_or("\u{0}"))
}

impl AppState {
    fn refuse(&self, e: AuthError) -> Refused {
        self.metrics.refuse(reason(e));
        Refused(e)
    }

    /// A token of at least `role`.
    fn require(&self, headers: &HeaderMap, role: Role) -> Result<Principal, Refused> {
        let p = self.tokens.authenticate(authorization(headers)).map_err(|e| self.refuse(e))?;
        crate::auth::authorize(&p, role).map_err(|e| self.refuse(e))?;
        Ok(p)
    }

    /// Read access to live data.
    fn may_view(&self, headers: &HeaderMap) -> Result<(), Refused> {
        self.tokens.may_view(authorization(headers)).map(|_| ()).map_err(|e| self.refuse(e))
    }
}

fn bad_request(what: impl Into<String>) -> Response {
    (StatusCode::BAD_REQUEST, Json(json!({ "error": what.into() }))).into_response()
}

/// Builds the whole application.
pub fn app(state: Arc<AppState>, recordings: Option<Router>, views: Vec<Router>) -> Router {
    let api = Router::new()
        .route("/", get(|| async { asset("index.html") }))
        .route("/app.js", get(|| async { asset("app.js") }))
        .route("/style.css", get(|| async { asset("style.css") }))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/api/snapshot", get(snapshot))
        .route("/api/acks", get(acks))
        .route("/api/whoami", get(whoami))
        .route("/api/ack", post(ack))
        .layer(TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, Duration::from_secs(10)))
        .route("/api/events", get(events))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY))
        .fallback(|| async { (StatusCode::NOT_FOUND, Json(json!({ "error": "no such route" }))) })
        .with_state(state.clone());
    let mut app = match recordings {
        Some(r) => api.nest("/api/recordings", r.layer(middleware::from_fn_with_state(state.clone(), any_token))),
        None => api,
    };
    for v in views {
        app = app.merge(v.layer(middleware::from_fn_with_state(state.clone(), viewer)));
    }
    let h = |name: &'static str, value: &'static str| SetResponseHeaderLayer::if_not_present(HeaderName::from_static(name), HeaderValue::from_static(value));
    app.layer(middleware::from_fn_with_state(state, no_token_in_url))
        .layer(h("content-security-policy", CSP))
        .layer(h("x-content-type-options", "nosniff"))
        .layer(h("x-frame-options", "DENY"))
        .layer(h("referrer-policy", "no-referrer"))
        .layer(h("cross-origin-opener-policy", "same-origin"))
        .layer(h("cross-origin-resource-policy", "same-origin"))
        .layer(h("permissions-policy", "camera=(), microphone=(), geolocation=()"))
        .layer(h("cache-control", "no-store"))
}

/// Tokens travel in the `Authorization` header only: a URL carrying one is refused, so that
/// the habit never takes hold (URLs end up in logs and histories).
async fn no_token_in_url(State(state): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    if token_in_query(req.uri().query()) {
        state.metrics.refuse("token_in_url");
        return bad_request("tokens are never accepted in URLs: send `Authorization: Bearer <token>`");
    }
    next.run(req).await
}

/// Recordings: any valid token, never anonymous.
async fn any_token(State(state): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    match state.require(req.headers(), Role::Viewer) {
        Ok(_) => next.run(req).await,
        Err(r) => r.into_response(),
    }
}

/// Read-only APIs merged in: the same check as live data.
async fn viewer(State(state): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    match state.may_view(req.headers()) {
        Ok(()) => next.run(req).await,
        Err(r) => r.into_response(),
    }
}

fn asset(name: &str) -> Response {
    match crate::assets::get(name) {
        Some((body, mime)) => ([(header::CONTENT_TYPE, mime)], body).into_response(),
        None => StatusCode::NOT_FOUND.into_response(),
    }
}

async fn healthz(State(state): State<Arc<AppState>>) -> Response {
    let streams = state.hub.lock().map(|h| h.streams()).unwrap_or(0);
    Json(json!({ "status": "ok", "streams": streams, "clients": state.metrics.clients.get() })).into_response()
}

async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    // The node's own metrics (Zenoh samples in, dropped, hop latencies) beside the server's,
    // both Prometheus text 0.0.4, the format of every stage's `/metrics`.
    let node = state.node.metrics().encode().unwrap_or_default();
    let text = join_expositions(&[&node, &state.metrics.encode()]);
    ([(header::CONTENT_TYPE, prometheus_client::encoding::prometheus_text::CONTENT_TYPE)], text).into_response()
}

/// Prometheus text expositions one after the other, each ending its last line: issue 14 found
/// `...uptime_seconds{..} 269.78# HELP ...` where a trim had taken the node's final newline
/// and the server's text was appended to the same line, so every scrape failed.
pub fn join_expositions(parts: &[&str]) -> String {
    let mut out = String::with_capacity(parts.iter().map(|p| p.len() + 1).sum());
    for p in parts.iter().filter(|p| !p.trim().is_empty()) {
        out.push_str(p);
        if !p.ends_with('\n') {
            out.push('\n');
        }
    }
    out
}

async fn snapshot(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = state.may_view(&headers) {
        return r.into_response();
    }
    let body = match state.hub.lock() {
        Ok(h) => h.snapshot(now_ms()),
        Err(_) => return StatusCode::INTERNAL_SERVER_ERROR.into_response(),
    };
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}

async fn acks(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = state.may_view(&headers) {
        return r.into_response();
    }
    let log = state.log.clone();
    match tokio::task::spawn_blocking(move || log.recent_acks(100)).await.unwrap_or_else(|e| Err(e.to_string())) {
        Ok(a) => Json(json!({ "acks": a })).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, Json(json!({ "error": format!("ack log: {e}") }))).into_response(),
    }
}

async fn whoami(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    match state.require(&headers, Role::Viewer) {
        Ok(p) => Json(json!({ "name": p.name, "role": p.role })).into_response(),
        Err(r) => r.into_response(),
    }
}

/// What `POST /api/ack` takes.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AckRequest {
    pub robot: String,
    pub track_id: u32,
    /// One kind of alert; absent: every latched alert of the diver.
    #[serde(default)]
    pub kind: Option<AlertKind>,
}

/// A supervisor acknowledges a diver's alerts: the `AlertAck` goes to the robot over Zenoh
/// (its monitor answers with `acknowledged` alerts, which clear the dashboards' banners) and
/// is recorded with the supervisor's name.
async fn ack(State(state): State<Arc<AppState>>, headers: HeaderMap, body: Body) -> Response {
    // The token first, before a byte of the body is read (issue 14: a stranger could hold a
    // connection open by announcing a body and sending it slowly); a request without one also
    // learns nothing about the body it should send.
    let who = match state.require(&headers, Role::Supervisor) {
        Ok(p) => p,
        Err(r) => return r.into_response(),
    };
    let body = match axum::body::to_bytes(body, MAX_BODY).await {
        Ok(b) => b,
        Err(_) => {
            return (StatusCode::PAYLOAD_TOO_LARGE, Json(json!({ "error": format!("the body must be at most {MAX_BODY} bytes, and complete") })))
                .into_response();
        }
    };
    let req: AckRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => return bad_request(format!("body must be {{\"robot\": .., \"track_id\": .., \"kind\": optional}}: {e}")),
    };
    let (known, capture_ns, alert_ids) = match state.hub.lock() {
        Ok(h) => (h.knows_robot(&req.robot), h.newest_capture_ns(&req.robot), h.latched_alerts(&req.robot, req.track_id)),
        Err(_) => return StatusCode::INTERNAL_SERVER_ERROR.into_response(),
    };
    if !known {
        return (StatusCode::NOT_FOUND, Json(json!({ "error": format!("no robot `{}` has been heard from", req.robot) }))).into_response();
    }
    let mut record =
        AckRecord { robot: req.robot.clone(), track_id: req.track_id, kind: req.kind, by: who.name.clone(), at_ms: now_ms(), alert_ids, confirmed_ms: None };
    // Recorded before it is published, so the log knows the request when the robot's
    // confirmation arrives. A failure to record does not hold the acknowledgement back: the
    // person at the screen must be able to silence an alarm they have seen.
    let (answer, recorded) = tokio::sync::oneshot::channel();
    let recorded = match state.log_tx.send(crate::LogItem::Ack(record.clone(), answer)) {
        Ok(()) => recorded.await.unwrap_or_else(|_| Err("the alert log stopped".to_string())),
        Err(_) => Err("the alert log stopped".to_string()),
    };
    if let Ok(Some(ids)) = &recorded {
        record.alert_ids = ids.clone();
    }
    let mut msg = AlertAck {
        // Stamped on the robot's own clock (its newest capture time), which its monitor runs on
        // and judges the signed issue time against.
        header: state.node.header(&req.robot, capture_ns.unwrap_or(0)),
        track_id: req.track_id,
        kind: req.kind,
        by: who.name.clone(),
        signature: None,
    };
    let signed = match state.ack_keys.get(&req.robot) {
        Some(key) => {
            diverwatch_node::ack_auth::sign(key, &mut msg);
            true
        }
        None => {
            state.metrics.acks_unsigned.inc();
            false
        }
    };
    let key = KeyExpr::new(req.robot.clone(), Topic::Ack);
    if let Err(e) = state.node.publish(&key, &msg).await {
        return (StatusCode::BAD_GATEWAY, Json(json!({ "error": e.to_string() }))).into_response();
    }
    state.metrics.acks.inc();
    match recorded {
        Ok(_) => (StatusCode::ACCEPTED, Json(json!({ "ack": record, "published_on": key.to_string(), "signed": signed }))).into_response(),
        Err(e) => (
            StatusCode::INTERNAL_SERVER_ERROR,
            Json(json!({ "error": format!("the acknowledgement was sent to the robot but could not be recorded: {e}"), "ack": record, "signed": signed })),
        )
            .into_response(),
    }
}

/// Drops with the stream: counts connected browsers.
struct ClientGuard(Arc<AppState>);

impl Drop for ClientGuard {
    fn drop(&mut self) {
        self.0.metrics.clients.dec();
    }
}

/// `GET /api/events`: every event as it arrives. A browser that falls more than
/// [`crate::CHANNEL_CAPACITY`] events behind gets a `lagged` event and re-reads the snapshot.
async fn events(State(state): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    if let Err(r) = state.may_view(&headers) {
        return r.into_response();
    }
    let rx = state.tx.subscribe();
    let closing = state.closing.subscribe();
    state.metrics.clients.inc();
    let guard = ClientGuard(state);
    let mut keepalive = tokio::time::interval(KEEPALIVE);
    keepalive.reset();
    let hello = Bytes::from_static(b"retry: 2000\nevent: hello\ndata: {}\n\n");
    let stream = futures_util::stream::unfold((rx, closing, keepalive, guard, Some(hello)), |(mut rx, mut closing, mut ka, guard, first)| async move {
        if let Some(h) = first {
            return Some((Ok::<Bytes, std::convert::Infallible>(h), (rx, closing, ka, guard, None)));
        }
        if *closing.borrow() {
            return None;
        }
        let out = tokio::select! {
            m = rx.recv() => match m {
                Ok(b) => b,
                Err(RecvError::Lagged(n)) => {
                    guard.0.metrics.lagged.inc_by(n);
                    Bytes::from(format!("event: lagged\ndata: {{\"skipped\":{n}}}\n\n"))
                }
                Err(RecvError::Closed) => return None,
            },
            _ = ka.tick() => Bytes::from_static(b": keep-alive\n\n"),
            _ = closing.changed() => return None,
        };
        Some((Ok(out), (rx, closing, ka, guard, None)))
    });
    Response::builder()
        .header(header::CONTENT_TYPE, "text/event-stream")
        .header("x-accel-buffering", "no")
        .body(Body::from_stream(stream))
        .unwrap_or_else(|_| StatusCode::INTERNAL_SERVER_ERROR.into_response())
}
