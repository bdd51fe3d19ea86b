//! The HTTP / WebSocket front of the navigation server (axum on tokio): routes, the bearer
//! token, the body limit, JSON errors for every failure, and graceful shutdown. Handlers
//! decode frames on tokio's blocking pool and hand everything else to the model thread
//! ([`crate::engine`]) over a channel; no route touches the filesystem.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use adanav::Agent;
use adanav::NavModel;
use adanav_model::RgbFrame;
use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{DefaultBodyLimit, FromRequest, Multipart, Path, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use tokio::sync::oneshot;

use crate::engine::{Command, Engine, EngineConfig};
use crate::error::{ApiError, Result, ServeError};
use crate::frame::decode_frame;
use crate::metrics::Metrics;
use crate::protocol::{
    CreateSession, EvalVlnReply, EvalVlnRequest, ServerInfo, SessionCreated, SessionSettings,
    SimSettings, StepReply, WsReply,
};

/// Settings of the server.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Address to bind (default 127.0.0.1:8080: loopback only).
    pub listen: SocketAddr,
    /// The bearer token every request but `/healthz` must carry, if any.
    pub api_key: Option<String>,
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// The model thread's settings.
    pub engine: EngineConfig,
    /// What `/v1/info` tells clients about the simulator settings of the model.
    pub sim: SimSettings,
    /// Text of the trigger for `/v1/info`.
    pub trigger: String,
}

/// Default body limit: a few MB, room for a large JPEG.
pub const DEFAULT_MAX_BODY: usize = 4 << 20;

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::BAD_REQUEST);
        (status, axum::Json(self.body())).into_response()
    }
}

#[derive(Clone)]
struct AppState {
    tx: Sender<Command>,
    metrics: Arc<Metrics>,
    info: Arc<ServerInfo>,
    api_key: Option<Arc<str>>,
    /// `/eval_vln` robots (StreamVLN's server has one): robot key -> session id.
    vln: Arc<Mutex<HashMap<String, String>>>,
    /// Turns true at shutdown: WebSocket connections (which graceful shutdown does not
    /// wait for) close after their current frame.
    stopping: tokio::sync::watch::Receiver<bool>,
    /// The body limit, also the largest WebSocket message.
    max_body: usize,
}

impl AppState {
    async fn ask<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<std::result::Result<T, ApiError>>) -> Command,
    ) -> std::result::Result<T, ApiError> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(make(tx)).map_err(|_| stopped())?;
        rx.await.map_err(|_| stopped())?
    }
}

fn stopped() -> ApiError {
    ApiError::new(503, "shutting_down", "the model thread has stopped")
}

/// A running server: its address, a handle to shut it down, its counters.
pub struct Server {
    /// The bound address (the real port when the config asked for port 0).
    pub addr: SocketAddr,
    /// The counters.
    pub metrics: Arc<Metrics>,
    shutdown: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
    engine: std::thread::JoinHandle<()>,
}

impl Server {
    /// Stops accepting connections, lets in-flight requests finish, then stops the model
    /// thread once it has answered them.
    pub async fn shutdown(mut self) -> Result<()> {
        if let Some(s) = self.shutdown.take() {
            let _ = s.send(());
        }
        self.wait().await
    }

    /// Waits until the server stops (after [`Server::shutdown`], or `signal` in
    /// [`start`]).
    pub async fn wait(self) -> Result<()> {
        let addr = self.addr.to_string();
        let served = self.task.await.map_err(|e| ServeError::Io {
            addr: addr.clone(),
            source: std::io::Error::other(e.to_string()),
        })?;
        served.map_err(|source| ServeError::Io {
            addr: addr.clone(),
            source,
        })?;
        // Every sender is gone with the router: the model thread ends after its last round.
        tokio::task::spawn_blocking(move || self.engine.join())
            .await
            .ok()
            .and_then(|r| r.ok())
            .ok_or_else(|| ServeError::Io {
                addr,
                source: std::io::Error::other("the model thread panicked"),
            })
    }
}

