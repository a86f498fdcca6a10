//! The HTTP side's one error type: every refusal of a route is an [`ApiError`], which answers
//! with its status code and a short plain-text reason.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

/// Why an HTTP request was refused.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No token, or the wrong one (401).
    #[error("missing or wrong token")]
    Unauthorized,
    /// The `Host` or `Origin` does not name this server (403); the text says which.
    #[error("{0}")]
    Forbidden(&'static str),
    /// No such session, export or file (404).
    #[error("{0}")]
    NotFound(String),
    /// A request that cannot be answered as asked (400).
    #[error("{0}")]
    BadRequest(String),
    /// Every session slot is taken (503).
    #[error("too many sessions; try again later")]
    Busy,
    /// The server failed (500).
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    /// The status code it answers with.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Busy => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(why) = &self {
            tracing::error!("{why}");
        }
        (self.status(), self.to_string()).into_response()
    }
}
