//! Section "Faults under load": deadlines that expire in the queue and
//! stream clients that vanish, both under load, then the server's shutdown
//! with clients still sending; call outcomes by gRPC code, crops dropped
//! and crops left in flight.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use dronedar_server::model;

use crate::Args;
use crate::inproc::{BoxError, Running};
use crate::requests::crop_request;

/// Tally of call outcomes by gRPC code.
#[derive(Default)]
struct Outcomes(std::collections::BTreeMap<String, usize>);

impl Outcomes {
    fn add(&mut self, r: &Result<(), tonic::Status>) {
        let k = match r {
            Ok(()) => "OK".to_owned(),
            Err(s) => format!("{:?}", s.code()),
        };
        *self.0.entry(k).or_default() += 1;
    }

    fn merge(&mut self, o: Outcomes) {
        for (k, v) in o.0 {
            *self.0.entry(k).or_default() += v;
        }
    }

    fn get(&self, k: &str) -> usize {
        self.0.get(k).copied().unwrap_or(0)
    }

    fn render(&self) -> String {
        self.0
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The long form of the fault tests: deadlines that expire in the queue
/// and stream clients that vanish, both under load, then shutdown (the
/// path SIGTERM takes) with load still running.
pub(crate) async fn faults(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    let server = Running::start(&a.model, |_| {}).await?;
    let seconds = (a.seconds * 3.0).max(6.0);
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    let dropped0 = server.metric("dronedar_dropped_total").await?;
    let mut tasks = Vec::new();
    // 8 clients with a 60 ms deadline (under this load the queue wait is
    // longer, so many expire in the queue), 8 without.
    for i in 0..16 {
        let mut c = server.client().await?;
        let req = req.clone();
        tasks.push(tokio::spawn(async move {
            let mut o = Outcomes::default();
            while Instant::now() < until {
                let mut r = tonic::Request::new(req.clone());
                if i % 2 == 0 {
                    r.set_timeout(Duration::from_millis(60));
                }
                o.add(&c.estimate(r).await.map(|_| ()));
            }
            o
        }));
    }
    // 4 stream clients that send 3 frames, read one answer and vanish.
    let mut vanished = Vec::new();
    for _ in 0..4 {
        let mut c = server.client().await?;
        let req = req.clone();
        vanished.push(tokio::spawn(async move {
            let mut n = 0usize;
            while Instant::now() < until {
                let (tx, rx) = tokio::sync::mpsc::channel(4);
                for _ in 0..3 {
                    let _ = tx.send(req.clone()).await;
                }
                if let Ok(r) = c
                    .estimate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
                    .await
                {
                    let mut s = r.into_inner();
                    let _ = s.message().await;
                }
                n += 1;
            }
            n
        }));
    }
    let mut unary = Outcomes::default();
    for t in tasks {
        unary.merge(t.await?);
    }
    let mut streams = 0;
    for t in vanished {
        streams += t.await?;
    }
    // Give the batcher one window to see the last dead entries.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let in_flight = server.metric("dronedar_in_flight_crops").await?;
    let dropped = server.metric("dronedar_dropped_total").await? - dropped0;

    // Shutdown under load: 32 clients keep sending; stop after 2 s.
    let stop_at = Instant::now() + Duration::from_secs(2);
    let mut load = Vec::new();
    for _ in 0..32 {
        let mut c = server.client().await?;
        let req = req.clone();
        load.push(tokio::spawn(async move {
            let (mut before, mut after) = (Outcomes::default(), Outcomes::default());
            loop {
                let sent = Instant::now();
                let r = c.estimate(req.clone()).await.map(|_| ());
                let refused = r.is_err();
                if sent < stop_at {
                    before.add(&r);
                } else {
                    after.add(&r);
                }
                if refused && Instant::now() > stop_at {
                    return (before, after);
                }
            }
        }));
    }
    tokio::time::sleep_until(stop_at.into()).await;
    let t = Instant::now();
    server.stop().await?;
    let drained = t.elapsed();
    let (mut before, mut after) = (Outcomes::default(), Outcomes::default());
    for l in load {
        let (b, f) = l.await?;
        before.merge(b);
        after.merge(f);
    }
    writeln!(md, "## Faults under load\n")?;
    writeln!(
        md,
        "Default settings. For {seconds:.0} s: 16 unary clients (8 with a 60 ms deadline) and 4 stream \
         clients that send 3 frames, read one answer and drop the stream, over and over. Then 32 unary \
         clients, and after 2 s the server's shutdown (what SIGTERM triggers) with them still sending. \
         tonic reports a deadline that fires in the client as CANCELLED, one the server enforces as \
         DEADLINE_EXCEEDED; during the drain new calls are refused with UNAVAILABLE.\n"
    )?;
    writeln!(md, "| what | result |")?;
    writeln!(md, "| --- | --- |")?;
    writeln!(md, "| unary outcomes | {} |", unary.render())?;
    writeln!(md, "| streams abandoned mid-way | {streams} |")?;
    writeln!(
        md,
        "| crops dropped before inference (deadline or caller gone) | {dropped} |"
    )?;
    writeln!(md, "| in-flight crops afterwards | {in_flight} |")?;
    writeln!(md, "| calls sent before shutdown | {} |", before.render())?;
    writeln!(md, "| calls sent during the drain | {} |", after.render())?;
    writeln!(
        md,
        "| shutdown to `run` returning Ok | {:.0} ms |\n",
        drained.as_secs_f64() * 1e3
    )?;
    if before.get("OK") == 0 || in_flight != 0.0 {
        return Err("faults under load: nothing answered, or crops leaked".into());
    }
    Ok(())
}