/// Binds `cfg.listen` and serves `model` with `agent` on the current tokio
/// runtime until [`Server::shutdown`] or until `signal` completes.
pub async fn start<M>(
    model: M,
    agent: Agent,
    cfg: ServeConfig,
    signal: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<Server>
where
    M: NavModel<Obs = RgbFrame> + Send + 'static,
{
    agent.check()?;
    if cfg.engine.max_sessions == 0 {
        return Err(ServeError::Config {
            field: "max_sessions",
            problem: "must be at least 1".into(),
        });
    }
    let listener = tokio::net::TcpListener::bind(cfg.listen)
        .await
        .map_err(|source| ServeError::Io {
            addr: cfg.listen.to_string(),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| ServeError::Io {
        addr: cfg.listen.to_string(),
        source,
    })?;
    let metrics = Arc::new(Metrics::default());
    let info = ServerInfo {
        frame_width: cfg.engine.frame_width,
        frame_height: cfg.engine.frame_height,
        sim: cfg.sim,
        max_steps: agent.cfg.max_steps,
        seed: agent.seed,
        trigger: cfg.trigger.clone(),
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let engine = Engine::new(model, agent, cfg.engine, metrics.clone());
    let engine = std::thread::Builder::new()
        .name("adanav-model".into())
        .spawn(move || engine.run(rx))
        .map_err(|source| ServeError::Io {
            addr: "model thread".into(),
            source,
        })?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let state = AppState {
        stopping: stop_rx,
        max_body: cfg.max_body_bytes,
        tx,
        metrics: metrics.clone(),
        info: Arc::new(info),
        api_key: cfg.api_key.map(Arc::from),
        vln: Arc::new(Mutex::new(HashMap::new())),
    };
    let app = router(state, cfg.max_body_bytes);
    let (stx, srx) = oneshot::channel::<()>();
    let stop = async move {
        tokio::select! {
            _ = srx => {}
            _ = signal => {}
        }
        let _ = stop_tx.send(true);
    };
    let task = tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(stop)
            .await
    });
    Ok(Server {
        addr,
        metrics,
        shutdown: Some(stx),
        task,
        engine,
    })
}

fn router(state: AppState, max_body: usize) -> Router {
    let api = Router::new()
        .route("/v1/info", get(info))
        .route("/v1/sessions", post(create))
        .route("/v1/sessions/{id}", get(get_session).delete(delete_session))
        .route("/v1/sessions/{id}/step", post(step))
        .route("/v1/ws", get(ws))
        .route("/eval_vln", post(eval_vln))
        .route("/metrics", get(metrics))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), auth));
    Router::new()
        .route("/healthz", get(healthz))
        .merge(api)
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(max_body))
        .with_state(state)
}

async fn not_found() -> ApiError {
    ApiError::new(
        404,
        "not_found",
        "no such endpoint (see docs/ROBOTS.md, the native API)",
    )
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        405,
        "method_not_allowed",
        "this endpoint does not take that method",
    )
}

/// Constant-time comparison, so the token cannot be guessed byte by byte from timings.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn auth(State(st): State<AppState>, req: Request, next: Next) -> Response {
    if let Some(key) = &st.api_key {
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .unwrap_or("");
        if !same(given.as_bytes(), key.as_bytes()) {
            st.metrics.error("auth", 401);
            return ApiError::new(
                401,
                "unauthorized",
                "this server needs `Authorization: Bearer <token>`",
            )
            .into_response();
        }
    }
    next.run(req).await
}

async fn healthz(State(st): State<AppState>) -> Response {
    st.metrics.request("healthz");
    axum::Json(serde_json::json!({"status": "ok"})).into_response()
}

async fn metrics(State(st): State<AppState>) -> Response {
    st.metrics.request("metrics");
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        st.metrics.render(),
    )
        .into_response()
}

async fn info(State(st): State<AppState>) -> Response {
    st.metrics.request("info");
    axum::Json((*st.info).clone()).into_response()
}

/// Counts the request and its error, if any.
fn finish<T: serde::Serialize>(
    st: &AppState,
    endpoint: &'static str,
    r: std::result::Result<T, ApiError>,
) -> Response {
    st.metrics.request(endpoint);
    match r {
        Ok(v) => axum::Json(v).into_response(),
        Err(e) => {
            st.metrics.error(endpoint, e.status);
            e.into_response()
        }
    }
}

fn body_error(e: axum::extract::rejection::BytesRejection) -> ApiError {
    let status = e.status().as_u16();
    if status == 413 {
        ApiError::new(
            413,
            "body_too_large",
            "the request body is over the server's limit (--max-body-bytes)",
        )
    } else {
        ApiError::new(
            if (400..500).contains(&status) {
                status
            } else {
                400
            },
            "bad_body",
            e.body_text(),
        )
    }
}

fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> std::result::Result<T, ApiError> {
    serde_json::from_slice(bytes).map_err(|e| {
        ApiError::bad_request(
            "bad_json",
            format!("the body is not the expected JSON: {e}"),
        )
    })
}

