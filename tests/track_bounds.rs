//! The track filter's outputs through the real server (issue 35): no OK
//! answer carries a filtered range that is negative, non-finite or outside
//! the plausible span, a gap the filter cannot bridge restarts the track
//! and says so, and one track_id on two detections of a frame filters
//! neither.

mod common;

use common::*;
use dronedar_server::proto::{
    self, DetectionStatus, EstimateRequest, EstimateResponse, PixelFormat, RawImage, TrackUpdate,
};
use prost_types::Timestamp;

/// The frame the boxes refer to: 1920 px wide, so the pinhole model's
/// ranges span tens to hundreds of metres for boxes of a few pixels.
const FW: u32 = 1920;
const FH: u32 = 1080;

fn pinhole() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pinhole-hfov50.onnx")
}

fn at(t: f64) -> Timestamp {
    Timestamp {
        seconds: t.floor() as i64,
        nanos: ((t - t.floor()) * 1e9) as i32,
    }
}

/// A square box of side `side` px with a pre-cut 4×4 crop.
fn target(track: &str, side: f32) -> proto::Detection {
    proto::Detection {
        crop: Some(proto::Image {
            kind: Some(proto::image::Kind::Raw(RawImage {
                width: 4,
                height: 4,
                format: PixelFormat::Rgb8 as i32,
                row_stride: 0,
                data: raw_frame(4, 4),
            })),
        }),
        ..detection(track, 900.0, 500.0, side, side)
    }
}

fn frame(t: f64, detections: Vec<proto::Detection>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "cam".into(),
        capture_time: Some(at(t)),
        frame_width: FW,
        frame_height: FH,
        detections,
        ..Default::default()
    }
}

/// The side of the box the pinhole model ranges at `range_m`: its range
/// is inversely proportional to a square box's side.
struct Ruler {
    metres_px: f64,
}

impl Ruler {
    async fn new(server: &TestServer) -> Self {
        let r = server
            .client()
            .await
            .estimate(frame(0.0, vec![target("x", 10.0)]))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.estimates[0].status, DetectionStatus::Ok as i32);
        Self {
            metres_px: 10.0 * f64::from(r.estimates[0].range_m),
        }
    }

    fn side(&self, range_m: f64) -> f32 {
        (self.metres_px / range_m) as f32
    }
}

fn update(e: &proto::RangeEstimate) -> TrackUpdate {
    TrackUpdate::try_from(e.track_update).unwrap()
}

#[tokio::test]
async fn no_ok_answer_has_a_filtered_range_outside_the_span_over_gaps_and_ramps() {
    let server = TestServer::start(config(pinhole())).await;
    let ruler = Ruler::new(&server).await;
    // The pinhole model records no training range: its plausible span is
    // the fallback bounds, in metres.
    let limits = dronedar_server::Limits::default();
    let m = dronedar_core::units::METRES_PER_FOOT;
    let (lo, hi) = (
        (limits.fallback_min_range_ft * m) as f32,
        (limits.fallback_max_range_ft * m) as f32,
    );
    let (mut answered, mut restarts) = (0, 0);
    let mut lowest = f32::INFINITY;
    // Ramps at 10 fps, approaching and receding, then one frame after a
    // gap inside max_time_jump_s (5 s), at a range far from the prediction.
    for (from, to, secs) in [(400.0, 40.0, 6.0), (600.0, 30.0, 2.0), (40.0, 400.0, 3.0)] {
        for gap in [0.5, 2.0, 4.9] {
            for after in [400.0, 35.0] {
                let n = (secs * 10.0) as usize;
                let mut reqs: Vec<_> = (0..=n)
                    .map(|i| {
                        let t = i as f64 / 10.0;
                        let r = from + (to - from) * t / secs;
                        frame(100.0 + t, vec![target("a", ruler.side(r))])
                    })
                    .collect();
                reqs.push(frame(
                    100.0 + secs + gap,
                    vec![target("a", ruler.side(after))],
                ));
                let got: Vec<EstimateResponse> = server.stream(reqs).await;
                assert_eq!(got.len(), n + 2);
                for r in &got {
                    let e = &r.estimates[0];
                    assert_eq!(e.status, DetectionStatus::Ok as i32, "{}", e.status_message);
                    let f = e
                        .filtered_range_m
                        .expect("a tracked OK detection is filtered");
                    let v = e.filtered_range_variance_m2.unwrap();
                    assert!(
                        f.is_finite() && f >= lo && f <= hi && v.is_finite() && v > 0.0,
                        "{from}→{to} m in {secs} s, gap {gap} s, then {after} m: filtered {f} m, {v} m²"
                    );
                    lowest = lowest.min(f);
                    answered += 1;
                }
                let last = &got.last().unwrap().estimates[0];
                if update(last) == TrackUpdate::Restarted {
                    restarts += 1;
                    assert_eq!(last.filtered_range_m, Some(last.range_m));
                    assert!(
                        last.track_message.contains("restarted"),
                        "{}",
                        last.track_message
                    );
                }
                // Issue 35's case: -64.4 m before the bound.
                if (from, to, gap, after) == (400.0, 40.0, 4.9, 400.0) {
                    assert_eq!(update(last), TrackUpdate::Restarted, "{last:?}");
                }
            }
        }
    }
    println!(
        "{answered} OK answers over 18 ramps and gaps: lowest filtered range {lowest:.1} m, \
         {restarts} restarts"
    );
    server.stop().await.unwrap();
}

#[tokio::test]
async fn one_track_id_on_two_detections_filters_neither() {
    let server = TestServer::start(config(pinhole())).await;
    let ruler = Ruler::new(&server).await;
    let reqs: Vec<_> = (0..50)
        .map(|i| {
            let t = f64::from(i) / 10.0;
            let mut near = target("a", ruler.side(100.0));
            let mut far = target("a", ruler.side(400.0));
            near.track_id = "same".into();
            far.track_id = "same".into();
            // Box order alternates: it must not matter.
            let dets = if i % 2 == 0 {
                vec![near, far]
            } else {
                vec![far, near]
            };
            frame(t, dets)
        })
        .collect();
    let got = server.stream(reqs).await;
    for r in &got {
        for e in &r.estimates {
            assert_eq!(e.status, DetectionStatus::Ok as i32);
            assert_eq!(update(e), TrackUpdate::NotFiltered);
            assert!(
                e.track_message.contains("2 detections"),
                "{}",
                e.track_message
            );
            assert_eq!(e.filtered_range_m, None);
            assert_eq!(e.filtered_range_variance_m2, None);
        }
        let mut raw: Vec<f32> = r.estimates.iter().map(|e| e.range_m).collect();
        raw.sort_by(f32::total_cmp);
        assert!(
            (raw[0] - 100.0).abs() < 1.0 && (raw[1] - 400.0).abs() < 4.0,
            "{raw:?}"
        );
    }
    println!(
        "50 frames with one track_id on targets at 100 m and 400 m: each answered its raw range, neither filtered"
    );
    server.stop().await.unwrap();
}
