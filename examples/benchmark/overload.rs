//! Section "Overload": ten times as many closed-loop clients as the
//! admission limit, backing off after each shed; what was answered and
//! shed, latencies, this process's RSS over the run and the crops left in
//! flight.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use dronedar_server::model;

use crate::Args;
use crate::host::rss_mib;
use crate::inproc::{BoxError, Running};
use crate::load::closed_loop;
use crate::requests::crop_request;
use crate::stats::{ms, pct};

pub(crate) async fn overload(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    let limit = 16usize;
    let clients = 10 * limit;
    let server = Running::start(&a.model, |cfg| {
        cfg.batching.max_in_flight_crops = limit;
        cfg.batching.max_batch_size = 16;
        cfg.limits.max_detections = limit;
    })
    .await?;
    let rss_before = rss_mib();
    // Peak RSS while the overload runs, sampled every 100 ms.
    let peak = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let seconds = (a.seconds * 3.0).max(6.0);
    let sampler = {
        let peak = peak.clone();
        tokio::spawn(async move {
            let t = Instant::now();
            let mut thirds = Vec::new();
            loop {
                let r = rss_mib();
                peak.fetch_max(r as u64, std::sync::atomic::Ordering::Relaxed);
                if thirds.len() < 3
                    && t.elapsed().as_secs_f64() >= seconds * (thirds.len() + 1) as f64 / 3.0
                {
                    thirds.push(r);
                }
                if thirds.len() == 3 {
                    return thirds;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let l = closed_loop(
        server.addr,
        clients,
        &req,
        seconds,
        Duration::from_millis(5),
    )
    .await?;
    let thirds = sampler.await?;
    let rss_peak = peak.load(std::sync::atomic::Ordering::Relaxed);
    let in_flight_after = server.metric("dronedar_in_flight_crops").await?;
    server.stop().await?;
    writeln!(md, "## Overload\n")?;
    writeln!(
        md,
        "{clients} closed-loop clients (1 crop each) against `max_in_flight_crops` = {limit}, i.e. 10× the admission limit, \
         for {seconds:.0} s; a shed client backs off exponentially (5 ms doubling to 320 ms, reset on success) and retries. \
         RSS is this process's (server and clients), sampled every 100 ms; \"at thirds\" is the RSS after each third of the run.\n"
    )?;
    writeln!(
        md,
        "| answered | shed (RESOURCE_EXHAUSTED) | other errors | answered crops/s | p50 (ms) | p99 (ms) | max (ms) | RSS before / at thirds / peak (MiB) | in-flight after |"
    )?;
    writeln!(
        md,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    writeln!(
        md,
        "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {rss_before:.0} / {:.0}, {:.0}, {:.0} / {rss_peak} | {in_flight_after} |\n",
        l.ok.len(),
        l.shed,
        l.other_errors,
        l.rate(),
        ms(pct(&l.ok, 0.5)),
        ms(pct(&l.ok, 0.99)),
        ms(l.ok.last().copied().unwrap_or_default()),
        thirds[0],
        thirds[1],
        thirds[2],
    )?;
    Ok(())
}
