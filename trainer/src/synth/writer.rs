//! Writing a flight out in the LRDDv3 layout: JPEG frames, YOLO labels
//! (optionally jittered like an annotator's) and the metadata CSV with the
//! generator's truths, the flight's style families and its airframe class.

use std::path::Path;

use dronedar_core::geometry::FrameSize;
use indicatif::ProgressBar;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::config::{
    SynthConfig, flight_names, flight_split, shifted_flight_names, unseen_class_flight_names,
};
use super::flight::{FlightPlan, render_frame};
use super::style::Pool;
use crate::dataset::Split;
use crate::dataset::labels::YoloBox;
use crate::dataset::layout;
use crate::error::{Error, Result};

/// Writes flight `k` of `pool` into the root `out`; returns how many rows
/// got a NaN distance.
pub(super) fn write_flight(
    out: &Path,
    cfg: &SynthConfig,
    k: u32,
    pool: Pool,
    progress: Option<&ProgressBar>,
) -> Result<u64> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    // Shifted and unseen-class flights have streams of their own, so adding
    // them leaves the in-distribution flights as they were.
    rng.set_stream(u64::from(k) | (pool.index() << 32));
    let plan = match &cfg.styles {
        None => FlightPlan::new(cfg, &mut rng),
        Some(styles) => {
            let style = styles.draw(pool, &mut rng);
            FlightPlan::styled(cfg, style, &mut rng)?
        }
    };
    let val_or_test = if k.is_multiple_of(2) {
        Split::Val
    } else {
        Split::Test
    };
    let (split, (date, flight)) = match pool {
        Pool::Training => (flight_split(k), flight_names(k)),
        Pool::Shifted => (val_or_test, shifted_flight_names(k)),
        Pool::UnseenClass => (val_or_test, unseen_class_flight_names(k)),
    };
    let dir = layout::flight_dir(out, split, &date, &flight);
    let (images, labels) = (dir.join("images"), dir.join("labels"));
    let meta_path = layout::metadata_path(out, split, &date, &flight);
    for d in [
        &images,
        &labels,
        &meta_path.parent().unwrap_or(out).to_path_buf(),
    ] {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let csv_err = |e: csv::Error| Error::Csv {
        path: meta_path.clone(),
        line: 0,
        reason: e.to_string(),
    };
    let mut csv = csv::Writer::from_path(&meta_path).map_err(csv_err)?;
    csv.write_record([
        "img_name",
        "distance_3d_ft",
        "span_m",
        "focal_px",
        "airframe",
        "yaw_deg",
        "weather",
        "true_x_min",
        "true_y_min",
        "true_width",
        "true_height",
        "jpeg_quality",
        "airframe_family",
        "background",
        "lighting",
        "sensor",
        "camera",
        crate::dataset::metadata::CLASS,
    ])
    .map_err(csv_err)?;
    let (width, height) = (plan.camera.width, plan.camera.height);
    let frame = FrameSize::new(width, height).map_err(|e| Error::core(&dir, e))?;
    let jitter = Normal::new(0.0, 1.0).map_err(|e| Error::Argument(e.to_string()))?;
    let mut nan_rows = 0;
    for i in 0..cfg.frames_per_flight {
        let f = render_frame(&plan, i, cfg.fps);
        let (rgb, quality) = plan.develop(f.rgb, &mut rng);
        let name = format!("frame_{i:05}.jpg");
        let img_path = images.join(&name);
        let jpeg = plan.encode(&rgb, quality).map_err(|reason| Error::Encode {
            path: img_path.clone(),
            reason,
        })?;
        std::fs::write(&img_path, jpeg).map_err(|e| Error::io(&img_path, e))?;
        let label_path = labels.join(format!("frame_{i:05}.txt"));
        let mut label = String::new();
        let truth = f.extent.unwrap_or([0.0; 4]);
        if let Some([x0, y0, x1, y1]) = f.extent {
            let (w, h) = (x1 - x0, y1 - y0);
            let size = w.max(h);
            let mut e = |v: f64| v + cfg.box_noise * size * jitter.sample(&mut rng);
            let (nx0, ny0, nx1, ny1) = (e(x0), e(y0), e(x1), e(y1));
            let (nx0, nx1) = (nx0.min(nx1 - 1.0), nx1.max(nx0 + 1.0));
            let (ny0, ny1) = (ny0.min(ny1 - 1.0), ny1.max(ny0 + 1.0));
            label = YoloBox::from_px(0, nx0, ny0, nx1 - nx0, ny1 - ny0, frame).to_line() + "\n";
        }
        std::fs::write(&label_path, label).map_err(|e| Error::io(&label_path, e))?;
        let distance = if rng.random_bool(cfg.nan_rate) {
            nan_rows += 1;
            "nan".to_owned()
        } else {
            format!("{:.3}", f.range_ft)
        };
        csv.write_record([
            name,
            distance,
            format!("{:.4}", plan.drone.span_m),
            format!("{:.3}", plan.camera.focal_px),
            plan.drone.name.to_owned(),
            format!("{:.1}", f.yaw_deg),
            plan.weather().to_owned(),
            format!("{:.3}", truth[0]),
            format!("{:.3}", truth[1]),
            format!("{:.3}", truth[2] - truth[0]),
            format!("{:.3}", truth[3] - truth[1]),
            quality.to_string(),
            plan.style.airframe.to_owned(),
            plan.style.background.to_owned(),
            plan.style.lighting.to_owned(),
            plan.style.sensor.to_owned(),
            plan.style.camera.to_owned(),
            plan.drone.class.to_owned(),
        ])
        .map_err(csv_err)?;
        if let Some(p) = progress {
            p.inc(1);
        }
    }
    csv.flush().map_err(|e| Error::io(&meta_path, e))?;
    Ok(nan_rows)
}