async fn create(
    State(st): State<AppState>,
    body: std::result::Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Response {
    let r = async {
        let body = body.map_err(body_error)?;
        let req: CreateSession = parse_json(&body)?;
        st.ask(|tx| Command::Create(req, tx)).await
    }
    .await;
    let created = r.is_ok();
    let mut resp = finish(&st, "create", r);
    if created {
        *resp.status_mut() = StatusCode::CREATED;
    }
    resp
}

fn check_id(id: &str) -> std::result::Result<(), ApiError> {
    if id.len() > 128 {
        return Err(ApiError::unknown_session(id));
    }
    Ok(())
}

async fn get_session(State(st): State<AppState>, Path(id): Path<String>) -> Response {
    let r = async {
        check_id(&id)?;
        st.ask(|tx| Command::Get(id, tx)).await
    }
    .await;
    finish(&st, "get", r)
}

async fn delete_session(State(st): State<AppState>, Path(id): Path<String>) -> Response {
    let r = async {
        check_id(&id)?;
        st.ask(|tx| Command::Delete(id, tx)).await?;
        Ok(serde_json::json!({"deleted": true}))
    }
    .await;
    finish(&st, "delete", r)
}

/// The frame of a step request: the raw body, or the multipart part `image` (or the first
/// part with a file name).
async fn frame_bytes(req: Request) -> std::result::Result<Bytes, ApiError> {
    let multipart = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("multipart/form-data"));
    if !multipart {
        return Bytes::from_request(req, &()).await.map_err(body_error);
    }
    let mut mp = Multipart::from_request(req, &())
        .await
        .map_err(|e| ApiError::bad_request("bad_multipart", e.body_text()))?;
    let mut found = None;
    while let Some(field) = mp.next_field().await.map_err(multipart_error)? {
        let is_image = field.name() == Some("image") || field.file_name().is_some();
        let bytes = field.bytes().await.map_err(multipart_error)?;
        if is_image && found.is_none() {
            found = Some(bytes);
        }
    }
    found.ok_or_else(|| {
        ApiError::bad_request("no_image", "the multipart body has no part named `image`")
    })
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    if e.status().as_u16() == 413 {
        ApiError::new(
            413,
            "body_too_large",
            "the request body is over the server's limit",
        )
    } else {
        ApiError::bad_request("bad_multipart", e.body_text())
    }
}

async fn decode(st: &AppState, bytes: Bytes) -> std::result::Result<RgbFrame, ApiError> {
    let (w, h) = (st.info.frame_width, st.info.frame_height);
    tokio::task::spawn_blocking(move || decode_frame(&bytes, w, h))
        .await
        .map_err(|_| ApiError::bad_request("bad_image", "decoding the frame failed"))?
}

async fn run_step(
    st: &AppState,
    id: String,
    frame: RgbFrame,
    all: bool,
    t0: Instant,
) -> std::result::Result<Vec<StepReply>, ApiError> {
    let mut replies = st
        .ask(|tx| Command::Step {
            id,
            frame,
            all,
            reply: tx,
        })
        .await?;
    let secs = t0.elapsed().as_secs_f64();
    st.metrics.step_latency(secs);
    for r in &mut replies {
        r.latency_ms = secs * 1e3;
    }
    Ok(replies)
}

async fn step(State(st): State<AppState>, Path(id): Path<String>, req: Request) -> Response {
    let t0 = Instant::now();
    let r = async {
        check_id(&id)?;
        let bytes = frame_bytes(req).await?;
        let frame = decode(&st, bytes).await?;
        let mut replies = run_step(&st, id, frame, false, t0).await?;
        replies
            .pop()
            .ok_or_else(|| ApiError::new(500, "internal", "no step reply"))
    }
    .await;
    finish(&st, "step", r)
}

