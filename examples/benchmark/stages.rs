//! Section "One crop, stage by stage": one client's lone crops, calls back
//! to back, split by the server's `timings` into transport, decode,
//! preprocess, queue, inference and handoffs, for three configs taking
//! turns with the raw session at batch 1.

use std::fmt::Write as _;

use dronedar_server::Config;

use crate::Args;
use crate::inproc::{BoxError, Running};
use crate::load::Stages;
use crate::raw::{raw_run, raw_session};
use crate::requests::crop_request;
use crate::stats::{ms, pct};

/// Where one lone crop's time goes, stage by stage, for the default
/// config and the old one (a 2 ms queue delay), taking turns with the raw
/// session at batch 1 so all three see the same machine.
/// Writes the table; returns the default config's crops/s ÷ raw.
pub(crate) async fn single_crop_stages(md: &mut String, a: &Args) -> Result<f64, BoxError> {
    const ROUNDS: usize = 3;
    const OLD_DELAY_US: u64 = 2000;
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
    let default_delay = Config::default().batching.max_queue_delay_us;
    let servers = [
        Running::start(&a.model, |_| {}).await?,
        Running::start(&a.model, |c| c.server.inline_prepare_bytes = 0).await?,
        Running::start(&a.model, |c| c.batching.max_queue_delay_us = OLD_DELAY_US).await?,
    ];
    let mut raw_lat = Vec::new();
    let mut raw_rates = Vec::new();
    let mut sums = [Stages::default(), Stages::default(), Stages::default()];
    let mut default_ratio = 0.0;
    for _ in 0..ROUNDS {
        let (rate, lat) =
            tokio::task::block_in_place(|| raw_run(backend.as_mut(), 1, s, f, a.seconds))?;
        raw_rates.push(rate);
        raw_lat.extend(lat);
        for (sum, server) in sums.iter_mut().zip(&servers) {
            sum.add(&Stages::measure(server.addr, &req, a.seconds, 0).await?);
        }
    }
    for server in servers {
        server.stop().await?;
    }
    let raw = raw_lat.iter().map(|d| ms(*d)).sum::<f64>() / raw_lat.len().max(1) as f64;
    raw_lat.sort();
    let raw_p50 = ms(pct(&raw_lat, 0.5));
    let raw_rate = raw_rates.iter().sum::<f64>() / raw_rates.len() as f64;
    writeln!(
        md,
        "### One crop, stage by stage
"
    )?;
    writeln!(
        md,
        "One client, one pre-cut crop per call, calls back to back; {ROUNDS} rounds of {:.1} s in which the raw \
         session at batch 1 and the three configs take turns. Mean ms per call: round trip at the client; the \
         stages from the response's `timings` (decode = validating and copying the raw crop, preprocess = \
         resize and normalise into the tensor, queue = enqueued to its batch starting, inference = the \
         backend call); gRPC + transport = round trip − server total (protobuf, HTTP/2 and loopback, both \
         ends); handoffs = server total − the four stages (the batcher task, the model thread, the answer's \
         channel; by default a lone raw crop is prepared on the runtime, without the blocking pool: \
         `server.inline_prepare_bytes`). Raw = the raw session's mean batch-1 call in the same rounds. \
         crops/s ÷ raw: the client's calls per second against the raw session's batch-1 crops/s (mean of \
         its rounds); p50 against the raw session's batch-1 p50.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| config | calls | round trip | gRPC + transport | decode | preprocess | queue | inference | handoffs | server total | raw session | round trip − raw | crops/s, server / raw | ÷ raw | p50, server / raw |"
    )?;
    writeln!(
        md,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    for (is_default, (name, st)) in [
        format!("default (`max_queue_delay_us` = {default_delay})"),
        "`inline_prepare_bytes` = 0 (the crop through the blocking pool, as before)".to_owned(),
        format!("`max_queue_delay_us` = {OLD_DELAY_US} (the old default)"),
    ]
    .iter()
    .zip(&mut sums)
    .enumerate()
    .map(|(i, x)| (i == 0, x))
    {
        st.rtts.sort();
        let n = st.calls.max(1) as f64;
        let rate = st.calls as f64 / st.wall_s.max(1e-9);
        let (rtt, total) = (st.rtt_ms / n, st.total_ms / n);
        if is_default {
            default_ratio = rate / raw_rate;
        }
        let (dec, pre, q, inf) = (
            st.decode_ms / n,
            st.preprocess_ms / n,
            st.queue_ms / n,
            st.inference_ms / n,
        );
        writeln!(
            md,
            "| {name} | {} | {rtt:.2} | {:.2} | {dec:.2} | {pre:.2} | {q:.2} | {inf:.2} | {:.2} | {total:.2} | {raw:.2} | {:.2} | {rate:.1} / {raw_rate:.1} | **{:.3}** | {:.1} / {raw_p50:.1} |",
            st.calls,
            rtt - total,
            total - dec - pre - q - inf,
            rtt - raw,
            rate / raw_rate,
            ms(pct(&st.rtts, 0.5)),
        )?;
    }
    writeln!(md)?;
    Ok(default_ratio)
}
