//! A WebSocket client that speaks the dashboard protocol as JSON values, and a bare HTTP client:
//! shared by the integration tests and the load benchmark (each includes this file with
//! `#[path]`; it is not part of the library).

#![allow(dead_code)]

use anyhow::{anyhow, bail, Context, Result};
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use std::time::Duration;
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

/// A connected session.
pub struct Client {
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
}

impl Client {
    /// Connects to `url` (such as `ws://127.0.0.1:8080/ws`).
    pub async fn connect(url: &str) -> Result<Self> {
        let (ws, _) = tokio_tungstenite::connect_async(url)
            .await
            .with_context(|| format!("connecting to {url}"))?;
        Ok(Self { ws })
    }

    /// Connects with an `Origin` header, as a browser would.
    pub async fn connect_with_origin(url: &str, origin: &str) -> Result<Self> {
        let mut req = url.into_client_request()?;
        req.headers_mut().insert("origin", origin.parse()?);
        let (ws, _) = tokio_tungstenite::connect_async(req)
            .await
            .with_context(|| format!("connecting to {url}"))?;
        Ok(Self { ws })
    }

    /// Sends a message.
    pub async fn send(&mut self, msg: &Value) -> Result<()> {
        self.send_text(&msg.to_string()).await
    }

    /// Sends raw text (for malformed-message tests).
    pub async fn send_text(&mut self, text: &str) -> Result<()> {
        self.ws
            .send(Message::Text(text.into()))
            .await
            .context("sending")
    }

    /// Sends a binary message (not part of the protocol).
    pub async fn send_binary(&mut self, data: Vec<u8>) -> Result<()> {
        self.ws
            .send(Message::Binary(data.into()))
            .await
            .context("sending")
    }

    /// The next protocol message, within `timeout`.
    pub async fn recv(&mut self, timeout: Duration) -> Result<Value> {
        // One deadline for the whole call: pings (skipped here) do not extend it.
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let next = tokio::time::timeout_at(deadline, self.ws.next())
                .await
                .map_err(|_| anyhow!("no message within {timeout:?}"))?;
            match next {
                Some(Ok(Message::Text(t))) => {
                    return serde_json::from_str(t.as_str()).context("the server sent invalid JSON")
                }
                Some(Ok(Message::Close(_))) | None => bail!("the server closed the connection"),
                Some(Ok(_)) => continue,
                Some(Err(e)) => bail!("receiving: {e}"),
            }
        }
    }

    /// Receives until a message satisfies `pred`, within `timeout` overall.
    pub async fn recv_until(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&Value) -> bool,
    ) -> Result<Value> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            if left.is_zero() {
                bail!("no matching message within {timeout:?}");
            }
            let m = self.recv(left).await?;
            if pred(&m) {
                return Ok(m);
            }
        }
    }

    /// Receives until a message of `kind` arrives.
    pub async fn recv_type(&mut self, kind: &str, timeout: Duration) -> Result<Value> {
        self.recv_until(timeout, |m| m["type"] == kind).await
    }

    /// Sends a text frame whose payload is not UTF-8 (not possible through [`Client::send_text`]).
    pub async fn send_invalid_utf8(&mut self) -> Result<()> {
        use tokio_tungstenite::tungstenite::protocol::frame::coding::{Data, OpCode};
        use tokio_tungstenite::tungstenite::protocol::frame::Frame;
        let frame = Frame::message(vec![b'{', 0xff, 0xfe, b'}'], OpCode::Data(Data::Text), true);
        self.ws.send(Message::Frame(frame)).await.context("sending")
    }

    /// Reads, skipping messages, until the server closes the connection within `timeout`: the
    /// close code it sent, or `None` when the connection ended without a close frame.
    pub async fn recv_close(&mut self, timeout: Duration) -> Result<Option<u16>> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            match tokio::time::timeout_at(deadline, self.ws.next()).await {
                Err(_) => bail!("the server did not close the connection within {timeout:?}"),
                Ok(Some(Ok(Message::Close(frame)))) => return Ok(frame.map(|f| f.code.into())),
                Ok(Some(Ok(_))) => continue,
                Ok(Some(Err(_)) | None) => return Ok(None),
            }
        }
    }

    /// Closes the connection.
    pub async fn close(mut self) {
        let _ = self.ws.close(None).await;
    }
}

/// A minimal HTTP/1.1 GET on loopback: the status line with the headers, and the body (chunked
/// bodies decoded). For tests of the dashboard's HTTP routes without an HTTP client crate.
pub async fn http_get(addr: std::net::SocketAddr, path: &str) -> Result<(String, Vec<u8>)> {
    http_request(addr, path, &[("Host", &addr.to_string())]).await
}

/// A minimal HTTP/1.1 GET on loopback with exactly these headers (give `Host` yourself, or leave
/// it out to send none): the status line with the headers, and the body. A `101 Switching
/// Protocols` answer (to a WebSocket upgrade) returns at once with an empty body; anything else
/// reads the body to its `Content-Length` or to the end. Gives up after 20 s.
pub async fn http_request(
    addr: std::net::SocketAddr,
    path: &str,
    headers: &[(&str, &str)],
) -> Result<(String, Vec<u8>)> {
    tokio::time::timeout(Duration::from_secs(20), request(addr, path, headers))
        .await
        .map_err(|_| anyhow!("no answer from {addr} within 20 s"))?
}

async fn request(
    addr: std::net::SocketAddr,
    path: &str,
    headers: &[(&str, &str)],
) -> Result<(String, Vec<u8>)> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut stream = TcpStream::connect(addr)
        .await
        .with_context(|| format!("connecting to {addr}"))?;
    let mut text = format!("GET {path} HTTP/1.1\r\n");
    for (k, v) in headers {
        text.push_str(&format!("{k}: {v}\r\n"));
    }
    if !headers
        .iter()
        .any(|(k, _)| k.eq_ignore_ascii_case("connection"))
    {
        text.push_str("Connection: close\r\n");
    }
    text.push_str("\r\n");
    stream.write_all(text.as_bytes()).await?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    let split = loop {
        if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break p;
        }
        let n = stream.read(&mut chunk).await?;
        if n == 0 {
            bail!("the connection closed before the end of the headers");
        }
        buf.extend_from_slice(&chunk[..n]);
    };
    let head = String::from_utf8_lossy(&buf[..split]).into_owned();
    if head.starts_with("HTTP/1.1 101") {
        return Ok((head, Vec::new()));
    }
    let mut body = buf[split + 4..].to_vec();
    let lower = head.to_ascii_lowercase();
    let length = lower
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .and_then(|v| v.trim().parse::<usize>().ok());
    match length {
        Some(n) => {
            while body.len() < n {
                let got = stream.read(&mut chunk).await?;
                if got == 0 {
                    break;
                }
                body.extend_from_slice(&chunk[..got]);
            }
        }
        None => {
            stream.read_to_end(&mut body).await?;
        }
    }
    let body = if lower.contains("transfer-encoding: chunked") {
        dechunk(&body)?
    } else {
        body
    };
    Ok((head, body))
}

fn dechunk(mut b: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    while let Some(eol) = b.windows(2).position(|w| w == b"\r\n") {
        let size = usize::from_str_radix(std::str::from_utf8(&b[..eol])?.trim(), 16)?;
        if size == 0 {
            break;
        }
        out.extend_from_slice(
            b.get(eol + 2..eol + 2 + size)
                .ok_or_else(|| anyhow!("truncated chunk"))?,
        );
        b = b.get(eol + 4 + size..).unwrap_or(&[]);
    }
    Ok(out)
}
