//! Slow and patient clients, round 2 (issue 35): messages that straddle
//! DATA frames keep their own deadlines, calls that send headers and no
//! body do not hold their connections, and connections are bounded.

mod common;

use std::time::{Duration, Instant};

use common::*;
use dronedar_server::proto::{
    DetectionStatus, EstimateRequest, EstimateResponse, PixelFormat, RawImage,
    estimate_request::Image,
};
use prost::bytes::Bytes;
use tonic::Code;

fn request(frame_id: u64) -> EstimateRequest {
    EstimateRequest {
        camera_id: "cam".into(),
        frame_id,
        image: Some(Image::Raw(RawImage {
            width: 64,
            height: 48,
            format: PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: raw_frame(64, 48),
        })),
        detections: vec![detection("d", 4.0, 4.0, 16.0, 12.0)],
        ..Default::default()
    }
}

#[tokio::test]
async fn messages_that_straddle_frames_are_answered_whole() {
    let mut c = config(write_model(false));
    c.server.message_timeout_s = 1.0;
    let server = TestServer::start(c).await;
    let (mut client, _conn) = h2_connect(server.addr).await;
    let (resp, mut send) = h2_call(&mut client, server.addr, "EstimateStream", &[]);

    // 16 messages; every DATA frame but the first and last ends one message
    // and begins the next, split inside the prefix, at its end, and inside
    // the body. Frames go 0.2 s apart, 3.2 s in all with a 1 s timeout.
    let messages: Vec<Bytes> = (0..16).map(|i| grpc_frame(&request(i))).collect();
    let len = messages[0].len();
    let splits = [1, 2, 3, 4, 5, 6, 100, len / 2, len - 1];
    let mut stream = Vec::new();
    let mut cuts = vec![0];
    for (i, m) in messages.iter().enumerate() {
        cuts.push(stream.len() + splits[i % splits.len()].min(m.len() - 1));
        stream.extend_from_slice(m);
    }
    cuts.push(stream.len());
    let started = Instant::now();
    let reader = tokio::spawn(async move {
        let mut body = resp.await.expect("response headers").into_body();
        let mut buf = Vec::new();
        let mut answers = Vec::new();
        while let Some(d) = body.data().await {
            let d = d.expect("response data");
            let _ = body.flow_control().release_capacity(d.len());
            buf.extend_from_slice(&d);
            while buf.len() >= 5 {
                let n = u32::from_be_bytes([buf[1], buf[2], buf[3], buf[4]]) as usize;
                if buf.len() < 5 + n {
                    break;
                }
                let r: EstimateResponse = prost::Message::decode(&buf[5..5 + n]).unwrap();
                answers.push(r);
                buf.drain(..5 + n);
            }
        }
        let trailers = body.trailers().await.ok().flatten();
        let code = trailers
            .as_ref()
            .and_then(|t| t.get("grpc-status"))
            .map(|s| s.to_str().unwrap().to_owned());
        let message = trailers
            .as_ref()
            .and_then(|t| t.get("grpc-message"))
            .map(|s| s.to_str().unwrap().to_owned());
        (answers, code, message)
    });
    for w in cuts.windows(2) {
        send.send_data(Bytes::copy_from_slice(&stream[w[0]..w[1]]), false)
            .unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    send.send_data(Bytes::new(), true).unwrap();
    let (answers, code, message) = reader.await.unwrap();
    let took = started.elapsed();
    println!(
        "{} straddling messages over {took:?} (message_timeout_s = 1): {} answers, grpc-status {code:?} {message:?}",
        messages.len(),
        answers.len()
    );
    assert_eq!(code.as_deref(), Some("0"), "{message:?}");
    assert_eq!(answers.len(), messages.len());
    for (i, a) in answers.iter().enumerate() {
        assert_eq!(a.frame_id, i as u64);
        assert!(a.error.is_none(), "{:?}", a.error);
        assert_eq!(a.estimates[0].status, DetectionStatus::Ok as i32);
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn header_only_calls_end_and_their_connections_close() {
    let mut c = config(write_model(false));
    c.server.message_timeout_s = 1.0;
    c.server.idle_timeout_s = 1;
    let server = TestServer::start(c).await;

    // 50 connections, each with a unary Estimate that sends its headers
    // and never a body byte.
    let started = Instant::now();
    let mut calls = Vec::new();
    for _ in 0..50 {
        let (mut client, conn) = h2_connect(server.addr).await;
        let (resp, send) = h2_call(&mut client, server.addr, "Estimate", &[]);
        calls.push((resp, send, client, conn));
    }
    // One more sends its whole message and never ends its body (tonic
    // reads a unary body to its end before answering).
    {
        let (mut client, conn) = h2_connect(server.addr).await;
        let (resp, mut send) = h2_call(&mut client, server.addr, "Estimate", &[]);
        send.send_data(grpc_frame(&request(7)), false).unwrap();
        calls.push((resp, send, client, conn));
    }
    // A stream that sends nothing yet is a tracker waiting for its first
    // detection: it keeps its connection.
    let (mut sclient, sconn) = h2_connect(server.addr).await;
    let (_sresp, _ssend) = h2_call(&mut sclient, server.addr, "EstimateStream", &[]);

    let mut closed_after = Vec::new();
    for (resp, _send, _client, conn) in calls {
        let (code, message) = h2_status(resp).await;
        assert_eq!(
            code,
            (Code::DeadlineExceeded as i32).to_string(),
            "{message}"
        );
        assert!(message.contains("message_timeout_s"), "{message}");
        let ended = tokio::time::timeout(Duration::from_secs(6), conn).await;
        assert!(
            ended.is_ok(),
            "a header-only call's connection was still open after {:?}",
            started.elapsed()
        );
        closed_after.push(started.elapsed());
    }
    let last = closed_after.iter().max().unwrap();
    println!(
        "{n} of {n} connections closed (50 header-only calls, 1 whole message without \
         END_STREAM), the last {last:?} after they opened (message_timeout_s = 1, \
         idle_timeout_s = 1)",
        n = closed_after.len()
    );
    // The two timeouts (2 s) and slack for a loaded runner.
    assert!(*last < Duration::from_secs(6), "{last:?}");
    assert!(
        !sconn.is_finished(),
        "a quiet stream's connection was closed"
    );
    let r = server
        .client()
        .await
        .estimate(request(1))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
    server.stop().await.unwrap();
}

/// An HTTP/2 handshake on a new connection; `Err` if the server closed it.
async fn try_connect(
    addr: std::net::SocketAddr,
) -> Result<
    (
        h2::client::SendRequest<Bytes>,
        tokio::task::JoinHandle<Result<(), h2::Error>>,
    ),
    String,
> {
    let tcp = tokio::net::TcpStream::connect(addr)
        .await
        .map_err(|e| e.to_string())?;
    let (client, conn) = h2::client::handshake(tcp)
        .await
        .map_err(|e| e.to_string())?;
    let conn = tokio::spawn(conn);
    let mut client = client.ready().await.map_err(|e| e.to_string())?;
    // A call answered proves the server serves this connection (a refused
    // one is closed before any frame is read).
    let (resp, mut send) = h2_call(&mut client, addr, "Estimate", &[]);
    send.send_data(grpc_frame(&request(0)), true)
        .map_err(|e| e.to_string())?;
    match tokio::time::timeout(Duration::from_secs(5), resp).await {
        Ok(Ok(r)) if r.status() == 200 => Ok((client, conn)),
        Ok(Ok(r)) => Err(format!("HTTP {}", r.status())),
        Ok(Err(e)) => Err(e.to_string()),
        Err(_) => Err("no answer in 5 s".into()),
    }
}

#[tokio::test]
async fn connections_past_the_bound_are_refused_and_the_rest_are_served() {
    let mut c = config(write_model(false));
    c.server.max_connections = 3;
    let server = TestServer::start(c).await;
    let refused = || async {
        metric_sum(
            &server.metrics().await,
            "dronedar_connections_refused_total",
        )
    };

    // The start-up health checks' connections close as their channels
    // drop; until the server has seen that, a place may still be taken.
    let mut held = Vec::new();
    for _ in 0..100 {
        if held.len() == 3 {
            break;
        }
        match try_connect(server.addr).await {
            Ok(c) => held.push(c),
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
    assert_eq!(held.len(), 3, "three connections fit a bound of three");
    let before = refused().await;
    let fourth = try_connect(server.addr).await;
    assert!(fourth.is_err(), "a fourth connection was served");
    let after = refused().await;
    println!(
        "max_connections = 3: a fourth connection got {:?}; refused {} → {}",
        fourth.err(),
        before as u64,
        after as u64
    );
    assert!(after >= before + 1.0);

    // The held connections still carry calls.
    for (client, _) in &mut held {
        let (resp, mut send) = h2_call(client, server.addr, "Estimate", &[]);
        send.send_data(grpc_frame(&request(2)), true).unwrap();
        assert_eq!(h2_status(resp).await.0, "0");
    }
    // One closes: its place is given back.
    let (client, conn) = held.pop().unwrap();
    drop(client);
    conn.abort();
    let mut again = None;
    for _ in 0..40 {
        if let Ok(c) = try_connect(server.addr).await {
            again = Some(c);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(again.is_some(), "a place given back is never taken again");
    for (_, conn) in held.into_iter().chain(again) {
        conn.abort();
    }
    server.stop().await.unwrap();
}
