//! Size priors through the real server: a detection's span is the
//! request's `span_m`, else its `class_id`'s entry in the class table
//! (`[classes.<id>]`, loaded from the config file), else `[model]
//! prior_span_m`, else the model's own prior; a model that declares a span
//! answers in proportion to it (exactly: doubling the span doubles
//! `range_m` and quadruples `range_variance_m2`), a model that declares
//! none answers unchanged with SPAN_SOURCE_NONE; a bad span is that
//! detection's INVALID_SPAN, and the rest of the request is answered.

mod common;

use common::{TestServer, config, detection, png_frame, temp_dir};
use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::span::{ClassRatios, SpanPrior};
use dronedar_server::Config;
use dronedar_server::proto::{
    self, CameraIntrinsics, DetectionStatus, EstimateRequest, GetModelInfoRequest, RangeEstimate,
    SpanSource, estimate_request,
};

/// The model's prior span, metres.
const PRIOR_M: f64 = 0.5;
/// The model's constant log-variance: exp(2) ft².
const LOG_VAR: f32 = 2.0;

/// `range_ft = 1e5 · α` (α = box width / fx) with a constant `log_var`, on
/// `angular_size` features, declaring that its answer assumes a 0.5 m span.
fn span_model(span: Option<SpanPrior>) -> std::path::PathBuf {
    span_model_with(span, ClassRatios::default())
}

/// [`span_model`] declaring class ratios too.
fn span_model_with(span: Option<SpanPrior>, class_ratios: ClassRatios) -> std::path::PathBuf {
    let contract = ModelContract {
        box_features: BoxFeatureSet::AngularSize,
        span,
        class_ratios,
        ..common::contract()
    };
    let bytes = dronedar_core::onnx::tiny_range_model(
        &contract,
        &[0.0, 0.0, 0.0, 1e5, 0.0, 0.0, 0.0],
        0.0,
        Some(LOG_VAR),
    )
    .unwrap();
    let p = temp_dir("span-model").join("model.onnx");
    std::fs::write(&p, bytes).unwrap();
    p
}

/// A config whose class table (and optionally `[model] prior_span_m`)
/// comes from a TOML file, as an operator writes it.
fn config_with_classes(model: std::path::PathBuf, extra: &str) -> Config {
    let file = temp_dir("span-config").join("server.toml");
    std::fs::write(
        &file,
        format!(
            "{extra}\n\
             [classes.0]\nname = \"quad\"\nspan_m = 0.25\nspan_spread = 0.2\n\
             [classes.5]\nname = \"fixed-wing\"\nspan_m = 1.5\n"
        ),
    )
    .unwrap();
    let loaded = Config::load_from(Some(&file), []).unwrap();
    Config {
        classes: loaded.classes,
        model: dronedar_server::ModelConfig {
            prior_span_m: loaded.model.prior_span_m,
            prior_span_spread: loaded.model.prior_span_spread,
            ..config(model.clone()).model
        },
        ..config(model)
    }
}

/// 40 px at fx = 800: 0.05 rad, so the model answers 5000 ft.
const BASE_FT: f64 = 5000.0;

fn det(id: &str, span_m: Option<f32>, class_id: Option<u32>) -> proto::Detection {
    proto::Detection {
        span_m,
        class_id,
        ..detection(id, 10.0, 10.0, 40.0, 20.0)
    }
}

fn request(detections: Vec<proto::Detection>) -> EstimateRequest {
    EstimateRequest {
        camera_id: "cam".into(),
        image: Some(estimate_request::Image::Encoded(common::encoded(
            png_frame(320, 240),
        ))),
        detections,
        intrinsics: Some(CameraIntrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 160.0,
            cy: 120.0,
        }),
        ..Default::default()
    }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// The answer's range (ft) and variance (ft²) against what a model that
