//! Section "Python peer": `bench/peers/python/server.py` as a child
//! process, first checked to give the same answers, then DroneDAR and the
//! peer taking turns under the same load, with pre-cut crops and with 4K
//! frames (throughput, latency, and where each server's frame time goes).

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use dronedar_server::model;
use dronedar_server::proto::{self, Detection, EstimateRequest, RawImage, estimate_request};

use crate::Args;
use crate::inproc::{BoxError, Running, connect};
use crate::load::{Load, Stages, closed_loop};
use crate::requests::{PLACEMENTS, crop_request, frame_request, intrinsics_4k, jpegs_4k};
use crate::stats::{ms, pct};

/// The Python peer as a child process; killed on drop.
struct Peer {
    child: std::process::Child,
    addr: SocketAddr,
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Peer {
    async fn start(model: &std::path::Path) -> Result<Self, BoxError> {
        let setup = std::process::Command::new("bash")
            .arg("bench/peers/python/setup.sh")
            .stderr(std::process::Stdio::inherit())
            .output()?;
        if !setup.status.success() {
            return Err("bench/peers/python/setup.sh failed".into());
        }
        let python = String::from_utf8_lossy(&setup.stdout)
            .lines()
            .last()
            .ok_or("setup.sh printed no python")?
            .to_owned();
        // A free port: bind, read, release (the peer binds it right after).
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let child = std::process::Command::new(python)
            .args(["bench/peers/python/server.py", "--port", &port.to_string()])
            .arg("--model")
            .arg(model)
            .args(["--gen", ".cache/peer-gen"])
            .stdout(std::process::Stdio::null())
            .spawn()?;
        let peer = Self {
            child,
            addr: SocketAddr::from(([127, 0, 0, 1], port)),
        };
        let t = Instant::now();
        loop {
            if let Ok(mut c) = connect(peer.addr).await
                && c.estimate(crop_request(32)).await.is_ok()
            {
                break;
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err("the Python peer did not answer within 60 s".into());
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        Ok(peer)
    }
}

/// Pre-cut-crop rounds per client count, DroneDAR and the peer taking
/// turns; the median round is reported, so a neighbour's burst that lands
/// on one side of one round does not decide the ratio.
const PEER_ROUNDS: usize = 3;

/// `PEER_ROUNDS` rounds in which DroneDAR (`ours`) and the peer take
/// turns under the same load; sorted by ratio (ours ÷ peer), with every
/// round's ratio in run order as text.
async fn turns(
    ours: SocketAddr,
    theirs: SocketAddr,
    clients: usize,
    req: &EstimateRequest,
    seconds: f64,
) -> Result<(Vec<(f64, Load, Load)>, String), BoxError> {
    let mut rounds = Vec::new();
    for _ in 0..PEER_ROUNDS {
        let o = closed_loop(ours, clients, req, seconds, Duration::from_millis(1)).await?;
        let t = closed_loop(theirs, clients, req, seconds, Duration::from_millis(1)).await?;
        if o.other_errors + o.shed + t.other_errors + t.shed > 0 {
            return Err(format!(
                "{clients} clients: DroneDAR {} errors and {} shed, the peer {} errors and {} shed",
                o.other_errors, o.shed, t.other_errors, t.shed
            )
            .into());
        }
        rounds.push((o.rate() / t.rate().max(1e-9), o, t));
    }
    let each = rounds
        .iter()
        .map(|(r, _, _)| format!("{r:.2}"))
        .collect::<Vec<_>>()
        .join(" / ");
    rounds.sort_by(|x, y| x.0.total_cmp(&y.0));
    Ok((rounds, each))
}

pub(crate) async fn peer(md: &mut String, a: &Args) -> Result<(), BoxError> {
    let size = model::check(&a.model)?.contract.input_size;
    let peer = Peer::start(&a.model).await?;
    let server = Running::start(&a.model, |_| {}).await?;
    // Same answers first: one frame with four boxes through both.
    let frame: Vec<u8> = (0..640u32 * 480 * 3)
        .map(|i| (i * 17 % 253) as u8)
        .collect();
    let probe = EstimateRequest {
        camera_id: "agree".into(),
        image: Some(estimate_request::Image::Raw(RawImage {
            width: 640,
            height: 480,
            format: proto::PixelFormat::Rgb8 as i32,
            row_stride: 0,
            data: frame,
        })),
        detections: (0..4)
            .map(|i| Detection {
                detection_id: i.to_string(),
                x_min: 37.3 + 120.0 * i as f32,
                y_min: 51.6 + 80.0 * i as f32,
                width: 20.5 + 9.0 * i as f32,
                height: 12.25 + 5.0 * i as f32,
                ..Default::default()
            })
            .collect(),
        intrinsics: Some(intrinsics_4k()),
        ..Default::default()
    };
    let ours = server
        .client()
        .await?
        .estimate(probe.clone())
        .await?
        .into_inner();
    let theirs = connect(peer.addr)
        .await?
        .estimate(probe)
        .await?
        .into_inner();
    let max_rel = ours
        .estimates
        .iter()
        .zip(&theirs.estimates)
        .map(|(o, t)| ((o.range_ft - t.range_ft) / o.range_ft).abs())
        .fold(0.0f32, f32::max);
    writeln!(md, "## Python peer\n")?;
    writeln!(
        md,
        "`bench/peers/python/server.py`: grpcio thread-pool server (8 workers), one onnxruntime 1.31.1 session, \
         NumPy + Pillow preprocessing with the same semantics; each request's crops run as one batch. \
         Same model, same load generator, same cores; at each client count the two take turns, \
         {PEER_ROUNDS} rounds of {:.1} s each, and the row shows the round with the median ratio. Agreement check: one 640×480 frame \
         with 4 fractional boxes through both gives a largest relative range difference of {max_rel:.1e}.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| clients | DroneDAR crops/s | p50 / p99 (ms) | Python peer crops/s | p50 / p99 (ms) | DroneDAR ÷ peer, each round | median |"
    )?;
    writeln!(md, "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")?;
    let req = crop_request(size);
    for &clients in &a.concurrency {
        let (rounds, each) = turns(server.addr, peer.addr, clients, &req, a.seconds).await?;
        let (ratio, o, t) = &rounds[rounds.len() / 2];
        writeln!(
            md,
            "| {clients} | {:.1} | {:.1} / {:.1} | {:.1} | {:.1} / {:.1} | {each} | **{ratio:.2}** |",
            o.rate(),
            ms(pct(&o.ok, 0.5)),
            ms(pct(&o.ok, 0.99)),
            t.rate(),
            ms(pct(&t.ok, 0.5)),
            ms(pct(&t.ok, 0.99)),
        )?;
    }
    writeln!(md)?;
    peer_frames(md, a, server.addr, peer.addr).await?;
    server.stop().await?;
    drop(peer);
    Ok(())
}

/// Mean server-side milliseconds per frame from `timings` over `n`
/// sequential calls: decode + preprocess, inference, total.
async fn frame_stages(
    addr: SocketAddr,
    req: &EstimateRequest,
    n: usize,
) -> Result<[f64; 3], BoxError> {
    let st = Stages::measure(addr, req, 0.0, n).await?;
    let per = st.calls.max(1) as f64;
    Ok([
        (st.decode_ms + st.preprocess_ms) / per,
        st.inference_ms / per,
        st.total_ms / per,
    ])
}

/// 4K frames through both servers: what a detector pipeline that sends
/// whole frames gets, where decoding is most of the work that is not the
/// model's.
async fn peer_frames(
    md: &mut String,
    a: &Args,
    ours: SocketAddr,
    theirs: SocketAddr,
) -> Result<(), BoxError> {
    const CLIENTS: [usize; 3] = [1, 4, 16];
    const BOXES: [usize; 2] = [1, 4];
    let jpegs = jpegs_4k()?;
    let (_, mid) = PLACEMENTS[0];
    writeln!(
        md,
        "### 4K frames

The 3840×2160 JPEGs of the 4K section, boxes mid-frame, one frame per request: the \
         peer decodes the whole frame with Pillow and crops it (what a user would write), DroneDAR decodes the \
         rows its boxes need. Closed-loop clients; per cell the two servers take turns, {PEER_ROUNDS} rounds \
         of {:.0} s each, and the row shows the round with the median ratio.\n",
        a.seconds
    )?;
    writeln!(
        md,
        "| JPEG | boxes | clients | DroneDAR frames/s | p50 / p99 (ms) | Python peer frames/s | p50 / p99 (ms) | DroneDAR ÷ peer |"
    )?;
    writeln!(
        md,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    let mut stages = Vec::new();
    for (name, jpeg) in &jpegs {
        for boxes in BOXES {
            let req = frame_request(jpeg, &mid, boxes);
            for clients in CLIENTS {
                let (rounds, each) = turns(ours, theirs, clients, &req, a.seconds)
                    .await
                    .map_err(|e| format!("4K frames, {name}, {boxes} box(es): {e}"))?;
                let (ratio, o, t) = &rounds[rounds.len() / 2];
                writeln!(
                    md,
                    "| {name} | {boxes} | {clients} | {:.1} | {:.1} / {:.1} | {:.1} | {:.1} / {:.1} | {each} | **{ratio:.2}** |",
                    o.rate(),
                    ms(pct(&o.ok, 0.5)),
                    ms(pct(&o.ok, 0.99)),
                    t.rate(),
                    ms(pct(&t.ok, 0.5)),
                    ms(pct(&t.ok, 0.99)),
                )?;
            }
            let n = a.frames.max(3);
            stages.push((
                *name,
                boxes,
                frame_stages(ours, &req, n).await?,
                frame_stages(theirs, &req, n).await?,
            ));
        }
    }
    writeln!(
        md,
        "\nWhere a frame's server time goes, one client ({} sequential frames each, mean ms from each \
         server's `timings`; the peer's decode + preprocess is Pillow's decode, crop and resize and NumPy's \
         normalisation). Model share = inference ÷ server total.\n",
        a.frames.max(3)
    )?;
    writeln!(
        md,
        "| JPEG | boxes | DroneDAR decode + preprocess | inference | total | model share | peer decode + preprocess | inference | total | model share |"
    )?;
    writeln!(
        md,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    for (name, boxes, o, t) in stages {
        writeln!(
            md,
            "| {name} | {boxes} | {:.1} | {:.1} | {:.1} | {:.0} % | {:.1} | {:.1} | {:.1} | {:.0} % |",
            o[0],
            o[1],
            o[2],
            100.0 * o[1] / o[2].max(1e-9),
            t[0],
            t[1],
            t[2],
            100.0 * t[1] / t[2].max(1e-9),
        )?;
    }
    writeln!(md)?;
    Ok(())
}
