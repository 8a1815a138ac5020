//! HTTP: the viewer page at `/`, the WebSocket pose stream at `/ws`, the
//! hello message at `/hello` and the bus counters at `/stats`.
//!
//! A WebSocket client gets `hello`, then the newest pose (if there is one),
//! then every pose as it is published; `/ws?voxels=1` adds a `voxels`
//! message before each pose (what the viewer asks for). Each client has its
//! own task and subscription: a client that stops reading blocks only its
//! own task, and the bus skips it forward.

use super::PoseBus;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use std::sync::Arc;
use std::sync::atomic::Ordering;

const INDEX_HTML: &str = include_str!("viewer/index.html");
const VIEWER_JS: &str = include_str!("viewer/viewer.js");

pub fn router(bus: Arc<PoseBus>) -> axum::Router {
    axum::Router::new()
        .route(
            "/",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
                    INDEX_HTML,
                )
            }),
        )
        .route(
            "/viewer.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    VIEWER_JS,
                )
            }),
        )
        .route("/hello", get(hello))
        .route("/stats", get(stats))
        .route("/ws", get(ws))
        .with_state(bus)
}

async fn hello(State(bus): State<Arc<PoseBus>>) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        bus.hello_json().to_string(),
    )
        .into_response()
}

async fn stats(State(bus): State<Arc<PoseBus>>) -> Response {
    axum::Json(bus.snapshot()).into_response()
}

#[derive(serde::Deserialize)]
struct WsQuery {
    #[serde(default)]
    voxels: Option<u8>,
}

async fn ws(
    State(bus): State<Arc<PoseBus>>,
    Query(q): Query<WsQuery>,
    up: WebSocketUpgrade,
) -> Response {
    let voxels = q.voxels.unwrap_or(0) != 0;
    up.on_upgrade(move |socket| client(socket, bus, voxels))
}

async fn client(mut socket: WebSocket, bus: Arc<PoseBus>, voxels: bool) {
    let n = bus
        .stats
        .websocket_clients_total
        .fetch_add(1, Ordering::Relaxed)
        + 1;
    // Subscribe before sending anything so no pose falls between `latest` and the stream.
    let mut sub = bus.subscribe(format!("websocket client {n}"));
    bus.stats.websocket_clients.fetch_add(1, Ordering::Relaxed);
    let mut last_sent = None;
    let ok = async {
        socket.send(Message::text(bus.hello_json())).await.ok()?;
        if let Some(p) = bus.latest() {
            send(&mut socket, &p, voxels).await?;
            last_sent = Some(p.pose.pulse);
        }
        loop {
            tokio::select! {
                p = sub.next() => {
                    let Some(p) = p else { break };
                    if last_sent.is_some_and(|l| p.pose.pulse <= l) {
                        continue;
                    }
                    send(&mut socket, &p, voxels).await?;
                    last_sent = Some(p.pose.pulse);
                }
                m = socket.recv() => match m {
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return Some(()),
                    Some(Ok(_)) => {}
                },
            }
        }
        // The publisher finished: say so.
        socket.send(Message::Close(None)).await.ok()
    }
    .await;
    let _ = ok;
    bus.stats.websocket_clients.fetch_sub(1, Ordering::Relaxed);
}

async fn send(socket: &mut WebSocket, p: &super::Published, voxels: bool) -> Option<()> {
    if voxels && let Some(v) = &p.voxels_json {
        socket.send(Message::text(v.as_str())).await.ok()?;
    }
    socket.send(Message::text(p.json.as_str())).await.ok()
}

/// Binds `addr` and serves `router` until `shutdown` resolves; returns the bound address.
pub async fn serve(
    addr: std::net::SocketAddr,
    router: axum::Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<(
    std::net::SocketAddr,
    tokio::task::JoinHandle<std::io::Result<()>>,
)> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    let task = tokio::spawn(async move {
        axum::serve(listener, router)
            .with_graceful_shutdown(shutdown)
            .await
    });
    Ok((local, task))
}
