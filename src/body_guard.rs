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
//! stream that would pass it gets RESOURCE_EXHAUSTED). Each message's
//! deadline runs from its own first byte, wherever DATA frames split the
//! bytes: clients that coalesce writes send frames that end one message
//! and begin the next.
//!
//! A call that sends its headers and no body holds a connection open (the
//! idle close waits for its calls to end) with nothing for the message
//! timer to start on. So a call whose request is one message (every
//! method but the client-streaming ones) is timed at both ends: its
//! message must begin within `server.message_timeout_s` of the headers,
//! and its body must end (END_STREAM) within as long after the message
//! is complete, or the call ends with DEADLINE_EXCEEDED and its
//! connection is then idle. (tonic reads a unary body to its end before
//! it calls the handler: a client that sends the whole message and never
//! ends the body would otherwise hold the call and its decoded message
//! for ever.) A stream may stay quiet for as long as it likes, before its
//! first message as after any other: a tracker opens its camera's stream
//! before the first detection. Hand-written because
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

/// The methods whose request is a stream of messages: their first message
/// may come whenever the client likes. Every other call's first message
/// has its deadline from the headers. (A path tonic does not serve is
/// answered UNIMPLEMENTED without its body being read.)
const CLIENT_STREAMING: &[&str] = &[
    "/dronedar.v1.Ranging/EstimateStream",
    "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
    "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
];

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
        let guarded = Guarded::new(body, parts.uri.path(), conn, self.guard.clone());
        let body = Body::new(guarded);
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
    /// Messages begun, the current one included: the current message is
    /// number `started` (from 1).
    started: u64,
}

