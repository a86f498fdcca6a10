//! The HTTP routes (axum): the UI's static files, `/ws`, health, statistics and exports.
//!
//! - `/` and every other path: `web/` through tower-http's `ServeDir` (`no-cache`, so an edited
//!   UI shows on reload; hidden files and `..` are not served);
//! - `/ws`: a dashboard session ([`crate::ws`]);
//! - `/api/health`: `ok`;
//! - `/api/stats`: session and tick counters (JSON);
//! - `/api/sessions/{id}/export.jsonl` | `export.rrd`: a live session's episode so far.
//!
//! `/ws` and `/api/*` sit behind the Host / Origin check, and all but `/api/health` behind the
//! token ([`crate::guard`]). Every request is traced (`tower_http::trace`, at debug level).

use crate::error::ApiError;
use crate::guard::{host_guard, require_token};
use crate::protocol::ServerMessage;
use crate::rerun_log::episode_rrd;
use crate::server::AppState;
use crate::ws::ws_handler;
use axum::extract::{Path as UrlPath, Request, State};
use axum::http::{header, HeaderValue};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tower_http::services::ServeDir;
use tower_http::set_header::SetResponseHeaderLayer;
use tower_http::trace::TraceLayer;

/// The routes.
pub fn app(state: Arc<AppState>) -> Router {
    let with_token = Router::new()
        .route("/ws", get(ws_handler))
        .route("/api/stats", get(stats_handler))
        .route("/api/sessions/{id}/{file}", get(export_handler))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    let guarded = Router::new()
        .merge(with_token)
        .route("/api/health", get(|| async { "ok" }))
        .route_layer(middleware::from_fn_with_state(state.clone(), host_guard));
    let web = Router::new()
        .fallback_service(ServeDir::new(&state.config.web_dir))
        .layer(middleware::from_fn(hide_dotfiles))
        .layer(SetResponseHeaderLayer::overriding(
            header::CACHE_CONTROL,
            HeaderValue::from_static("no-cache"),
        ));
    Router::new()
        .merge(guarded)
        .fallback_service(web)
        // Spans name the method and path only: the query holds the access token.
        .layer(TraceLayer::new_for_http().make_span_with(|req: &Request| {
            tracing::info_span!("request", method = %req.method(), path = %req.uri().path())
        }))
        .with_state(state)
}

/// 404 for a path with a hidden segment (`.git`, `.env`, also percent-encoded), which `ServeDir`
/// would serve.
async fn hide_dotfiles(req: Request, next: Next) -> Response {
    let hidden = req.uri().path().split('/').any(|part| {
        part.starts_with('.') || part.get(..3).is_some_and(|p| p.eq_ignore_ascii_case("%2e"))
    });
    if hidden {
        ApiError::NotFound("not found".into()).into_response()
    } else {
        next.run(req).await
    }
}

async fn stats_handler(State(state): State<Arc<AppState>>) -> Json<serde_json::Value> {
    let s = &state.stats;
    Json(serde_json::json!({
        "sessions": state.sessions.lock().expect("sessions lock").len(),
        "slots_in_use": state.config.max_sessions - state.slots.available_permits(),
        "sessions_opened": s.sessions_opened.load(Ordering::Relaxed),
        "ticks": s.ticks.load(Ordering::Relaxed),
        "tick_nanos": s.tick_nanos.load(Ordering::Relaxed),
        "dropped": s.dropped.load(Ordering::Relaxed),
        "rerun_capped": state.rerun.as_ref().is_some_and(|r| r.capped()),
    }))
}

/// One export of a live session.
struct Export {
    bytes: Vec<u8>,
    mime: &'static str,
    name: String,
}

async fn export_handler(
    State(state): State<Arc<AppState>>,
    UrlPath((id, file)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    let session = state
        .sessions
        .lock()
        .expect("sessions lock")
        .get(&id)
        .cloned()
        .ok_or_else(|| ApiError::NotFound("no such session".into()))?;
    let export = tokio::task::spawn_blocking(move || -> Result<Export, ApiError> {
        // A copy of the episode so far, taken under the session's lock and encoded after it is
        // released, so that the session goes on stepping while a long episode is encoded.
        let (seed, info, history) = {
            let s = session.lock().expect("session lock");
            (s.seed(), s.episode_info(), s.history())
        };
        match file.as_str() {
            "export.jsonl" => {
                let mut out = String::new();
                for f in &history {
                    let m = ServerMessage::Frame(Box::new(f.clone()));
                    out.push_str(&serde_json::to_string(&m).expect("frames serialise"));
                    out.push('\n');
                }
                Ok(Export {
                    bytes: out.into_bytes(),
                    mime: "application/x-ndjson",
                    name: format!("episode-{seed}.jsonl"),
                })
            }
            "export.rrd" => {
                let ServerMessage::Episode(info) = info else {
                    unreachable!("an episode message")
                };
                let actions: Vec<String> = intervene_sim::Action::ALL
                    .iter()
                    .map(|a| a.name().to_string())
                    .collect();
                let bytes = episode_rrd(&info, &history, &actions)
                    .map_err(|e| ApiError::Internal(format!("encoding the .rrd: {e:#}")))?;
                Ok(Export {
                    bytes,
                    mime: "application/octet-stream",
                    name: format!("episode-{seed}.rrd"),
                })
            }
            _ => Err(ApiError::BadRequest(format!(
                "unknown export `{file}` (export.jsonl or export.rrd)"
            ))),
        }
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok((
        [
            (header::CONTENT_TYPE, export.mime.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{}\"", export.name),
            ),
        ],
        export.bytes,
    )
        .into_response())
}
