//! The report's heading: the command and revision it was produced by
//! (marked when the tree has uncommitted changes other than the report),
//! the machine, onnxruntime's library and the model served.

use std::fmt::Write as _;

use dronedar_server::model;

use crate::Args;
use crate::host::proc_kib;
use crate::inproc::BoxError;

pub(crate) fn header(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mem_gib = proc_kib("/proc/meminfo", "MemTotal:").map_or(0.0, |k| k as f64 / 1048576.0);
    let rev = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_else(|| "unknown".into());
    // The report being rewritten does not make the tree dirty.
    let mut status = std::process::Command::new("git");
    status.args(["status", "--porcelain", "--untracked-files=no", "--", "."]);
    if let Some(out) = &a.out {
        status.arg(format!(":(exclude){}", out.display()));
    }
    let dirty = status.output().ok().is_some_and(|o| !o.stdout.is_empty());
    let rev = if dirty {
        format!("{rev} with uncommitted changes")
    } else {
        rev
    };
    writeln!(md, "# DroneDAR benchmarks\n")?;
    writeln!(
        md,
        "Produced by `{}` at revision `{rev}`.\n",
        std::env::args().collect::<Vec<_>>().join(" ")
    )?;
    writeln!(
        md,
        "Machine: {cpu}, {cores} cores visible, {mem_gib:.0} GiB RAM; onnxruntime from `{}`, \
         CPU execution provider.\n",
        std::env::var("ORT_DYLIB_PATH").unwrap_or_default(),
    )?;
    let names = a
        .models
        .iter()
        .map(|m| format!("`{}`", m.display()))
        .collect::<Vec<_>>()
        .join(", then ");
    writeln!(
        md,
        "Models, each through every section below that depends on the model: {names}. Faults, hostile \
         clients and inline preparation measure the server's own limits and run once, on the first. \
         Every request carries camera intrinsics (a 3840×2160 frame, 65° HFOV): a model whose box \
         features need a focal length uses them, the others ignore them.\n"
    )?;
    Ok(())
}

/// The heading of one model's part of the report.
pub(crate) fn model_heading(md: &mut String, a: &Args, n: usize) -> Result<(), BoxError> {
    let checked = model::check(&a.model)?;
    let c = &checked.contract;
    writeln!(
        md,
        "# Model {n}: `{}`\n\n{} {} ({}, {}² crops, box features `{}`).\n",
        a.model.display(),
        c.name,
        c.version,
        c.architecture,
        c.input_size,
        c.box_features.name()
    )?;
    Ok(())
}