impl Framing {
    fn advance(&mut self, mut data: &[u8]) {
        while !data.is_empty() {
            if self.have < PREFIX {
                if self.have == 0 {
                    self.started += 1;
                }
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

/// What a body's deadline is waiting for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Timer {
    /// Nothing: no deadline.
    Off,
    /// A unary call's message to begin, from the headers.
    FirstByte,
    /// Message number `n` (see [`Framing::started`]) to complete, from
    /// its own first byte.
    Message(u64),
    /// A unary call's body to end, from its message's last byte.
    End,
}

struct Guarded {
    inner: Body,
    framing: Framing,
    /// What this body has added to its connection's count.
    counted: u64,
    deadline: Option<Pin<Box<tokio::time::Sleep>>>,
    /// What `deadline` is for.
    timer: Timer,
    /// One message, then the end of the body (not a client stream).
    unary: bool,
    conn: Option<SocketAddr>,
    guard: Arc<Guard>,
    failed: bool,
}

impl Guarded {
    fn new(inner: Body, path: &str, conn: Option<SocketAddr>, guard: Arc<Guard>) -> Self {
        let unary = !CLIENT_STREAMING.contains(&path);
        let mut guarded = Self {
            inner,
            framing: Framing::default(),
            counted: 0,
            deadline: None,
            timer: Timer::Off,
            unary,
            conn,
            guard,
            failed: false,
        };
        if unary {
            guarded.arm(Timer::FirstByte);
        }
        guarded
    }

    fn fail(&mut self, status: Status) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        self.failed = true;
        self.disarm();
        self.release();
        Poll::Ready(Some(Err(status)))
    }

    fn release(&mut self) {
        if let Some(conn) = self.conn {
            self.guard.update(conn, self.counted, 0);
        }
        self.counted = 0;
    }

    /// Starts a timer for `what` now.
    fn arm(&mut self, what: Timer) {
        self.deadline = Some(Box::pin(tokio::time::sleep(self.guard.timeout)));
        self.timer = what;
    }

    fn disarm(&mut self) {
        self.deadline = None;
        self.timer = Timer::Off;
    }

    /// Whether the deadline has passed, without polling it (a `Sleep` not
    /// yet polled never says it has elapsed).
    fn overdue(&self) -> bool {
        self.deadline
            .as_ref()
            .is_some_and(|d| tokio::time::Instant::now() >= d.deadline())
    }

    fn expired(&self) -> Status {
        let timeout = self.guard.timeout;
        Status::deadline_exceeded(match self.timer {
            Timer::FirstByte => format!(
                "no request message began within {timeout:?} of the call's headers \
                 (server.message_timeout_s)"
            ),
            Timer::End => format!(
                "the request body did not end within {timeout:?} of its message \
                 (server.message_timeout_s)"
            ),
            Timer::Message(_) | Timer::Off => {
                format!("a message stayed incomplete for {timeout:?} (server.message_timeout_s)")
            }
        })
    }

    /// After a DATA frame: the timer runs while a message is incomplete,
    /// from that message's own first byte; before a unary call's message
    /// begins it runs from the headers, and after it ends, until the body
    /// does. The connection's count follows.
    fn account(&mut self) -> Result<(), Status> {
        let now = self.framing.incomplete();
        let current = self.framing.started;
        let want = if now > 0 {
            Timer::Message(current)
        } else if current == 0 {
            // No message yet (an empty DATA frame): whatever was running.
            self.timer
        } else if self.unary {
            Timer::End
        } else {
            Timer::Off
        };
        if want != self.timer {
            match want {
                Timer::Off => self.disarm(),
                other => self.arm(other),
            }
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
        // Bytes that have arrived count before the timer is looked at: a
        // message completed by data already received is not late because
        // the server was slow to read it.
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    this.framing.advance(data);
                    if let Err(status) = this.account() {
                        return this.fail(status);
                    }
                }
                // A sender of many small frames is never pending: the
                // timer is checked without waiting on it.
                if this.overdue() {
                    let status = this.expired();
                    return this.fail(status);
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(None) => {
                this.disarm();
                this.release();
                Poll::Ready(None)
            }
            Poll::Pending => {
                if let Some(d) = this.deadline.as_mut()
                    && d.as_mut().poll(cx).is_ready()
                {
                    let status = this.expired();
                    return this.fail(status);
                }
                Poll::Pending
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

    /// A request body fed by the test, frame by frame.
    struct Fed(tokio::sync::mpsc::UnboundedReceiver<Bytes>);

    impl http_body::Body for Fed {
        type Data = Bytes;
        type Error = Status;
        fn poll_frame(
            mut self: Pin<&mut Self>,
            cx: &mut Context<'_>,
        ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
            self.0.poll_recv(cx).map(|b| b.map(|b| Ok(Frame::data(b))))
        }
    }

    fn guarded(path: &str) -> (Guarded, tokio::sync::mpsc::UnboundedSender<Bytes>) {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let guard = Arc::new(Guard {
            timeout: Duration::from_secs(1),
            per_connection: 1 << 20,
            partial: Mutex::default(),
        });
        let conn = Some("127.0.0.1:9".parse().unwrap());
        (Guarded::new(Body::new(Fed(rx)), path, conn, guard), tx)
    }

    /// Reads `body` until it ends or fails: the bytes it passed on and the
    /// error, if any.
    async fn drain(mut body: Guarded) -> (usize, Option<Status>) {
        let mut passed = 0;
        loop {
            match std::future::poll_fn(|cx| http_body::Body::poll_frame(Pin::new(&mut body), cx))
                .await
            {
                Some(Ok(f)) => passed += f.data_ref().map_or(0, Bytes::len),
                Some(Err(e)) => return (passed, Some(e)),
                None => return (passed, None),
            }
        }
    }

    const STREAM: &str = "/dronedar.v1.Ranging/EstimateStream";
    const UNARY: &str = "/dronedar.v1.Ranging/Estimate";

    #[tokio::test(start_paused = true)]
    async fn messages_that_straddle_frames_each_get_their_own_deadline() {
        // 25 messages of 12 bytes, sent as frames 0.4 s apart that each end
        // one message and begin the next: 10 s in all, with a 1 s timeout.
        let one = message(7);
        let len = one.len();
        for split in 1..len {
            let (body, tx) = guarded(STREAM);
            let stream: Vec<u8> = (0..25).flat_map(|_| one.iter().copied()).collect();
            let total = stream.len();
            tokio::spawn(async move {
                let mut at = 0;
                while at < stream.len() {
                    let end = (at + if at == 0 { split } else { len }).min(stream.len());
                    tx.send(Bytes::copy_from_slice(&stream[at..end])).unwrap();
                    at = end;
                    tokio::time::sleep(Duration::from_millis(400)).await;
                }
            });
            let (passed, err) = drain(body).await;
            assert!(err.is_none(), "split at {split}: {err:?}");
            assert_eq!(passed, total, "split at {split}");
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_message_incomplete_past_the_timeout_still_fails_however_it_trickles() {
        let (body, tx) = guarded(STREAM);
        tokio::spawn(async move {
            // One whole message, then a second one byte every 0.1 s.
            tx.send(Bytes::from(message(3))).unwrap();
            for b in message(100) {
                tokio::time::sleep(Duration::from_millis(100)).await;
                if tx.send(Bytes::copy_from_slice(&[b])).is_err() {
                    return;
                }
            }
        });
        let started = tokio::time::Instant::now();
        let (_, err) = drain(body).await;
        let err = err.expect("the trickled message times out");
        assert_eq!(err.code(), tonic::Code::DeadlineExceeded);
        assert!(
            err.message().contains("stayed incomplete"),
            "{}",
            err.message()
        );
        let took = started.elapsed();
        assert!(
            took >= Duration::from_millis(1100) && took <= Duration::from_millis(1300),
            "{took:?}"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn a_unary_call_without_a_body_times_out_from_its_headers() {
        let (body, tx) = guarded(UNARY);
        // Empty DATA frames begin no message and restart nothing.
        let keep = tokio::spawn(async move {
            for _ in 0..20 {
                tokio::time::sleep(Duration::from_millis(300)).await;
                let _ = tx.send(Bytes::new());
            }
        });
        let started = tokio::time::Instant::now();
        let (_, err) = drain(body).await;
        let err = err.expect("a bodiless unary call times out");
        assert_eq!(err.code(), tonic::Code::DeadlineExceeded);
        assert!(
            err.message().contains("no request message began"),
            "{}",
            err.message()
        );
        let took = started.elapsed();
        assert!(
            took >= Duration::from_secs(1) && took < Duration::from_millis(1010),
            "{took:?}"
        );
        keep.abort();

        // A unary message that arrives in time passes, its timer from the
        // headers: 0.6 s to begin and 0.3 s to finish is inside 1 s.
        let (body, tx) = guarded(UNARY);
        tokio::spawn(async move {
            let m = message(4);
            tokio::time::sleep(Duration::from_millis(600)).await;
            tx.send(Bytes::copy_from_slice(&m[..3])).unwrap();
            tokio::time::sleep(Duration::from_millis(300)).await;
            tx.send(Bytes::copy_from_slice(&m[3..])).unwrap();
        });
        assert!(drain(body).await.1.is_none());
    }

    #[tokio::test(start_paused = true)]
    async fn a_unary_message_gets_its_own_time_once_begun_and_the_body_must_end() {
        // Begun at 0.9 s (inside the headers' 1 s), complete at 1.6 s
        // (inside its own 1 s from its first byte), ended at once.
        let (body, tx) = guarded(UNARY);
        tokio::spawn(async move {
            let m = message(4);
            tokio::time::sleep(Duration::from_millis(900)).await;
            tx.send(Bytes::copy_from_slice(&m[..2])).unwrap();
            tokio::time::sleep(Duration::from_millis(700)).await;
            tx.send(Bytes::copy_from_slice(&m[2..])).unwrap();
        });
        let (passed, err) = drain(body).await;
        assert!(err.is_none(), "{err:?}");
        assert_eq!(passed, 9);

        // The whole message, then the body never ends: tonic would wait
        // for its end before answering, holding the call.
        let (body, tx) = guarded(UNARY);
        let keep = tokio::spawn(async move {
            tx.send(Bytes::from(message(4))).unwrap();
            tokio::time::sleep(Duration::from_secs(3600)).await;
            drop(tx);
        });
        let started = tokio::time::Instant::now();
        let (passed, err) = drain(body).await;
        let err = err.expect("a body that never ends times out");
        assert_eq!(passed, 9, "the message itself was passed on");
        assert_eq!(err.code(), tonic::Code::DeadlineExceeded);
        assert!(err.message().contains("did not end"), "{}", err.message());
        let took = started.elapsed();
        assert!(
            took >= Duration::from_secs(1) && took < Duration::from_millis(1010),
            "{took:?}"
        );
        keep.abort();
    }

    #[tokio::test(start_paused = true)]
    async fn a_stream_may_wait_before_its_first_message() {
        let (body, tx) = guarded(STREAM);
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs(30)).await;
            tx.send(Bytes::from(message(2))).unwrap();
        });
        let (passed, err) = drain(body).await;
        assert!(err.is_none(), "{err:?}");
        assert_eq!(passed, 7);
    }
}
