//! Field calibration through the real server: truth reports
//! (`ReportTruth`) for answered detections calibrate the later answers of
//! their camera only; bad reports (unknown, expired, duplicate, not
//! finite, over-long ids, not allowed) change nothing and say why (a
//! flood of them: `calibration_flood.rs`); `ResetCalibration` forgets a
//! camera; `GetModelInfo` and the
//! metrics show each camera's factor.

mod calibration_fixture;
mod common;

use calibration_fixture::{ASSUMED_SPAN_M, MEAN_SPAN_M, pinhole, report, request, served, target};
use common::{TestServer, config};
use dronedar_server::proto::{
    self, DetectionStatus, GetModelInfoRequest, ResetCalibrationRequest, TruthReport, TruthStatus,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn truths_for_the_first_flights_calibrate_the_rest_of_that_camera() {
    let mut cfg = served(config(pinhole()));
    cfg.calibration.min_reports = 5;
    let server = TestServer::start(cfg).await;
    let mut client = server.client().await;
    // First half: 40 answers of camera "mast", each reported.
    for i in 0..40u64 {
        let (truth, w) = target(i);
        let r = client
            .estimate(request("mast", i, w, None))
            .await
            .unwrap()
            .into_inner();
        let e = &r.estimates[0];
        assert_eq!(e.status, DetectionStatus::Ok as i32, "{e:?}");
        assert_eq!(e.calibration_factor.is_some(), i >= 5, "{i}: {e:?}");
        let ack = client
            .report_truth(report("mast", i, truth))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(ack.status, TruthStatus::Accepted as i32, "{ack:?}");
    }
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    let mast = info
        .calibrations
        .iter()
        .find(|c| c.camera_id == "mast")
        .expect("mast has a calibration");
    println!(
        "camera mast: factor {:.4} (σ of ln {:.4}) after {} reports; the prior's bias is {:.4}",
        mast.factor,
        mast.log_sigma,
        mast.reports,
        MEAN_SPAN_M / ASSUMED_SPAN_M
    );
    assert!(mast.applied && mast.reports == 40);
    assert!(
        (mast.factor - MEAN_SPAN_M / ASSUMED_SPAN_M).abs() < 0.03,
        "{mast:?}"
    );

    // Second half, 60 new targets: calibrated (mast), the same answers
    // uncalibrated (a camera with no reports) and the pinhole told the true
    // mean span.
    let (mut cal, mut raw, mut told) = (0.0, 0.0, 0.0);
    let n = 60;
    for i in 100..100 + n {
        let (truth, w) = target(i);
        let answer = |camera: &'static str, span: Option<f32>| {
            let mut client = client.clone();
            async move {
                let r = client
                    .estimate(request(camera, i, w, span))
                    .await
                    .unwrap()
                    .into_inner();
                (
                    f64::from(r.estimates[0].range_m),
                    r.estimates[0].calibration_factor,
                )
            }
        };
        let (c, factor) = answer("mast", None).await;
        assert!(factor.is_some());
        let (u, none) = answer("gate", None).await;
        assert_eq!(none, None);
        let (t, _) = answer("told", Some(MEAN_SPAN_M as f32)).await;
        cal += (c - truth).abs();
        raw += (u - truth).abs();
        told += (t - truth).abs();
    }
    let (cal, raw, told) = (cal / n as f64, raw / n as f64, told / n as f64);
    println!(
        "second half MAE: calibrated {cal:.2} m, uncalibrated {raw:.2} m ({:.3} ×), \
         pinhole told the true mean span {told:.2} m ({:.3} ×)",
        cal / raw,
        cal / told
    );
    assert!(cal <= 0.75 * raw, "{cal} vs {raw}");
    // The calibrated pinhole is the pinhole at the span the reports
    // measured, so it lands on the one told the true mean, within the
    // factor's own error.
    assert!(cal <= told, "{cal} vs {told}");

    let text = server.metrics().await;
    assert!(
        text.lines()
            .any(|l| l.starts_with("dronedar_calibration_factor{camera_id=\"mast\"}")),
        "{text}"
    );
    assert!(
        common::metric_sum(
            &text,
            "dronedar_truth_reports_total{status=\"TRUTH_STATUS_ACCEPTED\"}"
        ) >= 40.0
    );

    // Reset: mast answers uncalibrated again.
    let reset = client
        .reset_calibration(ResetCalibrationRequest {
            camera_id: "mast".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!reset.applied && reset.reports == 0);
    let (_, w) = target(500);
    let r = client
        .estimate(request("mast", 500, w, None))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.estimates[0].calibration_factor, None);
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_reports_say_why_and_change_nothing() {
    let mut cfg = served(config(pinhole()));
    cfg.calibration.min_reports = 1;
    cfg.calibration.window_s = 0.5;
    let server = TestServer::start(cfg).await;
    let mut client = server.client().await;
    let (_, w) = target(1);
    client.estimate(request("mast", 1, w, None)).await.unwrap();
    let status = |ack: proto::TruthAck| TruthStatus::try_from(ack.status).unwrap();
    let reporter = client.clone();
    let send = |r: TruthReport| {
        let mut client = reporter.clone();
        async move { client.report_truth(r).await }
    };
    // Unknown detection, wrong frame, unknown camera.
    for r in [
        TruthReport {
            detection_id: "nope".into(),
            ..report("mast", 1, 50.0)
        },
        report("mast", 2, 50.0),
        report("elsewhere", 1, 50.0),
    ] {
        let ack = send(r).await.unwrap().into_inner();
        assert_eq!(status(ack.clone()), TruthStatus::NoMatch, "{ack:?}");
        assert!(ack.message.contains("window"), "{ack:?}");
    }
    for (range_m, sigma) in [
        (f64::NAN, 1.0),
        (f64::INFINITY, 1.0),
        (-3.0, 1.0),
        (50.0, 0.0),
    ] {
        let ack = send(TruthReport {
            range_sigma_m: sigma,
            ..report("mast", 1, range_m)
        })
        .await
        .unwrap()
        .into_inner();
        assert_eq!(status(ack.clone()), TruthStatus::Invalid, "{ack:?}");
    }
    let e = send(TruthReport {
        source: "x".repeat(300),
        ..report("mast", 1, 50.0)
    })
    .await
    .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    // None of that made state.
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(info.calibrations.is_empty(), "{info:?}");
    // The real one counts once.
    let ack = send(report("mast", 1, 50.0)).await.unwrap().into_inner();
    assert_eq!(status(ack.clone()), TruthStatus::Accepted, "{ack:?}");
    let ack = send(report("mast", 1, 50.0)).await.unwrap().into_inner();
    assert_eq!(status(ack.clone()), TruthStatus::Duplicate, "{ack:?}");
    assert_eq!(ack.calibration.unwrap().reports, 1);
    // Expired: answered, then reported after calibration.window_s.
    client.estimate(request("mast", 3, w, None)).await.unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(800)).await;
    let ack = send(report("mast", 3, 50.0)).await.unwrap().into_inner();
    assert_eq!(status(ack.clone()), TruthStatus::NoMatch, "{ack:?}");
    assert_eq!(ack.calibration.unwrap().reports, 1);
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_tokens_only_a_listed_bearer_token_may_report_or_reset() {
    let mut cfg = served(config(pinhole()));
    cfg.calibration.report_tokens = dronedar_server::Tokens(vec!["field-radar-token-0001".into()]);
    let server = TestServer::start(cfg).await;
    let mut client = server.client().await;
    let (_, w) = target(1);
    client.estimate(request("mast", 1, w, None)).await.unwrap();
    let with = |token: Option<&str>, r: TruthReport| {
        let mut req = tonic::Request::new(r);
        if let Some(t) = token {
            req.metadata_mut()
                .insert("authorization", format!("Bearer {t}").parse().unwrap());
        }
        req
    };
    // A loopback caller without a token is no longer enough.
    for token in [
        None,
        Some("field-radar-token-0002"),
        Some("field-radar-token-000"),
    ] {
        let e = client
            .report_truth(with(token, report("mast", 1, 50.0)))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{token:?}: {e:?}");
        assert!(!e.message().contains("field-radar-token"), "{e:?}");
    }
    let e = client
        .reset_calibration(ResetCalibrationRequest {
            camera_id: "mast".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied);
    let ack = client
        .report_truth(with(
            Some("field-radar-token-0001"),
            report("mast", 1, 50.0),
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ack.status, TruthStatus::Accepted as i32, "{ack:?}");
    server.stop().await.unwrap();
}

/// A restart keeps what the reports taught (`calibration.state_file`,
/// written at shutdown as at every tick), and a corrupt state file stops
/// the server at start-up with a message that names the key and the file.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_calibration_survives_a_restart_and_a_corrupt_state_is_refused() {
    let dir = common::temp_dir("calibration-state");
    let state = dir.join("calibration.json");
    let mut cfg = served(config(pinhole()));
    cfg.calibration.min_reports = 3;
    cfg.calibration.state_file = Some(state.clone());
    let server = TestServer::start(cfg.clone()).await;
    let mut client = server.client().await;
    for i in 0..3u64 {
        let (truth, w) = target(i);
        client.estimate(request("mast", i, w, None)).await.unwrap();
        client.report_truth(report("mast", i, truth)).await.unwrap();
    }
    let before = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner()
        .calibrations;
    server.stop().await.unwrap();

    let server = TestServer::start(cfg.clone()).await;
    let mut client = server.client().await;
    let after = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner()
        .calibrations;
    assert_eq!(after.len(), 1);
    assert_eq!((after[0].reports, after[0].applied), (3, true));
    assert!(
        (after[0].factor - before[0].factor).abs() < 1e-9,
        "{before:?} {after:?}"
    );
    let (_, w) = target(9);
    let r = client
        .estimate(request("mast", 9, w, None))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.estimates[0].calibration_factor,
        Some(before[0].factor as f32)
    );
    server.stop().await.unwrap();

    let text = std::fs::read_to_string(&state).unwrap();
    std::fs::write(&state, &text[..text.len() / 2]).unwrap();
    let listeners = dronedar_server::Listeners::bind(&cfg).await.unwrap();
    let e = dronedar_server::run(cfg, listeners, std::future::pending())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("calibration.state_file") && e.contains("calibration.json"),
        "{e}"
    );
}

