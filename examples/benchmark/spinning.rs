//! Section "onnxruntime intra-op spinning": the client grid of pre-cut
//! crops with `model.intra_op_spinning` on and off.

use std::fmt::Write as _;
use std::time::Duration;

use dronedar_server::{Config, model};

use crate::Args;
use crate::inproc::{BoxError, Running};
use crate::load::closed_loop;
use crate::requests::crop_request;
use crate::stats::{ms, pct};

pub(crate) async fn spinning(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let req = crop_request(size);
    writeln!(md, "## onnxruntime intra-op spinning\n")?;
    writeln!(
        md,
        "`model.intra_op_spinning` on and off, otherwise default settings (the default is `{}`), \
         one pre-cut crop per request.\n",
        Config::default().model.intra_op_spinning
    )?;
    writeln!(
        md,
        "| spinning | clients | crops/s | p50 (ms) | p95 (ms) | p99 (ms) |"
    )?;
    writeln!(md, "| --- | ---: | ---: | ---: | ---: | ---: |")?;
    for spin in [true, false] {
        let server = Running::start(&a.model, |cfg| cfg.model.intra_op_spinning = spin).await?;
        for &clients in &a.concurrency {
            let l = closed_loop(
                server.addr,
                clients,
                &req,
                a.seconds,
                Duration::from_millis(1),
            )
            .await?;
            writeln!(
                md,
                "| {} | {clients} | {:.1} | {:.1} | {:.1} | {:.1} |",
                if spin { "on" } else { "off" },
                l.rate(),
                ms(pct(&l.ok, 0.5)),
                ms(pct(&l.ok, 0.95)),
                ms(pct(&l.ok, 0.99))
            )?;
        }
        server.stop().await?;
    }
    writeln!(md)?;
    Ok(())
}
