//! Who may talk to the server: the `Host` / `Origin` check against DNS rebinding and cross-site
//! WebSockets, and the access token, both as axum middleware on `/ws` and `/api/*`.
//!
//! `/ws` and `/api/*` answer only requests whose `Host` names this server: a loopback name
//! (`localhost`, `127.0.0.1`, `[::1]`), the bound address (any IP literal when bound to all
//! interfaces: a rebinding page always has a DNS name), or a name given with `allowed_hosts`
//! (`--allow-host`). An `Origin` header, where a browser sends one, must be an `allowed_origins`
//! entry or be http(s) and name the same host and port as `Host` (non-browser clients send none).
//! Anything else gets 403. With a token configured, `/ws` and `/api/*` (but `/api/health`) need
//! `?token=`, compared in constant time; a missing or wrong one gets 401.

use crate::config::ServerConfig;
use crate::error::ApiError;
use crate::server::AppState;
use axum::extract::{Query, Request, State};
use axum::http::{header, HeaderMap, Uri};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Arc;

/// Refuses, with 403 and a short text, a request whose `Host` or `Origin` does not name this
/// server (DNS rebinding, cross-site WebSockets, extensions).
pub async fn host_guard(State(state): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    match check_host_and_origin(&state.config, req.headers(), req.uri()) {
        Ok(()) => next.run(req).await,
        Err(why) => ApiError::Forbidden(why).into_response(),
    }
}

/// Refuses, with 401, a request without the configured token (`?token=`); lets everything through
/// when there is none.
pub async fn require_token(
    State(state): State<Arc<AppState>>,
    Query(query): Query<HashMap<String, String>>,
    req: Request,
    next: Next,
) -> Response {
    if token_ok(&state.config, &query) {
        next.run(req).await
    } else {
        ApiError::Unauthorized.into_response()
    }
}

/// The host part of an authority (`name`, `name:port`, `[v6]`, `[v6]:port`), lower-cased, with
/// IPv6 literals in brackets; `None` when it is not an authority.
pub(crate) fn host_name(authority: &str) -> Option<String> {
    if authority.is_empty()
        || authority
            .chars()
            .any(|c| c.is_whitespace() || c.is_control() || "/\\@?#".contains(c))
    {
        return None;
    }
    let (name, port) = if authority.starts_with('[') {
        let end = authority.find(']')?;
        let rest = &authority[end + 1..];
        match rest.strip_prefix(':') {
            Some(p) => (&authority[..=end], Some(p)),
            None if rest.is_empty() => (&authority[..=end], None),
            None => return None,
        }
    } else {
        match authority.split_once(':') {
            Some((n, p)) => (n, Some(p)),
            None => (authority, None),
        }
    };
    if name.is_empty() || port.is_some_and(|p| p.parse::<u16>().is_err()) {
        return None;
    }
    Some(name.to_ascii_lowercase())
}

/// Whether `name` (from [`host_name`]) is this server: a loopback name, the bound address (any IP
/// literal when bound to all interfaces), or an allowed host.
fn host_allowed(config: &ServerConfig, name: &str) -> bool {
    if ["localhost", "127.0.0.1", "[::1]"].contains(&name)
        || config
            .allowed_hosts
            .iter()
            .any(|h| h.eq_ignore_ascii_case(name))
    {
        return true;
    }
    let literal = name
        .strip_prefix('[')
        .and_then(|n| n.strip_suffix(']'))
        .map_or_else(
            || name.parse::<std::net::Ipv4Addr>().ok().map(IpAddr::V4),
            |v6| v6.parse::<std::net::Ipv6Addr>().ok().map(IpAddr::V6),
        );
    let bound = config.addr.ip();
    literal.is_some_and(|ip| ip == bound || bound.is_unspecified())
}

fn check_host_and_origin(
    config: &ServerConfig,
    headers: &HeaderMap,
    uri: &Uri,
) -> std::result::Result<(), &'static str> {
    let host = match headers.get(header::HOST) {
        Some(h) => h.to_str().ok(),
        None => uri.authority().map(|a| a.as_str()),
    }
    .unwrap_or("");
    if !host_name(host).is_some_and(|n| host_allowed(config, &n)) {
        return Err("forbidden: the Host header does not name this server (pass --allow-host NAME to add one)\n");
    }
    let Some(origin) = headers.get(header::ORIGIN) else {
        return Ok(());
    };
    let origin = origin.to_str().unwrap_or("");
    if config
        .allowed_origins
        .iter()
        .any(|a| a.eq_ignore_ascii_case(origin))
    {
        return Ok(());
    }
    let same_origin = origin.split_once("://").is_some_and(|(scheme, authority)| {
        (scheme.eq_ignore_ascii_case("http") || scheme.eq_ignore_ascii_case("https"))
            && host_name(authority).is_some_and(|n| host_allowed(config, &n))
            && authority.eq_ignore_ascii_case(host)
    });
    if same_origin {
        Ok(())
    } else {
        Err("forbidden: the Origin is not this server's own (pass --allow-origin to add one)\n")
    }
}

fn token_ok(config: &ServerConfig, query: &HashMap<String, String>) -> bool {
    match &config.token {
        None => true,
        Some(t) => query.get("token").is_some_and(|q| {
            q.len() == t.len()
                && q.bytes()
                    .zip(t.bytes())
                    .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                    == 0
        }),
    }
}