/// On EstimateStream a tracker reports truth in its next request
/// (`EstimateRequest.truths`), acknowledged in order in that request's
/// answer; a stream whose caller may not report gets REFUSED acks and its
/// detections answered all the same.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_carries_its_reports_and_a_refused_caller_is_still_answered() {
    let mut cfg = served(config(pinhole()));
    cfg.calibration.min_reports = 3;
    let server = TestServer::start(cfg).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut answers = server
        .client()
        .await
        .estimate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let mut truth_of_previous: Option<(u64, f64)> = None;
    let mut factors = Vec::new();
    for i in 0..6u64 {
        let (truth, w) = target(i);
        let mut req = request("mast", i, w, None);
        if let Some((frame, t)) = truth_of_previous {
            req.truths.push(report("mast", frame, t));
        }
        tx.send(req).await.unwrap();
        let r = answers.message().await.unwrap().unwrap();
        assert_eq!(r.truth_acks.len(), usize::from(i > 0), "{r:?}");
        for a in &r.truth_acks {
            assert_eq!(a.status, TruthStatus::Accepted as i32, "{a:?}");
        }
        factors.push(r.estimates[0].calibration_factor);
        truth_of_previous = Some((i, truth));
    }
    drop(tx);
    // Reports of frames 0–2 arrive with frames 1–3 and are taken before
    // their request is answered: from frame 3 on, three reports stand and
    // the answers are calibrated.
    assert_eq!(factors[..3], [None, None, None], "{factors:?}");
    assert!(factors[3..].iter().all(Option::is_some), "{factors:?}");
    server.stop().await.unwrap();

    let mut cfg = served(config(pinhole()));
    cfg.calibration.report_tokens = dronedar_server::Tokens(vec!["field-radar-token-0001".into()]);
    let server = TestServer::start(cfg).await;
    let (truth, w) = target(0);
    let mut second = request("mast", 1, w, None);
    second.truths.push(report("mast", 0, truth));
    let got = server
        .stream(vec![request("mast", 0, w, None), second])
        .await;
    let acks = &got[1].truth_acks;
    assert_eq!(acks.len(), 1);
    assert_eq!(acks[0].status, TruthStatus::Refused as i32, "{acks:?}");
    assert!(acks[0].message.contains("report_tokens"), "{acks:?}");
    assert_eq!(got[1].estimates[0].status, DetectionStatus::Ok as i32);
    // Too many reports in one request fail it as too many detections do.
    let mut flood = request("mast", 2, w, None);
    flood.truths = vec![report("mast", 0, truth); 17];
    let e = server.client().await.estimate(flood).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    server.stop().await.unwrap();
}

