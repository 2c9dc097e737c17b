//! Stage 0: request bodies as they arrive, before tonic assembles messages.
//!
//! tonic keeps a message's bytes until its last one arrives. A client that
//! declares a 16 MiB message, sends 15 MiB and stalls holds 15 MiB for as
//! long as its connection stays open (20 such streams held 300 MB), and
//! HTTP/2 flow control does not help: tonic reads the bytes, so the window
//! reopens. This layer follows the gRPC framing (1 flag byte, a 4-byte
//! length, the message) of every request body: a message still incomplete
//! `server.message_timeout_s` after its first byte ends its call with
//! DEADLINE_EXCEEDED, and the bytes of incomplete messages on one
//! connection are bounded by `server.max_connection_partial_bytes` (the
//! stream that would pass it gets RESOURCE_EXHAUSTED). Hand-written because
//! nothing in tonic or tower does it: tonic's timeout covers whole calls
//! (a stream lives for hours) and h2 bounds only unread bytes.

use std::collections::HashMap;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use bytes::Bytes;
use http_body::{Frame, SizeHint};
use tonic::Status;
use tonic::body::Body;
use tonic::transport::server::{TcpConnectInfo, TlsConnectInfo};

const PREFIX: usize = 5;

/// Bytes of incomplete messages per connection, keyed by the peer address
/// (unique among open connections).
#[derive(Debug)]
struct Guard {
    timeout: Duration,
    per_connection: u64,
    partial: Mutex<HashMap<SocketAddr, u64>>,
}

impl Guard {
    /// Moves `conn`'s count from `old` to `new` bytes; `false` (and no
    /// change) if `new` would pass the bound.
    fn update(&self, conn: SocketAddr, old: u64, new: u64) -> bool {
        let Ok(mut map) = self.partial.lock() else {
            return true;
        };
        let total = map.entry(conn).or_insert(0);
        let next = total.saturating_sub(old).saturating_add(new);
        if new > old && next > self.per_connection {
            return false;
        }
        *total = next;
        if *total == 0 {
            map.remove(&conn);
        }
        true
    }
}

/// The tower layer that wraps every request body.
#[derive(Debug, Clone)]
pub struct BodyGuardLayer {
    guard: Arc<Guard>,
}

impl BodyGuardLayer {
    pub fn new(timeout: Duration, per_connection: u64) -> Self {
        Self {
            guard: Arc::new(Guard {
                timeout,
                per_connection,
                partial: Mutex::default(),
            }),
        }
    }
}

impl<S> tower_layer::Layer<S> for BodyGuardLayer {
    type Service = BodyGuard<S>;
    fn layer(&self, inner: S) -> BodyGuard<S> {
        BodyGuard {
            inner,
            guard: self.guard.clone(),
        }
    }
}

/// See [`BodyGuardLayer`].
#[derive(Debug, Clone)]
pub struct BodyGuard<S> {
    inner: S,
    guard: Arc<Guard>,
}

pub(crate) fn peer(req: &http::Request<Body>) -> Option<SocketAddr> {
    let ext = req.extensions();
    ext.get::<TcpConnectInfo>()
        .and_then(TcpConnectInfo::remote_addr)
        .or_else(|| {
            ext.get::<TlsConnectInfo<TcpConnectInfo>>()
                .and_then(|t| t.get_ref().remote_addr())
        })
}

impl<S, ResBody> tower_service::Service<http::Request<Body>> for BodyGuard<S>
where
    S: tower_service::Service<http::Request<Body>, Response = http::Response<ResBody>>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = S::Future;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<Body>) -> Self::Future {
        let conn = peer(&req);
        let (parts, body) = req.into_parts();
        let body = Body::new(Guarded {
            inner: body,
            framing: Framing::default(),
            counted: 0,
            deadline: None,
            conn,
            guard: self.guard.clone(),
            failed: false,
        });
        self.inner.call(http::Request::from_parts(parts, body))
    }
}

/// Where the body is in its sequence of length-prefixed messages.
#[derive(Debug, Default)]
struct Framing {
    prefix: [u8; PREFIX],
    have: usize,
    /// Message bytes still to come once the prefix is complete.
    left: u64,
    /// Bytes of the current message received so far, prefix included.
    received: u64,
}

