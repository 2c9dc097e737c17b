//! Section "Server end to end, pre-cut crops": the grid of max batch size
//! × closed-loop clients, one raw crop per request, with crops/s against
//! the ceiling, the batches the batcher formed and latency percentiles.

use std::fmt::Write as _;
use std::time::Duration;

use dronedar_server::{Config, model};

use crate::Args;
use crate::host::process_cpu_s;
use crate::inproc::{BoxError, Running};
use crate::load::closed_loop;
use crate::raw::Ceiling;
use crate::requests::crop_request;
use crate::sizing::GridRow;
use crate::stats::{ms, pct};

/// Writes the grid and returns its rows (the sizing summary's source).
pub(crate) async fn end_to_end(
    md: &mut String,
    a: &Args,
    ceiling: &[Ceiling],
) -> Result<Vec<GridRow>, BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    writeln!(md, "## Server end to end, pre-cut crops\n")?;
    writeln!(
        md,
        "One detection per request with its own raw {size}×{size} RGB crop; `max_batch_size` = the batch column, \
         other settings default (`max_queue_delay_us` = {}). Ratio = server crops/s ÷ the raw session's crops/s at that batch size; \
         mean batch = what the batcher formed (from `dronedar_batch_size`); CPU cores busy = this process's CPU seconds (server and the load's clients together) ÷ the run's wall time.\n",
        Config::default().batching.max_queue_delay_us
    )?;
    writeln!(
        md,
        "| max batch | clients | crops/s | ratio to ceiling | mean batch | p50 (ms) | p95 (ms) | p99 (ms) | CPU cores busy | errors |"
    )?;
    writeln!(
        md,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut rows = Vec::new();
    let mut best = (0.0f64, 0.0f64);
    for c in ceiling {
        let server = Running::start(&a.model, |cfg| cfg.batching.max_batch_size = c.batch).await?;
        for &clients in &a.concurrency {
            let (s0, n0) = (
                server.metric("dronedar_batch_size_sum").await?,
                server.metric("dronedar_batch_size_count").await?,
            );
            let cpu0 = process_cpu_s();
            let l = closed_loop(
                server.addr,
                clients,
                &req,
                a.seconds,
                Duration::from_millis(1),
            )
            .await?;
            // Server and clients: they share this process.
            let cores = (process_cpu_s() - cpu0) / l.wall.as_secs_f64();
            let (s1, n1) = (
                server.metric("dronedar_batch_size_sum").await?,
                server.metric("dronedar_batch_size_count").await?,
            );
            let rate = l.rate();
            let ratio = rate / c.crops_per_s;
            if rate > best.0 {
                best.0 = rate;
            }
            writeln!(
                md,
                "| {} | {clients} | {rate:.1} | {ratio:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {cores:.2} | {} |",
                c.batch,
                (s1 - s0) / (n1 - n0).max(1.0),
                ms(pct(&l.ok, 0.5)),
                ms(pct(&l.ok, 0.95)),
                ms(pct(&l.ok, 0.99)),
                l.shed + l.other_errors
            )?;
            rows.push(GridRow {
                batch: c.batch,
                clients,
                crops_per_s: rate,
                p50_ms: ms(pct(&l.ok, 0.5)),
                p99_ms: ms(pct(&l.ok, 0.99)),
                cores,
                errors: l.shed + l.other_errors,
            });
        }
        server.stop().await?;
    }
    best.1 = ceiling.iter().map(|c| c.crops_per_s).fold(0.0, f64::max);
    writeln!(
        md,
        "\nIn this grid: best server throughput {:.1} crops/s against the best raw ceiling {:.1} crops/s = {:.2} of the \
         ceiling, the two measured minutes apart; the next section measures the ratio with them taking turns.\n",
        best.0,
        best.1,
        best.0 / best.1
    )?;
    Ok(rows)
}
