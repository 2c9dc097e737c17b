//! Section "Sizing summary": what an operator sizes a deployment by, per
//! model, taken from the figures the other sections measured in this run
//! (the ceiling, the end-to-end grid at the default max batch size, one
//! client's ratio, saturation). The same block replaces the one between
//! the markers in docs/OPERATIONS.md (`--operations`), so that section is
//! regenerated, never typed.

use std::fmt::Write as _;
use std::path::Path;

use dronedar_server::Config;

use crate::inproc::BoxError;

/// One cell of the end-to-end grid.
pub(crate) struct GridRow {
    pub(crate) batch: usize,
    pub(crate) clients: usize,
    pub(crate) crops_per_s: f64,
    pub(crate) p50_ms: f64,
    pub(crate) p99_ms: f64,
    /// CPU cores this process kept busy (server and load clients).
    pub(crate) cores: f64,
    pub(crate) errors: usize,
}

/// What one model's run measured, for the summary.
#[derive(Default)]
pub(crate) struct Sizing {
    pub(crate) model: String,
    pub(crate) input_size: u32,
    /// Raw session crops/s at batch 1, and the best over batch sizes.
    pub(crate) ceiling_b1: Option<f64>,
    pub(crate) ceiling_best: Option<(usize, f64)>,
    pub(crate) grid: Vec<GridRow>,
    /// One sequential client's crops/s ÷ the raw session's at batch 1.
    pub(crate) one_client: Option<f64>,
    /// (max batch, median ratio, lowest round) of the saturation rounds.
    pub(crate) saturation: Vec<(usize, f64, f64)>,
}

const BEGIN: &str = "<!-- sizing:begin (written by `make bench`; edits here are overwritten) -->";
const END: &str = "<!-- sizing:end -->";

/// The summary for every model measured, as Markdown.
pub(crate) fn summary(all: &[Sizing], cores: usize) -> Result<String, BoxError> {
    let mut md = String::new();
    let default_batch = Config::default().batching.max_batch_size;
    writeln!(
        md,
        "Per model, from this run of `make bench` on {cores} cores: one instance, loopback, one pre-cut \
         crop per request, the load's clients in the server's process (so the CPU figure counts both). \
         Rows: the default `max_batch_size` ({default_batch}).\n"
    )?;
    for s in all {
        writeln!(md, "**`{}`** ({}² crops)\n", s.model, s.input_size)?;
        let rows: Vec<&GridRow> = s.grid.iter().filter(|r| r.batch == default_batch).collect();
        if !rows.is_empty() {
            writeln!(
                md,
                "| clients | crops/s | p50 (ms) | p99 (ms) | CPU cores busy | crops/s per busy core | errors |"
            )?;
            writeln!(md, "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")?;
            for r in rows {
                writeln!(
                    md,
                    "| {} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} | {} |",
                    r.clients,
                    r.crops_per_s,
                    r.p50_ms,
                    r.p99_ms,
                    r.cores,
                    r.crops_per_s / r.cores.max(1e-9),
                    r.errors
                )?;
            }
            writeln!(md)?;
        }
        let mut facts = Vec::new();
        if let Some(b1) = s.ceiling_b1 {
            facts.push(format!("raw session {b1:.1} crops/s at batch 1"));
        }
        if let Some((b, best)) = s.ceiling_best {
            facts.push(format!(
                "{best:.1} at its best batch ({b}), {:.1} per core",
                best / cores.max(1) as f64
            ));
        }
        if let Some(r) = s.one_client {
            facts.push(format!(
                "one sequential client gets {r:.2} of the raw batch-1 rate"
            ));
        }
        for (b, median, min) in &s.saturation {
            facts.push(format!(
                "saturated at max batch {b}: {median:.2} of the raw session beside it (lowest round {min:.2})"
            ));
        }
        if !facts.is_empty() {
            writeln!(md, "{}.\n", facts.join("; "))?;
        }
    }
    Ok(md)
}

/// Replaces the text between the sizing markers of `path` with `block`.
pub(crate) fn splice(path: &Path, block: &str) -> Result<(), BoxError> {
    let text = std::fs::read_to_string(path)?;
    let (Some(b), Some(e)) = (text.find(BEGIN), text.find(END)) else {
        return Err(format!("{}: no sizing markers ({BEGIN} … {END})", path.display()).into());
    };
    if e < b {
        return Err(format!("{}: the sizing markers are out of order", path.display()).into());
    }
    let out = format!("{}{BEGIN}\n\n{block}{}", &text[..b], &text[e..]);
    std::fs::write(path, out)?;
    Ok(())
}
