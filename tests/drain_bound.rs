//! Hostile clients (6): the drain bound holds for the whole process. A model
//! run cannot be interrupted, so a request whose run outlasts
//! `drain_timeout_s` must be abandoned, not waited for: past the
//! orchestrator's grace period the pod is killed instead of drained.

mod common;

use std::time::{Duration, Instant};

use common::*;
use dronedar_core::onnx::{Dim, GraphBuilder, attr_int, to_bytes};
use dronedar_server::proto::{self, estimate_request::Image};

const CHAINED_PRODUCTS: usize = 16;

/// The test model's answer plus zero times [n, 4096] × [4096, 4096]
/// products of zeros, chained `CHAINED_PRODUCTS` times, n = 4096 ·
/// max(w/W − 0.5, 0): nothing for small boxes, ≈ 550 GFLOP (several seconds
/// on one thread at least) for one spanning the frame.
/// The cost is in the box, not the model, so start-up stays quick.
fn slow_for_wide_boxes() -> std::path::PathBuf {
    let c = contract();
    let n = || Dim::Dynamic("N".into());
    let mut g = GraphBuilder::new("slow_for_wide_boxes");
    g.input(
        dronedar_core::contract::INPUT_CROP,
        &[
            n(),
            Dim::Fixed(3),
            Dim::Fixed(SIZE.into()),
            Dim::Fixed(SIZE.into()),
        ],
    );
    g.input(dronedar_core::contract::INPUT_BBOX, &[n(), Dim::Fixed(4)]);
    g.output(dronedar_core::contract::OUTPUT_RANGE, &[n(), Dim::Fixed(1)]);
    g.node("GlobalAveragePool", &["crop"], &["pooled"], vec![]);
    let flat = g.weight_i64("flat_shape", &[2], &[0, 3]);
    g.node("Reshape", &["pooled", &flat], &["means"], vec![]);
    g.node(
        "Concat",
        &["means", "bbox"],
        &["joined"],
        vec![attr_int("axis", 1)],
    );
    let w = g.weight("w", &[7, 1], &WEIGHTS);
    let b = g.weight("b", &[1], &[BIAS]);
    g.node("Gemm", &["joined", &w, &b], &["linear"], vec![]);

    let (start, end, axis) = (
        g.weight_i64("start", &[1], &[0]),
        g.weight_i64("end", &[1], &[1]),
        g.weight_i64("axis", &[1], &[1]),
    );
    g.node("Slice", &["bbox", &start, &end, &axis], &["width"], vec![]);
    g.node(
        "ReduceMax",
        &["width"],
        &["widest"],
        vec![attr_int("keepdims", 0)],
    );
    let half = g.weight("half", &[], &[0.5]);
    g.node("Sub", &["widest", &half], &["excess"], vec![]);
    g.node("Relu", &["excess"], &["excess_pos"], vec![]);
    let rows_per = g.weight("rows_per", &[], &[4096.0]);
    g.node("Mul", &["excess_pos", &rows_per], &["rows_f"], vec![]);
    g.node("Cast", &["rows_f"], &["rows"], vec![attr_int("to", 7)]);
    let one_d = g.weight_i64("one_d", &[1], &[1]);
    g.node("Reshape", &["rows", &one_d], &["rows_1"], vec![]);
    let cols = g.weight_i64("cols", &[1], &[4096]);
    g.node(
        "Concat",
        &["rows_1", &cols],
        &["lhs_shape"],
        vec![attr_int("axis", 0)],
    );
    g.node("ConstantOfShape", &["lhs_shape"], &["lhs"], vec![]);
    let square = g.weight_i64("square", &[2], &[4096, 4096]);
    g.node("ConstantOfShape", &[&square], &["rhs"], vec![]);
    // Chained so the run is long on any CPU (one product took ≈ 0.8 s on
    // this project's 2-core machine) without more memory.
    let mut product = "lhs".to_owned();
    for i in 0..CHAINED_PRODUCTS {
        let next = format!("product{i}");
        g.node("MatMul", &[&product, "rhs"], &[&next], vec![]);
        product = next;
    }
    g.node(
        "ReduceSum",
        &[&product],
        &["zero"],
        vec![attr_int("keepdims", 0)],
    );
    g.node(
        "Add",
        &["linear", "zero"],
        &[dronedar_core::contract::OUTPUT_RANGE],
        vec![],
    );
    let bytes = to_bytes(&g.finish("drain-test", &c.to_metadata()));
    let p = temp_dir("slow").join("model.onnx");
    std::fs::write(&p, bytes).unwrap();
    p
}

