//! A WebSocket client that speaks the dashboard protocol as JSON values: used by the integration
//! tests and the load benchmark, and usable from scripts.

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
        loop {
            let next = tokio::time::timeout(timeout, self.ws.next())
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

    /// Closes the connection.
    pub async fn close(mut self) {
        let _ = self.ws.close(None).await;
    }
}

/// A minimal HTTP/1.1 GET on loopback: the status line with the headers, and the body (chunked
/// bodies decoded). For tests of the dashboard's HTTP routes without an HTTP client crate.
pub async fn http_get(addr: std::net::SocketAddr, path: &str) -> Result<(String, Vec<u8>)> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut stream = TcpStream::connect(addr)
        .await
        .with_context(|| format!("connecting to {addr}"))?;
    stream
        .write_all(
            format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
        )
        .await?;
    let mut buf = Vec::new();
    stream.read_to_end(&mut buf).await?;
    let split = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| anyhow!("no end of headers"))?;
    let head = String::from_utf8_lossy(&buf[..split]).into_owned();
    let body = buf[split + 4..].to_vec();
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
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
