//! A minimal HTTP/1.1 client for loopback: what the tests and benches ask the dashboard
//! (no TLS, no redirects, one request per connection).

use std::time::Duration;

/// One HTTP/1.1 GET on loopback: the status line and the body (read up to its
/// Content-Length, or until the server closes; each read under a timeout).
pub async fn http_get(port: u16, path: &str) -> Option<(String, String)> {
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port)).await.ok()?;
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n");
    tokio::io::AsyncWriteExt::write_all(&mut s, req.as_bytes()).await.ok()?;
    let mut buf = Vec::new();
    loop {
        let mut chunk = [0u8; 65536];
        let n = match tokio::time::timeout(Duration::from_secs(5), tokio::io::AsyncReadExt::read(&mut s, &mut chunk))
            .await
        {
            Ok(Ok(n)) => n,
            _ => 0,
        };
        buf.extend_from_slice(&chunk[..n]);
        let text = String::from_utf8_lossy(&buf).to_string();
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let len = head.lines().find_map(|l| {
                let (k, v) = l.split_once(':')?;
                k.eq_ignore_ascii_case("content-length").then(|| v.trim().parse::<usize>().ok()).flatten()
            });
            if n == 0 || len.is_some_and(|len| body.len() >= len) {
                return Some((head.lines().next().unwrap_or("").to_string(), body.to_string()));
            }
        } else if n == 0 {
            return None;
        }
    }
}
