//! `dronedar-client`: send one image file and its boxes to a DroneDAR server
//! and print the ranges. A worked example of the API as much as a tool.
//!
//!     dronedar-client --image frame.jpg --box 1800,1000,40,22 --box 10,10,30,20
//!     dronedar-client --image frame.jpg --hfov-deg 50 --box 1800,1000,40,22 --span-m 0.35

use std::process::ExitCode;

use clap::Parser;
use dronedar_server::proto::{
    self, CameraIntrinsics, Detection, DetectionStatus, EncodedImage, EstimateRequest,
    GetModelInfoRequest, estimate_request::Image, ranging_client::RangingClient,
};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Ask a DroneDAR server for the range of boxes in an image"
)]
struct Args {
    /// Server address.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    addr: String,
    /// JPEG or PNG frame.
    #[arg(long)]
    image: std::path::PathBuf,
    /// A box as x_min,y_min,width,height in frame pixels; repeat for more.
    #[arg(long = "box", value_parser = parse_box, required = true)]
    boxes: Vec<[f32; 4]>,
    /// Camera id to send.
    #[arg(long, default_value = "cli")]
    camera_id: String,
    /// Focal length along x in pixels, sent as the request's intrinsics
    /// (principal point at the image centre). Models that range from the
    /// box's angular size need one (GetModelInfo: needs_focal_length)
    /// unless the server's camera table knows --camera-id.
    #[arg(long, conflicts_with = "hfov_deg")]
    fx: Option<f64>,
    /// Focal length along y in pixels; defaults to --fx (square pixels).
    #[arg(long, requires = "fx")]
    fy: Option<f64>,
    /// Horizontal field of view in degrees instead of --fx: the focal
    /// length follows from the image's width.
    #[arg(long)]
    hfov_deg: Option<f64>,
    /// The target's known span in metres (tip to tip, or wing span): once
    /// for every box, or once per --box in order. It wins over the
    /// server's class table and the model's prior span.
    #[arg(long = "span-m")]
    spans_m: Vec<f32>,
    /// The detector's class id (0 is a class): once for every box, or once
    /// per --box. The server's [classes.<id>] table gives its span.
    #[arg(long = "class-id")]
    class_ids: Vec<u32>,
    /// Also print the model's description.
    #[arg(long)]
    info: bool,
}

/// `values` for box `i` of `n`: none, one for all, or one per box.
fn per_box<T: Copy>(flag: &str, values: &[T], n: usize) -> Result<Vec<Option<T>>, String> {
    match values.len() {
        0 => Ok(vec![None; n]),
        1 => Ok(vec![Some(values[0]); n]),
        k if k == n => Ok(values.iter().copied().map(Some).collect()),
        k => Err(format!(
            "{flag} is given {k} times for {n} boxes: give it once for every box or once per --box"
        )),
    }
}

fn span_source(e: &proto::RangeEstimate) -> String {
    let source = proto::SpanSource::try_from(e.span_source)
        .map_or("?", |s| s.as_str_name().trim_start_matches("SPAN_SOURCE_"));
    match e.span_m_used {
        Some(s) => format!("{s:.3} {source}"),
        None => source.to_owned(),
    }
}

fn parse_box(s: &str) -> Result<[f32; 4], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<Result<_, _>>()?;
    <[f32; 4]>::try_from(v).map_err(|v| format!("expected 4 numbers x,y,w,h, got {}", v.len()))
}

/// The request's intrinsics from --fx/--fy or --hfov-deg, with the image
/// size (read from its header) for the principal point and the fov.
fn intrinsics(args: &Args, data: &[u8]) -> Result<Option<CameraIntrinsics>, String> {
    if args.fx.is_none() && args.hfov_deg.is_none() {
        return Ok(None);
    }
    let (w, h) = dronedar_core::decode::dimensions(data)
        .map_err(|e| format!("{}: {e}", args.image.display()))?;
    let (w, h) = (f64::from(w), f64::from(h));
    let fx = match (args.fx, args.hfov_deg) {
        (Some(fx), _) => fx,
        (None, Some(d)) if d > 0.0 && d < 180.0 => w / 2.0 / (d.to_radians() / 2.0).tan(),
        (None, Some(d)) => return Err(format!("--hfov-deg must be in (0, 180), got {d}")),
        (None, None) => return Ok(None),
    };
    Ok(Some(CameraIntrinsics {
        fx,
        fy: args.fy.unwrap_or(fx),
        cx: w / 2.0,
        cy: h / 2.0,
    }))
}

