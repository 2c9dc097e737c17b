//! Section "Model ceiling": the raw onnxruntime session with the server's
//! settings, fed ready tensors at each batch size in two passes; the better
//! pass is the ceiling the server end to end is a ratio to.

use std::fmt::Write as _;
use std::time::Duration;

use dronedar_server::{Config, model};

use crate::Args;
use crate::inproc::BoxError;
use crate::raw::{Ceiling, raw_run};
use crate::stats::{ms, pct};

pub(crate) fn model_ceiling(md: &mut String, a: &Args) -> Result<Vec<Ceiling>, BoxError> {
    let checked = model::check(&a.model)?;
    let mut cfg = Config::default().model;
    cfg.path = a.model.clone();
    let mut loaded = model::load(&cfg, &checked)?;
    let backend = loaded
        .backends
        .first_mut()
        .ok_or("the model loaded no session")?;
    let s = checked.contract.input_size as usize;
    let f = checked.contract.box_features.dim();
    writeln!(
        md,
        "## Model ceiling (raw onnxruntime session, no server)\n"
    )?;
    writeln!(
        md,
        "One session with the server's settings (`Config::default().model`: {} intra-op threads = onnxruntime's default), \
         fed ready tensors.\n",
        cfg.intra_threads
    )?;
    writeln!(
        md,
        "Each batch size is measured twice, in two passes over all sizes, {:.1} s each; the ceiling is the \
         better pass (this machine's cores are shared with other tenants, and a ceiling must not be \
         understated). Latencies are from the better pass.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| batch | crops/s pass 1 | crops/s pass 2 | ceiling crops/s | batch latency p50 (ms) | p95 (ms) |"
    )?;
    writeln!(md, "| ---: | ---: | ---: | ---: | ---: | ---: |")?;
    let mut passes: Vec<Vec<(f64, Vec<Duration>)>> = Vec::new();
    for _ in 0..2 {
        let mut pass = Vec::new();
        for &b in &a.batches {
            pass.push(raw_run(backend.as_mut(), b, s, f, a.seconds)?);
        }
        passes.push(pass);
    }
    let mut out = Vec::new();
    for (k, &b) in a.batches.iter().enumerate() {
        let (p1, p2) = (&passes[0][k], &passes[1][k]);
        let best = if p1.0 >= p2.0 { p1 } else { p2 };
        writeln!(
            md,
            "| {b} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            p1.0,
            p2.0,
            best.0,
            ms(pct(&best.1, 0.5)),
            ms(pct(&best.1, 0.95))
        )?;
        out.push(Ceiling {
            batch: b,
            crops_per_s: best.0,
        });
    }
    writeln!(md)?;
    Ok(out)
}
