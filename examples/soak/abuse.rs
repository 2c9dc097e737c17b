//! The traffic no soak criterion protects but every leak check watches: a
//! trickle of hostile requests (each must get its error), clients that
//! vanish mid-stream or mid-call, and connections left idle.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use dronedar_server::proto::{DetectionStatus, EstimateRequest, ranging_client::RangingClient};
use prost::Message as _;
use prost::bytes::Bytes;
use tonic::transport::Channel;

use crate::BoxError;
use crate::child::connect;
use crate::mix::{Hostile, Kind, Mix, OkMeans};
use crate::record::Recorder;

/// Longest a hostile request without its own deadline may take: a server
/// that hangs on one must not hang the soak.
const HOSTILE_WITHIN: Duration = Duration::from_secs(10);

/// One hostile request every `every` until `until`, the shapes in turn.
/// Tallies "hostile: NAME: CODE"; returns how many were answered wrongly.
pub async fn hostile_trickle(
    mut c: RangingClient<Channel>,
    shapes: Vec<Hostile>,
    rec: Arc<Recorder>,
    every: Duration,
    until: Instant,
) -> u64 {
    let mut wrong = 0;
    let mut tick = tokio::time::interval(every);
    for shape in shapes.iter().cycle() {
        if tick.tick().await.into_std() >= until {
            break;
        }
        let mut r = tonic::Request::new(shape.request.clone());
        r.set_timeout(shape.deadline.unwrap_or(HOSTILE_WITHIN));
        let (code, ok) = match c.estimate(r).await {
            Ok(resp) => {
                let resp = resp.into_inner();
                let refused = resp.estimates.len() == shape.request.detections.len()
                    && resp
                        .estimates
                        .iter()
                        .all(|e| e.status != DetectionStatus::Ok as i32);
                let right = resp.error.is_none()
                    && match shape.ok {
                        OkMeans::Wrong => false,
                        OkMeans::Refused => refused,
                        OkMeans::Fine => true,
                    };
                let what = if refused {
                    "OK, detection refused"
                } else {
                    "OK"
                };
                (what.to_owned(), right)
            }
            Err(s) => (format!("{:?}", s.code()), shape.codes.contains(&s.code())),
        };
        if !ok {
            wrong += 1;
        }
        let verdict = if ok { "" } else { " (WRONG)" };
        rec.tally(format!("hostile: {}: {code}{verdict}", shape.name));
    }
    wrong
}

/// A bare HTTP/2 connection (h2, not tonic) and its connection task: only
/// here can a client vanish as a killed process does (its socket closed
/// with a stream open) or cancel one stream (RST_STREAM) and carry on. A
/// tonic client whose response is dropped keeps its request half open.
type H2 = (
    h2::client::SendRequest<Bytes>,
    tokio::task::JoinHandle<Result<(), h2::Error>>,
);

async fn h2_connect(addr: SocketAddr) -> Result<H2, BoxError> {
    tokio::time::timeout(HOSTILE_WITHIN, async {
        let tcp = tokio::net::TcpStream::connect(addr).await?;
        let (client, conn) = h2::client::handshake(tcp).await?;
        let conn = tokio::spawn(conn);
        Ok((client.ready().await?, conn))
    })
    .await?
}

/// Opens EstimateStream on `client`, sends `frames`, and waits for the
/// first answer's bytes; returns the stream's send half, still open.
async fn stream_then_wait(
    client: &mut h2::client::SendRequest<Bytes>,
    addr: SocketAddr,
    frames: &[EstimateRequest],
) -> Result<h2::SendStream<Bytes>, BoxError> {
    let req = http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}/dronedar.v1.Ranging/EstimateStream"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(())?;
    let (resp, mut send) = client.clone().ready().await?.send_request(req, false)?;
    for f in frames {
        let msg = f.encode_to_vec();
        let mut frame = Vec::with_capacity(msg.len() + 5);
        frame.push(0);
        frame.extend((msg.len() as u32).to_be_bytes());
        frame.extend(msg);
        send.send_data(frame.into(), false)?;
    }
    let mut body = tokio::time::timeout(Duration::from_secs(5), resp)
        .await??
        .into_body();
    match tokio::time::timeout(Duration::from_secs(5), body.data()).await? {
        Some(Ok(_)) => Ok(send),
        Some(Err(e)) => Err(e.into()),
        None => Err("the stream ended before an answer".into()),
    }
}