/// A radar track knows when, not which frame: a report may name its answer
/// by track_id and the request's capture_time instead.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_report_may_name_its_answer_by_track_and_capture_time() {
    let server = TestServer::start(served(config(pinhole()))).await;
    let mut client = server.client().await;
    let at = |s: i64, n: i32| prost_types::Timestamp {
        seconds: s,
        nanos: n,
    };
    let (truth, w) = target(1);
    for (frame, t) in [
        (1u64, at(1_700_000_000, 250_000_000)),
        (2, at(1_700_000_000, 450_000_000)),
    ] {
        let mut req = request("mast", frame, w, None);
        req.capture_time = Some(t);
        client.estimate(req).await.unwrap();
    }
    let by_track = |t| TruthReport {
        detection_id: String::new(),
        track_id: "track-d".into(),
        capture_time: Some(t),
        ..report("mast", 0, truth)
    };
    let status = |a: proto::TruthAck| TruthStatus::try_from(a.status).unwrap();
    let ack = client
        .report_truth(by_track(at(1_700_000_000, 450_000_000)))
        .await
        .unwrap();
    assert_eq!(status(ack.into_inner()), TruthStatus::Accepted);
    // The same answer by its frame: already reported.
    let ack = client.report_truth(report("mast", 2, truth)).await.unwrap();
    assert_eq!(status(ack.into_inner()), TruthStatus::Duplicate);
    // A capture time no answer had, another track, or no name at all.
    let ack = client
        .report_truth(by_track(at(1_700_000_000, 350_000_000)))
        .await
        .unwrap();
    assert_eq!(status(ack.into_inner()), TruthStatus::NoMatch);
    let ack = client
        .report_truth(TruthReport {
            track_id: "track-x".into(),
            ..by_track(at(1_700_000_000, 250_000_000))
        })
        .await
        .unwrap();
    assert_eq!(status(ack.into_inner()), TruthStatus::NoMatch);
    let ack = client
        .report_truth(TruthReport {
            capture_time: None,
            ..by_track(at(1_700_000_000, 250_000_000))
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status(ack.clone()), TruthStatus::Invalid, "{ack:?}");
    assert!(
        ack.message.contains("track_id with capture_time"),
        "{ack:?}"
    );
    server.stop().await.unwrap();
}