fn request(box_w: f32) -> proto::EstimateRequest {
    proto::EstimateRequest {
        image: Some(Image::Encoded(encoded(png_frame(16, 16)))),
        detections: vec![detection("d", 0.0, 0.0, box_w, 8.0)],
        ..Default::default()
    }
}

#[tokio::test]
async fn a_model_run_past_the_drain_bound_does_not_hold_the_exit() {
    const DRAIN_S: u64 = 1;
    let model = slow_for_wide_boxes();
    let mut server = ChildServer::start(&format!(
        "[server]\nmetrics_listen = \"\"\ndrain_timeout_s = {DRAIN_S}\n\n\
         [model]\npath = {:?}\nintra_threads = 1\n",
        model.display().to_string()
    ))
    .await;
    let client = server.client(request(8.0)).await;

    // A box spanning the frame: a run of tens of seconds.
    let slow = {
        let mut c = client.clone();
        tokio::spawn(async move { c.estimate(request(16.0)).await })
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    if slow.is_finished() {
        panic!("the wide box's run was not slow: {:?}", slow.await);
    }
    let pid = server.pid();
    let signalled = Instant::now();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = tokio::time::timeout(Duration::from_secs(DRAIN_S + 2), server.child.wait())
        .await
        .unwrap_or_else(|_| {
            panic!("still running {DRAIN_S} + 2 s after SIGTERM with drain_timeout_s = {DRAIN_S}")
        })
        .unwrap();
    let took = signalled.elapsed();
    eprintln!("exited {took:?} after SIGTERM with drain_timeout_s = {DRAIN_S}");
    let log = server.log().await;
    assert!(status.success(), "exit status {status:?}; log:\n{log}");
    assert!(
        took >= Duration::from_secs(DRAIN_S),
        "{took:?}; log:\n{log}"
    );
    assert!(log.contains("abandoning"), "{log}");
    // The abandoned request gets no answer, never a wrong one.
    assert!(
        slow.await.unwrap().is_err(),
        "the request abandoned at the drain bound was answered"
    );
}

/// The same with a decode in flight instead of a model run: a progressive
/// JPEG under the scan limit that takes seconds to decode.
#[tokio::test]
async fn a_decode_past_the_drain_bound_does_not_hold_the_exit() {
    use dronedar_core::decode::MAX_JPEG_SCANS;
    use dronedar_core::fixtures::progressive_scan_bomb;
    const DRAIN_S: u64 = 1;
    let mut server = ChildServer::start(&format!(
        "[server]\nmetrics_listen = \"\"\ndrain_timeout_s = {DRAIN_S}\n\n\
         [model]\npath = {:?}\nintra_threads = 1\n\n\
         [limits]\nmax_pixels = {}\nmax_decoded_bytes_per_request = {}\n\
         max_decoded_bytes_in_flight = {}\n",
        write_model(false).display().to_string(),
        1u64 << 26,
        1u64 << 30,
        1u64 << 30,
    ))
    .await;
    let client = server.client(request(8.0)).await;
    let bomb = proto::EstimateRequest {
        image: Some(Image::Encoded(encoded(progressive_scan_bomb(
            8192,
            MAX_JPEG_SCANS - 2,
        )))),
        detections: vec![detection("d", 0.0, 8000.0, 16.0, 16.0)],
        ..Default::default()
    };
    let slow = {
        let mut c = client.clone();
        tokio::spawn(async move { c.estimate(bomb).await })
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    if slow.is_finished() {
        panic!("the decode was not slow: {:?}", slow.await);
    }
    let signalled = Instant::now();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &server.pid()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = tokio::time::timeout(Duration::from_secs(DRAIN_S + 2), server.child.wait())
        .await
        .unwrap_or_else(|_| panic!("still running {DRAIN_S} + 2 s after SIGTERM"))
        .unwrap();
    let took = signalled.elapsed();
    eprintln!("exited {took:?} after SIGTERM with a decode in flight, drain_timeout_s = {DRAIN_S}");
    let log = server.log().await;
    assert!(status.success(), "exit status {status:?}; log:\n{log}");
    assert!(
        took >= Duration::from_secs(DRAIN_S),
        "{took:?}; log:\n{log}"
    );
    assert!(
        slow.await.unwrap().is_err(),
        "the abandoned decode was answered"
    );
}