/// Every `every`, a client that opens a stream, sends three frames, reads
/// the first answer and vanishes: in turn by closing its socket with the
/// stream open (a client process killed), by cancelling the stream on a
/// connection it keeps, and by abandoning a unary call after 2 ms.
pub async fn droppers(
    addr: SocketAddr,
    mix: Arc<Mix>,
    rec: Arc<Recorder>,
    every: Duration,
    until: Instant,
) {
    let mut shared: Option<H2> = None;
    let mut tick = tokio::time::interval(every);
    let mut n = 0u64;
    loop {
        if tick.tick().await.into_std() >= until {
            break;
        }
        n += 1;
        let targets = Mix::targets(Kind::Crops, &mut rand::rng());
        let frames: Vec<_> = (0..3)
            .map(|i| mix.request(Kind::Crops, "soak-dropper", n * 10 + i, &targets))
            .collect();
        let (kind, outcome) = match n % 3 {
            0 => (
                "socket closed mid-stream",
                died_mid_stream(addr, &frames).await,
            ),
            1 => (
                "stream cancelled, connection kept",
                cancel_stream(&mut shared, addr, &frames).await,
            ),
            _ => (
                "unary call abandoned after 2 ms",
                abandon_unary(addr, frames[0].clone()).await,
            ),
        };
        let outcome = outcome.unwrap_or_else(|e| format!("failed: {e}"));
        rec.tally(format!("dropper: {kind}: {outcome}"));
    }
    if let Some((_, conn)) = shared {
        conn.abort();
    }
}

async fn died_mid_stream(addr: SocketAddr, frames: &[EstimateRequest]) -> Result<String, BoxError> {
    let (mut client, conn) = h2_connect(addr).await?;
    let send = stream_then_wait(&mut client, addr, frames).await;
    // Dropping the connection task drops the socket: the kernel closes it.
    conn.abort();
    drop(send?);
    Ok("vanished after one answer".into())
}

async fn cancel_stream(
    shared: &mut Option<H2>,
    addr: SocketAddr,
    frames: &[EstimateRequest],
) -> Result<String, BoxError> {
    if shared.as_ref().is_none_or(|(_, conn)| conn.is_finished()) {
        *shared = Some(h2_connect(addr).await?);
    }
    let Some((client, _)) = shared.as_mut() else {
        return Err("no connection".into());
    };
    let mut send = stream_then_wait(client, addr, frames).await?;
    send.send_reset(h2::Reason::CANCEL);
    Ok("cancelled after one answer".into())
}

async fn abandon_unary(addr: SocketAddr, req: EstimateRequest) -> Result<String, BoxError> {
    let mut c = connect(addr).await?;
    let mut r = tonic::Request::new(req);
    r.set_timeout(Duration::from_millis(2));
    Ok(match c.estimate(r).await {
        Ok(_) => "answered within 2 ms".to_owned(),
        Err(s) => format!("{:?}", s.code()),
    })
}

/// Connections opened at the start and left alone: `h2` finished their
/// HTTP/2 handshake, `tcp` never said a word. At `until`, how many of each
/// the server has closed (`server.idle_timeout_s`, 300 s by default).
pub async fn idle(addr: SocketAddr, h2: usize, tcp: usize, until: Instant) -> String {
    let mut conns = Vec::new();
    for _ in 0..h2 {
        if let Ok(c) = h2_connect(addr).await {
            conns.push(c);
        }
    }
    let mut socks = Vec::new();
    for _ in 0..tcp {
        if let Ok(s) = tokio::net::TcpStream::connect(addr).await {
            socks.push(s);
        }
    }
    tokio::time::sleep_until(until.into()).await;
    let h2_closed = conns.iter().filter(|(_, conn)| conn.is_finished()).count();
    let mut tcp_closed = 0;
    for s in &socks {
        if closed_by_peer(s).await {
            tcp_closed += 1;
        }
    }
    for (_, conn) in &conns {
        conn.abort();
    }
    format!(
        "idle connections closed by the server by the end: {h2_closed} of {} after an HTTP/2 handshake, {tcp_closed} of {} silent TCP",
        conns.len(),
        socks.len()
    )
}

/// Whether the server has closed `s`: its bytes (the server's SETTINGS
/// frame) are drained until EOF or until nothing more is waiting.
async fn closed_by_peer(s: &tokio::net::TcpStream) -> bool {
    let mut buf = [0u8; 256];
    loop {
        match tokio::time::timeout(Duration::from_millis(200), s.readable()).await {
            Err(_) => return false,
            Ok(Err(_)) => return true,
            Ok(Ok(())) => match s.try_read(&mut buf) {
                Ok(0) => return true,
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => return true,
            },
        }
    }
}