impl Framing {
    fn advance(&mut self, mut data: &[u8]) {
        while !data.is_empty() {
            if self.have < PREFIX {
                let take = (PREFIX - self.have).min(data.len());
                self.prefix[self.have..self.have + take].copy_from_slice(&data[..take]);
                self.have += take;
                self.received += take as u64;
                data = &data[take..];
                if self.have == PREFIX {
                    let [_, a, b, c, d] = self.prefix;
                    self.left = u64::from(u32::from_be_bytes([a, b, c, d]));
                    if self.left == 0 {
                        self.finish();
                    }
                }
            } else {
                let take = self.left.min(data.len() as u64);
                self.left -= take;
                self.received += take;
                data = &data[take as usize..];
                if self.left == 0 {
                    self.finish();
                }
            }
        }
    }

    fn finish(&mut self) {
        self.have = 0;
        self.left = 0;
        self.received = 0;
    }

    /// Bytes of a message begun and not finished.
    fn incomplete(&self) -> u64 {
        self.received
    }
}

struct Guarded {
    inner: Body,
    framing: Framing,
    /// What this body has added to its connection's count.
    counted: u64,
    deadline: Option<Pin<Box<tokio::time::Sleep>>>,
    conn: Option<SocketAddr>,
    guard: Arc<Guard>,
    failed: bool,
}

impl Guarded {
    fn fail(&mut self, status: Status) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        self.failed = true;
        self.deadline = None;
        self.release();
        Poll::Ready(Some(Err(status)))
    }

    fn release(&mut self) {
        if let Some(conn) = self.conn {
            self.guard.update(conn, self.counted, 0);
        }
        self.counted = 0;
    }

    /// After a DATA frame: the timer runs while a message is incomplete,
    /// from its first byte; the connection's count follows.
    fn account(&mut self, was_incomplete: bool) -> Result<(), Status> {
        let now = self.framing.incomplete();
        if now == 0 {
            self.deadline = None;
        } else if !was_incomplete || self.deadline.is_none() {
            self.deadline = Some(Box::pin(tokio::time::sleep(self.guard.timeout)));
        }
        if let Some(conn) = self.conn
            && now != self.counted
        {
            if !self.guard.update(conn, self.counted, now) {
                return Err(Status::resource_exhausted(format!(
                    "this connection's incomplete messages would pass {} bytes \
                     (server.max_connection_partial_bytes)",
                    self.guard.per_connection
                )));
            }
            self.counted = now;
        }
        Ok(())
    }
}

impl Drop for Guarded {
    fn drop(&mut self) {
        self.release();
    }
}

impl http_body::Body for Guarded {
    type Data = Bytes;
    type Error = Status;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        let this = self.get_mut();
        if this.failed {
            return Poll::Ready(None);
        }
        if let Some(d) = this.deadline.as_mut()
            && d.as_mut().poll(cx).is_ready()
        {
            let timeout = this.guard.timeout;
            return this.fail(Status::deadline_exceeded(format!(
                "a message stayed incomplete for {timeout:?} (server.message_timeout_s)"
            )));
        }
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    let was_incomplete = this.framing.incomplete() > 0;
                    this.framing.advance(data);
                    if let Err(status) = this.account(was_incomplete) {
                        return this.fail(status);
                    }
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(None) => {
                this.deadline = None;
                this.release();
                Poll::Ready(None)
            }
            other => other,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.failed || self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(len: u32) -> Vec<u8> {
        let mut m = vec![0];
        m.extend(len.to_be_bytes());
        m.extend(std::iter::repeat_n(7, len as usize));
        m
    }

    #[test]
    fn framing_counts_only_incomplete_messages_across_any_split() {
        let mut stream = message(3);
        stream.extend(message(0));
        stream.extend(message(10));
        for split in 1..stream.len() {
            let mut f = Framing::default();
            f.advance(&stream[..split]);
            let expected = match split {
                0..=7 => split as u64 % 8,
                8..=12 => split as u64 - 8,
                _ => split as u64 - 13,
            };
            assert_eq!(f.incomplete(), expected, "split at {split}");
            f.advance(&stream[split..]);
            assert_eq!(f.incomplete(), 0, "split at {split}");
        }
    }

    #[test]
    fn the_connection_bound_refuses_growth_and_releases() {
        let g = Guard {
            timeout: Duration::from_secs(1),
            per_connection: 100,
            partial: Mutex::default(),
        };
        let conn: SocketAddr = "127.0.0.1:1".parse().unwrap();
        assert!(g.update(conn, 0, 60));
        assert!(!g.update(conn, 0, 41), "60 + 41 passes 100");
        assert!(g.update(conn, 0, 40));
        assert!(g.update(conn, 60, 0));
        assert!(g.update(conn, 40, 0));
        assert!(g.partial.lock().unwrap().is_empty());
    }
}