/// StreamVLN's `POST /eval_vln`: multipart `image` (+ an ignored `depth`) and `json`
/// `{reset, instruction}`; replies `{"action": [ints]}`, every primitive of one decision.
async fn eval_vln(State(st): State<AppState>, req: Request) -> Response {
    let t0 = Instant::now();
    let r = async {
        let mut mp = Multipart::from_request(req, &())
            .await
            .map_err(|e| ApiError::bad_request("bad_multipart", e.body_text()))?;
        let (mut image, mut json) = (None, None);
        while let Some(field) = mp.next_field().await.map_err(multipart_error)? {
            let name = field.name().map(str::to_string);
            let bytes = field.bytes().await.map_err(multipart_error)?;
            match name.as_deref() {
                Some("image") => image = Some(bytes),
                Some("json") => json = Some(bytes),
                _ => {}
            }
        }
        let image = image.ok_or_else(|| {
            ApiError::bad_request("no_image", "the multipart body has no part named `image`")
        })?;
        let req: EvalVlnRequest = match json {
            Some(j) => parse_json(&j)?,
            None => EvalVlnRequest::default(),
        };
        let key = req.session.clone().unwrap_or_else(|| "default".into());
        if key.len() > 128 {
            return Err(ApiError::bad_request(
                "bad_json",
                "`session` is longer than 128 bytes",
            ));
        }
        let frame = decode(&st, image).await?;
        let existing = st
            .vln
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&key)
            .cloned();
        let id = match (existing, req.reset) {
            (Some(id), false) => id,
            (old, _) => {
                let instruction = req.instruction.clone().ok_or_else(|| {
                    ApiError::bad_request(
                        "no_instruction",
                        "send {\"reset\": true, \"instruction\": ...} to start an episode",
                    )
                })?;
                if let Some(old) = old {
                    let _ = st.ask(|tx| Command::Delete(old, tx)).await;
                }
                let created: SessionCreated = st
                    .ask(|tx| {
                        Command::Create(
                            CreateSession {
                                instruction,
                                settings: SessionSettings::default(),
                            },
                            tx,
                        )
                    })
                    .await?;
                st.vln
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .insert(key.clone(), created.session_id.clone());
                created.session_id
            }
        };
        let replies = run_step(&st, id, frame, true, t0).await?;
        Ok(EvalVlnReply {
            action: replies.iter().map(|r| r.action).collect(),
        })
    }
    .await;
    finish(&st, "eval_vln", r)
}

/// `GET /v1/ws`: one session per connection. A text message `{instruction, settings}`
/// starts (or restarts) the session; each binary message is a frame and gets a step reply;
/// errors come back as `{"error": ...}` and the connection stays open.
async fn ws(
    State(st): State<AppState>,
    upgrade: std::result::Result<
        WebSocketUpgrade,
        axum::extract::ws::rejection::WebSocketUpgradeRejection,
    >,
) -> Response {
    st.metrics.request("ws");
    let upgrade = match upgrade {
        Ok(u) => u,
        Err(e) => {
            let status = e.status().as_u16();
            st.metrics.error("ws", status);
            return ApiError::new(
                if (400..500).contains(&status) {
                    status
                } else {
                    400
                },
                "not_a_websocket",
                format!("GET /v1/ws needs a WebSocket upgrade: {}", e.body_text()),
            )
            .into_response();
        }
    };
    let max = st.max_body;
    upgrade
        .max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| serve_ws(st, socket))
}

async fn serve_ws(st: AppState, mut socket: WebSocket) {
    let mut session: Option<String> = None;
    let mut stopping = st.stopping.clone();
    loop {
        let msg = tokio::select! {
            m = socket.recv() => m,
            _ = stopping.wait_for(|s| *s) => None,
        };
        let Some(Ok(msg)) = msg else { break };
        let t0 = Instant::now();
        let reply: std::result::Result<WsReply, ApiError> = match msg {
            Message::Text(text) => {
                async {
                    let req: CreateSession = parse_json(text.as_bytes())?;
                    if let Some(old) = session.take() {
                        let _ = st.ask(|tx| Command::Delete(old, tx)).await;
                    }
                    let created = st.ask(|tx| Command::Create(req, tx)).await?;
                    session = Some(created.session_id.clone());
                    Ok(WsReply::Created(created))
                }
                .await
            }
            Message::Binary(bytes) => {
                async {
                    let id = session.clone().ok_or_else(|| {
                        ApiError::bad_request(
                            "no_session",
                            "send {\"instruction\": ...} as a text message before the first frame",
                        )
                    })?;
                    let frame = decode(&st, bytes).await?;
                    let mut r = run_step(&st, id, frame, false, t0).await?;
                    r.pop()
                        .map(|r| WsReply::Step(Box::new(r)))
                        .ok_or_else(|| ApiError::new(500, "internal", "no step reply"))
                }
                .await
            }
            Message::Close(_) => break,
            _ => continue,
        };
        let out = match reply {
            Ok(r) => r,
            Err(e) => {
                st.metrics.error("ws", e.status);
                WsReply::Error(e.body())
            }
        };
        let text = serde_json::to_string(&out).unwrap_or_default();
        if socket.send(Message::Text(text.into())).await.is_err() {
            break;
        }
    }
    if let Some(id) = session {
        let _ = st.ask(|tx| Command::Delete(id, tx)).await;
    }
}

/// Waits for Ctrl-C (and SIGTERM on Unix): the shutdown signal of `adanav serve`.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}