async fn run(args: Args) -> Result<(), String> {
    let data = std::fs::read(&args.image).map_err(|e| format!("{}: {e}", args.image.display()))?;
    let intrinsics = intrinsics(&args, &data)?;
    let mut client = RangingClient::connect(args.addr.clone())
        .await
        .map_err(|e| format!("cannot connect to {}: {e}", args.addr))?
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    if args.info {
        let info = client
            .get_model_info(GetModelInfoRequest {})
            .await
            .map_err(|s| format!("GetModelInfo: {}", s.message()))?
            .into_inner();
        println!(
            "model {} {} ({}, {}px, {}, {})",
            info.name,
            info.version,
            info.architecture,
            info.input_size,
            info.box_features,
            info.execution_provider
        );
        match info.prior_span_m {
            Some(p) => println!(
                "answers scale with the target's span: --span-m, else the class table, else {p} m"
            ),
            None => println!("the model takes no span: --span-m and --class-id change nothing"),
        }
        for c in &info.classes {
            println!(
                "class {}: {} {} m (spread {})",
                c.class_id, c.name, c.span_m, c.span_spread
            );
        }
        if info.needs_focal_length {
            println!(
                "the model ranges from angular size: send --fx or --hfov-deg unless the \
                 server's [cameras.<id>] table knows this camera ({})",
                if info.camera_ids.is_empty() {
                    "the table is empty".to_owned()
                } else {
                    format!("it knows {}", info.camera_ids.join(", "))
                }
            );
        }
    }
    let n = args.boxes.len();
    let spans = per_box("--span-m", &args.spans_m, n)?;
    let classes = per_box("--class-id", &args.class_ids, n)?;
    let detections = args
        .boxes
        .iter()
        .enumerate()
        .map(|(i, b)| Detection {
            detection_id: i.to_string(),
            x_min: b[0],
            y_min: b[1],
            width: b[2],
            height: b[3],
            span_m: spans[i],
            class_id: classes[i],
            ..Default::default()
        })
        .collect();
    let resp = client
        .estimate(EstimateRequest {
            camera_id: args.camera_id,
            image: Some(Image::Encoded(EncodedImage { data })),
            detections,
            intrinsics,
            ..Default::default()
        })
        .await
        .map_err(|s| format!("{:?}: {}", s.code(), s.message()))?
        .into_inner();
    println!("detection  range_m   range_ft  sigma_m  span_m    status");
    for e in resp.estimates {
        if e.status == DetectionStatus::Ok as i32 {
            let sigma = e
                .range_variance_m2
                .map_or_else(|| "-".to_owned(), |v| format!("{:.2}", v.sqrt()));
            let note = if e.span_message.is_empty() {
                String::new()
            } else {
                format!(" ({})", e.span_message)
            };
            println!(
                "{:<10} {:<9.2} {:<9.2} {:<8} {:<9} OK{note}",
                e.detection_id,
                e.range_m,
                e.range_ft,
                sigma,
                span_source(&e)
            );
        } else {
            println!(
                "{:<10} -         -         -        -         {}",
                e.detection_id, e.status_message
            );
        }
    }
    if let Some(t) = resp.timings {
        println!(
            "timings µs: decode {} preprocess {} queue {} inference {} total {}",
            t.decode_us, t.preprocess_us, t.queue_us, t.inference_us, t.total_us
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("dronedar-client: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(args)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dronedar-client: {e}");
            ExitCode::FAILURE
        }
    }
}