/// assumed `span_m` with spread `spread` must say.
fn assert_scaled(e: &RangeEstimate, span_m: f64, spread: f64) {
    assert_eq!(e.status, DetectionStatus::Ok as i32, "{e:?}");
    let k = span_m / PRIOR_M;
    let r = BASE_FT * k;
    assert!(rel(f64::from(e.range_ft), r) < 1e-6, "{e:?} want {r}");
    let var_ft2 = f64::from(LOG_VAR).exp() * k * k + r * r * spread * spread;
    let got_ft2 = f64::from(e.range_variance_m2.unwrap()) / 0.3048 / 0.3048;
    assert!(rel(got_ft2, var_ft2) < 1e-5, "{e:?} want {var_ft2} ft²");
    assert!(
        rel(f64::from(e.span_m_used.unwrap()), span_m) < 1e-6,
        "{e:?}"
    );
    assert_eq!(e.span_spread_used, Some(spread as f32), "{e:?}");
}

#[tokio::test]
async fn the_request_wins_then_the_class_table_then_the_model_prior() {
    let server = TestServer::start(config_with_classes(
        span_model(Some(SpanPrior::new(PRIOR_M))),
        "",
    ))
    .await;
    let mut client = server.client().await;
    let r = client
        .estimate(request(vec![
            det("request", Some(1.0), Some(0)),
            det("class-0", None, Some(0)),
            det("class-5", None, Some(5)),
            det("unknown", None, Some(7)),
            det("none", None, None),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    assert_eq!(e[0].span_source, SpanSource::Request as i32);
    assert_scaled(&e[0], f64::from(1.0_f32), 0.0);
    assert!(e[0].span_message.is_empty());
    // class_id 0, the first class of a YOLO detector, is a class.
    assert_eq!(e[1].span_source, SpanSource::Class as i32);
    assert_scaled(&e[1], 0.25, 0.2);
    assert_eq!(e[2].span_source, SpanSource::Class as i32);
    assert_scaled(&e[2], 1.5, 0.0);
    assert_eq!(e[3].span_source, SpanSource::Model as i32);
    assert_scaled(&e[3], PRIOR_M, 0.0);
    assert!(
        e[3].span_message.contains("class_id 7") && e[3].span_message.contains("[classes.7]"),
        "{}",
        e[3].span_message
    );
    assert_eq!(e[4].span_source, SpanSource::Model as i32);
    assert_scaled(&e[4], PRIOR_M, 0.0);
    assert!(e[4].span_message.is_empty());
}

#[tokio::test]
async fn the_configured_prior_replaces_the_model_prior_and_model_info_lists_both() {
    let model = span_model(Some(SpanPrior::new(PRIOR_M)));
    let server =
        TestServer::start(config_with_classes(model, "[model]\nprior_span_m = 0.75\n")).await;
    let mut client = server.client().await;
    let r = client
        .estimate(request(vec![
            det("none", None, None),
            det("unknown", None, Some(9)),
            det("class-5", None, Some(5)),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    assert_eq!(e[0].span_source, SpanSource::Model as i32);
    assert_scaled(&e[0], 0.75, 0.0);
    assert_scaled(&e[1], 0.75, 0.0);
    assert!(
        e[1].span_message.contains("0.75 m"),
        "{}",
        e[1].span_message
    );
    assert_scaled(&e[2], 1.5, 0.0);
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(info.accepts_span);
    assert_eq!(info.model_prior_span_m, Some(PRIOR_M as f32));
    assert_eq!(info.prior_span_m, Some(0.75));
    let classes: Vec<(u32, &str, f32, f32)> = info
        .classes
        .iter()
        .map(|c| (c.class_id, c.name.as_str(), c.span_m, c.span_spread))
        .collect();
    assert_eq!(
        classes,
        [(0, "quad", 0.25, 0.2), (5, "fixed-wing", 1.5, 0.0)]
    );
}

#[tokio::test]
async fn doubling_the_span_doubles_the_range_and_quadruples_the_variance() {
    let mut cfg = config(span_model(Some(SpanPrior::new(PRIOR_M))));
    // Answers up to 500,000 ft (a 50 m span): within bounds, so every one
    // is a range.
    cfg.limits.fallback_max_range_ft = 1e7;
    let server = TestServer::start(cfg).await;
    let mut client = server.client().await;
    for s in [0.1_f32, 0.35, 1.0, 7.5, 25.0] {
        let r = client
            .estimate(request(vec![
                det("one", Some(s), None),
                det("two", Some(2.0 * s), None),
            ]))
            .await
            .unwrap()
            .into_inner();
        let (a, b) = (&r.estimates[0], &r.estimates[1]);
        assert!(
            rel(f64::from(b.range_m), 2.0 * f64::from(a.range_m)) < 1e-6,
            "{s}: {a:?} {b:?}"
        );
        let (va, vb) = (a.range_variance_m2.unwrap(), b.range_variance_m2.unwrap());
        assert!(
            rel(f64::from(vb), 4.0 * f64::from(va)) < 1e-6,
            "{s}: {va} {vb}"
        );
        assert_scaled(a, f64::from(s), 0.0);
    }
}

#[tokio::test]
async fn a_known_class_multiplies_the_answer_by_the_model_ratio_for_it() {
    // The model's geometry for fixed wings sits ×0.8 from its overall one;
    // it declares none for quads and one for a class the table lacks.
    let ratios = ClassRatios::from_json(r#"{"fixed-wing": 0.8, "tricopter": 1.2}"#).unwrap();
    let model = span_model_with(Some(SpanPrior::new(PRIOR_M)), ratios);
    let mut cfg = config_with_classes(model, "");
    cfg.limits.fallback_max_range_ft = 1e7;
    let server = TestServer::start(cfg).await;
    let mut client = server.client().await;
    let r = client
        .estimate(request(vec![
            det("class-5", None, Some(5)),
            det("request-and-class-5", Some(1.0), Some(5)),
            det("request-and-double", Some(2.0), Some(5)),
            det("class-0", None, Some(0)),
            det("request", Some(1.0), None),
            det("unknown", None, Some(7)),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    // (span, spread, ratio) each answer must have used.
    for (got, (span_m, spread, ratio)) in e.iter().zip([
        (1.5, 0.0, 0.8),
        (1.0, 0.0, 0.8),
        (2.0, 0.0, 0.8),
        (0.25, 0.2, 1.0),
        (1.0, 0.0, 1.0),
        (PRIOR_M, 0.0, 1.0),
    ]) {
        assert_eq!(got.status, DetectionStatus::Ok as i32, "{got:?}");
        let k = ratio * span_m / PRIOR_M;
        let r = BASE_FT * k;
        assert!(rel(f64::from(got.range_ft), r) < 1e-6, "{got:?} want {r}");
        let var_ft2 = f64::from(LOG_VAR).exp() * k * k + r * r * spread * spread;
        let got_ft2 = f64::from(got.range_variance_m2.unwrap()) / 0.3048 / 0.3048;
        assert!(rel(got_ft2, var_ft2) < 1e-5, "{got:?} want {var_ft2} ft²");
        assert_eq!(
            got.class_ratio_used,
            (ratio != 1.0).then_some(ratio as f32),
            "{got:?}"
        );
        assert!(rel(f64::from(got.span_m_used.unwrap()), span_m) < 1e-6);
    }
    // Still proportional to the span: doubling it doubles the answer and
    // quadruples its variance, to 1e-6.
    assert!(rel(f64::from(e[2].range_m), 2.0 * f64::from(e[1].range_m)) < 1e-6);
    assert!(
        rel(
            f64::from(e[2].range_variance_m2.unwrap()),
            4.0 * f64::from(e[1].range_variance_m2.unwrap())
        ) < 1e-6
    );
    assert_eq!(e[0].span_source, SpanSource::Class as i32);
    assert_eq!(e[1].span_source, SpanSource::Request as i32);
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    let listed: Vec<(&str, Option<f32>)> = info
        .classes
        .iter()
        .map(|c| (c.name.as_str(), c.class_ratio))
        .collect();
    assert_eq!(listed, [("quad", None), ("fixed-wing", Some(0.8))]);
}

#[tokio::test]
async fn an_answer_at_the_prior_carries_the_prior_spread() {
    // The model declares a 0.3 spread about its prior; the config's 0.1
    // replaces it, and a request span or a class carries its own.
    let model = span_model(Some(SpanPrior {
        prior_m: PRIOR_M,
        spread: 0.3,
    }));
    for (extra, spread) in [("", 0.3), ("[model]\nprior_span_spread = 0.1\n", 0.1)] {
        let server = TestServer::start(config_with_classes(model.clone(), extra)).await;
        let mut client = server.client().await;
        let r = client
            .estimate(request(vec![
                det("prior", None, None),
                det("unknown-class", None, Some(9)),
                det("request", Some(1.0), None),
                det("class-0", None, Some(0)),
            ]))
            .await
            .unwrap()
            .into_inner();
        let e = &r.estimates;
        assert_scaled(&e[0], PRIOR_M, spread);
        assert_scaled(&e[1], PRIOR_M, spread);
        assert_scaled(&e[2], 1.0, 0.0);
        assert_scaled(&e[3], 0.25, 0.2);
        let info = client
            .get_model_info(GetModelInfoRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(info.prior_span_spread, Some(spread as f32));
    }
}

#[tokio::test]
async fn the_bounds_hold_the_answer_as_rescaled() {
    // The fallback bounds, 1 ..= 20000 ft: the model's 5000 ft at its
    // 0.5 m prior is 10,000 ft for a 1 m target, 30,000 ft for a 3 m one.
    let server = TestServer::start(config(span_model(Some(SpanPrior::new(PRIOR_M))))).await;
    let mut client = server.client().await;
    let r = client
        .estimate(request(vec![
            det("one", Some(1.0), None),
            det("three", Some(3.0), None),
            det("tiny", Some(0.05), None),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    assert_scaled(&e[0], 1.0, 0.0);
    assert_scaled(&e[2], 0.05, 0.0);
    assert_eq!(
        e[1].status,
        DetectionStatus::ImplausibleRange as i32,
        "{:?}",
        e[1]
    );
    assert!(
        e[1].status_message.contains("answered 30000 ft")
            && e[1]
                .status_message
                .contains("5000 ft at its 0.5 m prior span, rescaled to 3 m"),
        "{}",
        e[1].status_message
    );
    assert_eq!((e[1].range_m, e[1].span_m_used), (0.0, None));
}

#[tokio::test]
async fn bad_spans_are_per_detection_errors_and_the_rest_is_answered() {
    let server = TestServer::start(config(span_model(Some(SpanPrior::new(PRIOR_M))))).await;
    let mut client = server.client().await;
    let bad = [0.0, -0.3, 0.01, 51.0, f32::NAN, f32::INFINITY];
    let mut dets: Vec<_> = bad.iter().map(|&s| det("bad", Some(s), Some(0))).collect();
    dets.push(det("good", Some(0.5), None));
    let r = client.estimate(request(dets)).await.unwrap().into_inner();
    for (e, s) in r.estimates.iter().zip(bad) {
        assert_eq!(e.status, DetectionStatus::InvalidSpan as i32, "{s}: {e:?}");
        assert!(
            e.status_message.contains("span_m") && e.status_message.contains("0.05..=50 m"),
            "{}",
            e.status_message
        );
        assert_eq!((e.range_m, e.span_m_used), (0.0, None));
    }
    assert_scaled(&r.estimates[bad.len()], PRIOR_M, 0.0);
}

#[tokio::test]
async fn streams_follow_the_same_rules() {
    let server = TestServer::start(config_with_classes(
        span_model(Some(SpanPrior::new(PRIOR_M))),
        "",
    ))
    .await;
    let reqs = (0..3)
        .map(|i| EstimateRequest {
            frame_id: i,
            ..request(vec![
                det("request", Some(2.0), None),
                det("class", None, Some(0)),
                det("unknown", None, Some(3)),
                det("bad", Some(f32::NAN), None),
            ])
        })
        .collect();
    let got = server.stream(reqs).await;
    assert_eq!(got.len(), 3);
    for r in &got {
        let e = &r.estimates;
        assert_eq!(e[0].span_source, SpanSource::Request as i32);
        assert_scaled(&e[0], 2.0, 0.0);
        assert_eq!(e[1].span_source, SpanSource::Class as i32);
        assert_scaled(&e[1], 0.25, 0.2);
        assert_eq!(e[2].span_source, SpanSource::Model as i32);
        assert!(e[2].span_message.contains("class_id 3"));
        assert_eq!(e[3].status, DetectionStatus::InvalidSpan as i32);
    }
}

#[tokio::test]
async fn a_model_without_a_span_answers_unchanged_with_source_none() {
    let server = TestServer::start(config_with_classes(
        span_model(None),
        "[model]\nprior_span_m = 0.75\n",
    ))
    .await;
    let mut client = server.client().await;
    let r = client
        .estimate(request(vec![
            det("plain", None, None),
            det("request", Some(2.0), None),
            det("class", None, Some(0)),
            det("bad", Some(-1.0), None),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    for x in &e[..3] {
        assert_eq!(x.status, DetectionStatus::Ok as i32);
        assert_eq!(x.span_source, SpanSource::None as i32);
        assert_eq!(x.span_m_used, None);
        assert!(rel(f64::from(x.range_ft), BASE_FT) < 1e-6, "{x:?}");
    }
    assert!(e[0].span_message.is_empty() && e[2].span_message.is_empty());
    assert!(
        e[1].span_message.contains("ignored"),
        "{}",
        e[1].span_message
    );
    // Wrong is wrong, even where it would be ignored.
    assert_eq!(e[3].status, DetectionStatus::InvalidSpan as i32);
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(!info.accepts_span);
    assert_eq!((info.model_prior_span_m, info.prior_span_m), (None, None));
    assert_eq!(info.classes.len(), 2);
}

#[test]
fn the_binary_exits_non_zero_naming_a_bad_class_key() {
    let file = temp_dir("bad-class").join("server.toml");
    std::fs::write(&file, "[classes.2]\nname = \"wing\"\nspan_m = 80\n").unwrap();
    let run = |args: &[&str], env: &[(&str, &str)]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dronedar-server"))
            .args(["--listen", "127.0.0.1:0", "--metrics-listen", ""])
            .args(args)
            .envs(env.iter().copied())
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = run(&["--config", file.to_str().unwrap()], &[]);
    assert!(
        err.contains("classes.2.span_m: a span must be finite and within 0.05..=50 m"),
        "{err}"
    );
    let err = run(&[], &[("DRONEDAR_MODEL__PRIOR_SPAN_M", "0")]);
    assert!(err.contains("model.prior_span_m"), "{err}");
}

// Multi-threaded: the client binary is waited for synchronously while the
// server answers it from the runtime's other worker.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dronedar_client_sends_spans_and_class_ids() {
    let server = TestServer::start(config_with_classes(
        span_model(Some(SpanPrior::new(PRIOR_M))),
        "",
    ))
    .await;
    let image = temp_dir("client-image").join("frame.png");
    std::fs::write(&image, png_frame(320, 240)).unwrap();
    let addr = server.url();
    let run = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dronedar-client"))
            .args([
                "--addr",
                &addr,
                "--image",
                image.to_str().unwrap(),
                "--fx",
                "800",
            ])
            .args(["--box", "10,10,40,20", "--box", "10,10,40,20", "--info"])
            .args(extra)
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (ok, out, err) = run(&["--span-m", "1.0", "--class-id", "0", "--class-id", "5"]);
    assert!(ok, "{err}");
    assert!(out.contains("class 0: quad 0.25 m (spread 0.2)"), "{out}");
    // Both boxes at 1 m: twice the model's 5000 ft at its 0.5 m prior.
    let rows: Vec<&str> = out.lines().filter(|l| l.ends_with("REQUEST OK")).collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert!(
        rows.iter()
            .all(|r| r.contains("10000.00") && r.contains("1.000")),
        "{out}"
    );
    let (ok, out, err) = run(&["--class-id", "0", "--class-id", "9"]);
    assert!(ok, "{err}");
    assert!(out.contains("0.250 CLASS OK"), "{out}");
    assert!(
        out.contains("0.500 MODEL OK (class_id 9 is not in"),
        "{out}"
    );
    let (ok, _, err) = run(&["--span-m", "1", "--span-m", "2", "--span-m", "3"]);
    assert!(!ok);
    assert!(
        err.contains("--span-m is given 3 times for 2 boxes"),
        "{err}"
    );
}

#[test]
fn the_shipped_synthetic_class_table_is_a_valid_server_config() {
    let file =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/synthetic-classes.toml");
    let tables = Config::load_from(Some(&file), [])
        .and_then(|c| c.validate())
        .unwrap();
    let names: Vec<&str> = tables.classes.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "quad",
            "hexa-octo",
            "fixed-wing",
            "flying-wing",
            "tricopter"
        ]
    );
}

/// The shipped default, span-trained (`models/dronedar-default.onnx`,
/// issue 30), served with the shipped synthetic class table, as models/README.md says
/// to run it: it declares a 0.59 m prior with a spread, a class's answer is
/// the prior's rescaled to the class span, and request spans are exact.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_shipped_default_serves_the_synthetic_class_table() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let loaded = Config::load_from(Some(&root.join("models/synthetic-classes.toml")), []).unwrap();
    let model = root.join("models/dronedar-default.onnx");
    let server = TestServer::start(Config {
        classes: loaded.classes,
        ..config(model)
    })
    .await;
    let mut client = server.client().await;
    let info = client
        .get_model_info(GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(info.accepts_span, "{info:?}");
    assert_eq!(info.model_prior_span_m, Some(0.59));
    let spread = f64::from(info.prior_span_spread.unwrap());
    assert!((0.6..0.7).contains(&spread), "{info:?}");
    assert_eq!(info.classes.len(), 5, "{info:?}");
    // 20 px at fx = 800: 0.025 rad, about 77 ft for 0.59 m.
    let d = |id: &str, span_m, class_id| proto::Detection {
        span_m,
        class_id,
        ..detection(id, 100.0, 100.0, 20.0, 10.0)
    };
    let r = client
        .estimate(request(vec![
            d("nothing", None, None),
            d("fixed-wing", None, Some(2)),
            d("prior", Some(0.59), None),
            d("double", Some(1.18), None),
        ]))
        .await
        .unwrap()
        .into_inner();
    let e = &r.estimates;
    for x in e {
        assert_eq!(x.status, DetectionStatus::Ok as i32, "{x:?}");
    }
    let range = |x: &RangeEstimate| f64::from(x.range_m);
    let var = |x: &RangeEstimate| f64::from(x.range_variance_m2.unwrap());
    assert_eq!(e[0].span_source, SpanSource::Model as i32);
    assert_eq!(e[1].span_source, SpanSource::Class as i32);
    assert_eq!(e[2].span_source, SpanSource::Request as i32);
    assert!(rel(range(&e[0]), range(&e[2])) < 1e-6, "{e:?}");
    // The class's span and the model's ratio for fixed wings.
    let ratio = info
        .classes
        .iter()
        .find(|c| c.class_id == 2)
        .and_then(|c| c.class_ratio)
        .expect("a fixed-wing ratio");
    assert!((0.8..1.0).contains(&ratio), "{info:?}");
    assert_eq!(e[1].class_ratio_used, Some(ratio));
    assert!(
        rel(range(&e[1]), range(&e[0]) * 1.404 / 0.59 * f64::from(ratio)) < 1e-5,
        "{e:?}"
    );
    assert!(rel(range(&e[3]), 2.0 * range(&e[2])) < 1e-6, "{e:?}");
    assert!(rel(var(&e[3]), 4.0 * var(&e[2])) < 1e-6, "{e:?}");
    // The prior's spread is in the answer that assumed it, not in one a
    // request sized.
    let at_prior = var(&e[2]) + (range(&e[0]) * spread).powi(2);
    assert!(rel(var(&e[0]), at_prior) < 1e-4, "{e:?}");
    assert_eq!(e[1].span_spread_used, Some(0.296));
}
