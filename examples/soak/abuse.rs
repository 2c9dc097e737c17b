//! The traffic no soak criterion protects but every leak check watches: a
//! trickle of hostile requests (each must get its error), clients that
//! vanish mid-stream or mid-call, and connections left idle.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use dronedar_server::proto::{
    self, DetectionStatus, EstimateRequest, ranging_client::RangingClient,
};
use prost::Message as _;
use prost::bytes::Bytes;
use tonic::transport::Channel;

use crate::BoxError;
use crate::child::connect;
use crate::mix::{Hostile, Kind, Mix};
use crate::record::Recorder;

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
        if let Some(d) = shape.deadline {
            r.set_timeout(d);
        }
        let (code, ok) = match c.estimate(r).await {
            // A bad detection in a good request is refused in its estimate.
            Ok(resp) => {
                let refused = resp
                    .get_ref()
                    .estimates
                    .iter()
                    .all(|e| e.status != DetectionStatus::Ok as i32);
                (
                    "OK, detection refused".to_owned(),
                    refused && resp.get_ref().error.is_none(),
                )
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
    let tcp = tokio::net::TcpStream::connect(addr).await?;
    let (client, conn) = h2::client::handshake(tcp).await?;
    let conn = tokio::spawn(conn);
    Ok((client.ready().await?, conn))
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

/// Connections opened at the start and left alone: `grpc` that made one
/// call (their HTTP/2 pings keep them open), `tcp` that never said a
/// word. At `until`, how many of each the server still holds.
pub async fn idle(addr: SocketAddr, grpc: usize, tcp: usize, until: Instant) -> String {
    let mut chans = Vec::new();
    for _ in 0..grpc {
        if let Ok(mut c) = connect(addr).await
            && c.get_model_info(proto::GetModelInfoRequest {})
                .await
                .is_ok()
        {
            chans.push(c);
        }
    }
    let mut socks = Vec::new();
    for _ in 0..tcp {
        if let Ok(s) = tokio::net::TcpStream::connect(addr).await {
            socks.push(s);
        }
    }
    tokio::time::sleep_until(until.into()).await;
    let mut alive = 0;
    for c in &mut chans {
        let mut r = tonic::Request::new(proto::GetModelInfoRequest {});
        r.set_timeout(Duration::from_secs(5));
        if c.get_model_info(r).await.is_ok() {
            alive += 1;
        }
    }
    let mut closed = 0;
    for s in &socks {
        if closed_by_peer(s).await {
            closed += 1;
        }
    }
    format!(
        "{alive} of {} idle gRPC connections still answer at the end; {closed} of {} silent TCP connections were closed by the server",
        chans.len(),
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
