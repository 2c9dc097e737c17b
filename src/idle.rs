//! Stage 0 for connections: one with no call open for
//! `server.idle_timeout_s` is closed.
//!
//! Keepalive pings only find dead peers: a live client that opened a
//! connection and went quiet answers them for ever, holding a socket, h2's
//! buffers and a connection task. gRPC servers elsewhere close such
//! connections (grpc-go's MAX_CONNECTION_IDLE); tonic and hyper have no such
//! setting, so it is done here, in two halves that meet by peer address
//! (unique among open connections, as in `body_guard`): [`IdleIo`] wraps each
//! accepted socket and ends it once idle, and [`IdleLayer`] counts the calls
//! open on it, from the request's arrival to the end (or drop) of its
//! response body, so a stream that is open but quiet keeps its connection.
//! A client's channel reconnects on its next call; an idle close loses no
//! work, since nothing is in flight by definition.

use std::collections::HashMap;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex, Weak};
use std::task::{Context, Poll};
use std::time::Duration;

use bytes::Bytes;
use http_body::{Frame, SizeHint};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::time::{Instant, Sleep};
use tonic::body::Body;
use tonic::transport::server::Connected;

use crate::connection_limit::Place;

/// Calls open on one connection, and when the last one ended.
#[derive(Debug)]
struct Activity {
    state: Mutex<(usize, Instant)>,
}

impl Activity {
    fn begin(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.0 += 1;
        }
    }

    fn end(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.0 = s.0.saturating_sub(1);
            s.1 = Instant::now();
        }
    }

    /// When the connection becomes idle-expired if nothing changes; `None`
    /// while a call is open.
    fn expires(&self, timeout: Duration) -> Option<Instant> {
        let s = self.state.lock().ok()?;
        (s.0 == 0).then(|| s.1.checked_add(timeout).unwrap_or(s.1))
    }
}

/// Every open connection's activity, by peer address.
#[derive(Debug, Clone)]
pub struct IdleConnections {
    timeout: Option<Duration>,
    open: Arc<Mutex<HashMap<SocketAddr, Weak<Activity>>>>,
}

impl IdleConnections {
    /// `timeout` of `None` never closes a connection for being idle.
    pub fn new(timeout: Option<Duration>) -> Self {
        Self {
            timeout,
            open: Arc::default(),
        }
    }

    /// Wraps an accepted socket; `peer` is its remote address, `place`
    /// its place among the open connections (held as long as it is open).
    pub fn wrap<T>(&self, io: T, peer: Option<SocketAddr>, place: Place) -> IdleIo<T> {
        let tracked = self.timeout.zip(peer).map(|(timeout, peer)| {
            let activity = Arc::new(Activity {
                state: Mutex::new((0, Instant::now())),
            });
            if let Ok(mut open) = self.open.lock() {
                open.insert(peer, Arc::downgrade(&activity));
            }
            Tracked {
                sleep: Box::pin(tokio::time::sleep(timeout)),
                timeout,
                activity,
                peer,
                open: self.open.clone(),
            }
        });
        IdleIo {
            inner: io,
            tracked,
            closed: false,
            _place: place,
        }
    }

    pub fn layer(&self) -> IdleLayer {
        IdleLayer {
            connections: self.clone(),
        }
    }

    fn activity(&self, peer: SocketAddr) -> Option<Arc<Activity>> {
        self.open.lock().ok()?.get(&peer)?.upgrade()
    }
}

struct Tracked {
    sleep: Pin<Box<Sleep>>,
    timeout: Duration,
    activity: Arc<Activity>,
    peer: SocketAddr,
    open: Arc<Mutex<HashMap<SocketAddr, Weak<Activity>>>>,
}

impl Drop for Tracked {
    fn drop(&mut self) {
        if let Ok(mut open) = self.open.lock() {
            // A new connection from the same address may already be there.
            if open
                .get(&self.peer)
                .is_some_and(|w| std::ptr::eq(w.as_ptr(), Arc::as_ptr(&self.activity)))
            {
                open.remove(&self.peer);
            }
        }
    }
}

/// An accepted socket that reads as closed by its peer once idle: hyper
/// then ends the connection as it does for any peer that hangs up.
pub struct IdleIo<T> {
    inner: T,
    tracked: Option<Tracked>,
    closed: bool,
    _place: Place,
}

impl<T> IdleIo<T> {
    /// Whether the idle timer has fired for good; re-arms it otherwise.
    fn idle_expired(&mut self, cx: &mut Context<'_>) -> bool {
        let Some(t) = &mut self.tracked else {
            return false;
        };
        loop {
            if t.sleep.as_mut().poll(cx).is_pending() {
                return false;
            }
            match t.activity.expires(t.timeout) {
                Some(at) if at <= Instant::now() => {
                    metrics::counter!(crate::metrics::IDLE_CLOSED).increment(1);
                    tracing::debug!(peer = %t.peer, "closing an idle connection");
                    return true;
                }
                Some(at) => t.sleep.as_mut().reset(at),
                // A call is open: look again a timeout from now (its end
                // restarts the count, so this only bounds the wakeups).
                None => {
                    let now = Instant::now();
                    t.sleep
                        .as_mut()
                        .reset(now.checked_add(t.timeout).unwrap_or(now));
                }
            }
        }
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for IdleIo<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        if self.closed || self.idle_expired(cx) {
            self.closed = true;
            // End of stream, as if the peer had closed.
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for IdleIo<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

impl<T: Connected> Connected for IdleIo<T> {
    type ConnectInfo = T::ConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner.connect_info()
    }
}

/// The tower layer that counts each connection's open calls.
#[derive(Debug, Clone)]
pub struct IdleLayer {
    connections: IdleConnections,
}

impl<S> tower_layer::Layer<S> for IdleLayer {
    type Service = IdleCounted<S>;
    fn layer(&self, inner: S) -> IdleCounted<S> {
        IdleCounted {
            inner,
            connections: self.connections.clone(),
        }
    }
}

/// See [`IdleLayer`].
#[derive(Debug, Clone)]
pub struct IdleCounted<S> {
    inner: S,
    connections: IdleConnections,
}

/// One open call; ends it when dropped.
struct OpenCall(Option<Arc<Activity>>);

impl OpenCall {
    fn begin(activity: Option<Arc<Activity>>) -> Self {
        if let Some(a) = &activity {
            a.begin();
        }
        Self(activity)
    }
}

impl Drop for OpenCall {
    fn drop(&mut self) {
        if let Some(a) = &self.0 {
            a.end();
        }
    }
}

impl<S> tower_service::Service<http::Request<Body>> for IdleCounted<S>
where
    S: tower_service::Service<http::Request<Body>, Response = http::Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<Body>) -> Self::Future {
        let call = OpenCall::begin(
            crate::body_guard::peer(&req).and_then(|p| self.connections.activity(p)),
        );
        let fut = self.inner.call(req);
        Box::pin(async move {
            let res = fut.await?;
            // The call stays open until its response body ends.
            Ok(res.map(|body| {
                Body::new(CountedBody {
                    inner: body,
                    _call: call,
                })
            }))
        })
    }
}

struct CountedBody {
    inner: Body,
    _call: OpenCall,
}

impl http_body::Body for CountedBody {
    type Data = Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, tonic::Status>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}
