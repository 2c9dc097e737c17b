//! Section "Saturation, side by side": the raw session and the saturated
//! server taking turns (raw, server, raw, …), each server run a ratio to
//! the raw runs either side of it, with the batches formed and how busy the
//! model was.

use std::fmt::Write as _;
use std::time::Duration;

use crate::Args;
use crate::inproc::{BoxError, Running};
use crate::load::closed_loop;
use crate::raw::{raw_run, raw_session};
use crate::requests::crop_request;
use crate::stats::{ms, pct};

/// Batch-size sum and count and inference seconds, as the server counts them.
async fn batch_metrics(server: &Running) -> Result<[f64; 3], BoxError> {
    let mut v = [0f64; 3];
    for (slot, name) in v.iter_mut().zip([
        "dronedar_batch_size_sum",
        "dronedar_batch_size_count",
        "dronedar_inference_seconds_sum",
    ]) {
        *slot = server.metric(name).await?;
    }
    Ok(v)
}

/// The saturation ratio with the raw session and the server taking turns
/// on the machine: raw, server, raw, server, …, raw. Each server run is
/// compared with the mean of the raw runs just before and after it, so a
/// neighbour's load that comes and goes (this host's cores are shared)
/// lands on both sides of the ratio instead of on one.
/// Writes the rounds; returns (max batch, median ratio, lowest ratio).
pub(crate) async fn saturation(
    md: &mut String,
    a: &Args,
) -> Result<Vec<(usize, f64, f64)>, BoxError> {
    let (checked, mut loaded) = raw_session(a)?;
    let backend = loaded
        .backends
        .first_mut()
        .ok_or("the model loaded no session")?;
    let (s, f) = (
        checked.contract.input_size as usize,
        checked.contract.box_features.dim(),
    );
    let req = crop_request(checked.contract.input_size);
    let clients = a.concurrency.iter().copied().max().unwrap_or(64);
    writeln!(md, "## Saturation, side by side\n")?;
    writeln!(
        md,
        "The raw session (as in the ceiling table) and the server (max batch B, {clients} clients, pre-cut \
         crops, other settings default) take turns, {:.1} s each: raw, server, raw, …, raw, {} server runs \
         per B. Ratio = server crops/s ÷ the mean of the raw runs just before and after it, so both sides of \
         a ratio see the same machine. Model busy = the server's inference seconds ÷ the run's wall time \
         (`dronedar_inference_seconds`); ms per batch compares the server's mean inference call with the raw \
         run's median (raw batches are always full).\n",
        a.seconds, a.rounds
    )?;
    writeln!(
        md,
        "| max batch B | round | raw before (crops/s) | server (crops/s) | raw after (crops/s) | ratio | mean batch | model busy | ms per batch, server / raw | server p99 (ms) |"
    )?;
    writeln!(
        md,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut medians = Vec::new();
    for &b in &a.saturation_batches {
        let server = Running::start(&a.model, |cfg| cfg.batching.max_batch_size = b).await?;
        // Warm the server's session for this batch shape.
        closed_loop(server.addr, clients, &req, 1.0, Duration::from_millis(1)).await?;
        let raw = |backend: &mut Box<dyn dronedar_server::Backend>| {
            tokio::task::block_in_place(|| raw_run(backend.as_mut(), b, s, f, a.seconds))
        };
        let (mut before, _) = raw(backend)?;
        let mut ratios = Vec::new();
        for round in 1..=a.rounds {
            let m0 = batch_metrics(&server).await?;
            let l = closed_loop(
                server.addr,
                clients,
                &req,
                a.seconds,
                Duration::from_millis(1),
            )
            .await?;
            let m1 = batch_metrics(&server).await?;
            let batches = (m1[1] - m0[1]).max(1.0);
            let infer_s = m1[2] - m0[2];
            if l.shed + l.other_errors > 0 {
                return Err(format!(
                    "{} requests failed in a saturation run",
                    l.shed + l.other_errors
                )
                .into());
            }
            let (after, raw_lat) = raw(backend)?;
            let ratio = l.rate() / ((before + after) / 2.0);
            ratios.push(ratio);
            writeln!(
                md,
                "| {b} | {round} | {before:.1} | {:.1} | {after:.1} | {ratio:.3} | {:.1} | {:.0} % | {:.1} / {:.1} | {:.1} |",
                l.rate(),
                (m1[0] - m0[0]) / batches,
                100.0 * infer_s / l.wall.as_secs_f64(),
                1e3 * infer_s / batches,
                ms(pct(&raw_lat, 0.5)),
                ms(pct(&l.ok, 0.99)),
            )?;
            before = after;
        }
        server.stop().await?;
        ratios.sort_by(f64::total_cmp);
        medians.push((b, ratios[ratios.len() / 2], ratios[0]));
    }
    writeln!(md)?;
    for (b, median, min) in &medians {
        writeln!(
            md,
            "Max batch {b}: median ratio **{median:.2}** (lowest round {min:.2})."
        )?;
    }
    writeln!(md)?;
    Ok(medians)
}
