//! Assembling and running the server: `run(config, listeners, shutdown)`
//! so tests can bind port 0 and stop it at will.
//!
//! Start-up order: the model file is checked first (a bad file fails before
//! anything listens); then the server listens with health NOT_SERVING while
//! sessions are created and warmed up; then health flips to SERVING. On
//! shutdown health flips back to NOT_SERVING, no new connections are
//! accepted, streams stop reading, everything admitted is answered, and the
//! batcher and model workers wind down.

use std::future::Future;
use std::sync::{Arc, OnceLock};

use futures::StreamExt;
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::config::Config;
use crate::engine::Engine;
use crate::error::ServerError;
use crate::model;
use crate::pipeline::Pipeline;
use crate::proto::{self, ranging_server::RangingServer};
use crate::service::{RangingService, StreamSettings};

/// The sockets the server answers on.
#[derive(Debug)]
pub struct Listeners {
    pub grpc: TcpListener,
    /// Prometheus endpoint; `None` disables it.
    pub metrics: Option<TcpListener>,
}

impl Listeners {
    /// Binds the addresses in the config.
    pub async fn bind(config: &Config) -> Result<Self, ServerError> {
        let grpc = TcpListener::bind(&config.server.listen)
            .await
            .map_err(|e| {
                ServerError::Transport(format!("binding {}: {e}", config.server.listen))
            })?;
        let metrics = if config.server.metrics_listen.is_empty() {
            None
        } else {
            Some(
                TcpListener::bind(&config.server.metrics_listen)
                    .await
                    .map_err(|e| {
                        ServerError::Transport(format!(
                            "binding {}: {e}",
                            config.server.metrics_listen
                        ))
                    })?,
            )
        };
        Ok(Self { grpc, metrics })
    }
}

type RangingSvc = RangingServer<RangingService>;

async fn set_health(reporter: &HealthReporter, status: ServingStatus) {
    reporter.set_service_status("", status).await;
    reporter
        .set_service_status(<RangingSvc as tonic::server::NamedService>::NAME, status)
        .await;
}

fn tls(config: &Config) -> Result<Option<ServerTlsConfig>, ServerError> {
    let Some(t) = &config.tls else {
        return Ok(None);
    };
    let read = |key: &str, p: &std::path::Path| {
        std::fs::read(p).map_err(|e| ServerError::Config {
            key: key.into(),
            reason: format!("{}: {e}", p.display()),
        })
    };
    let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(
        read("tls.cert", &t.cert)?,
        read("tls.key", &t.key)?,
    ));
    if let Some(ca) = &t.client_ca {
        tls = tls.client_ca_root(Certificate::from_pem(read("tls.client_ca", ca)?));
    }
    Ok(Some(tls))
}

/// Says at start-up what sizes answers, and what of the config the model
/// cannot use.
fn announce_spans(
    config: &Config,
    classes: &dronedar_core::span::ClassTable,
    checked: &model::CheckedModel,
) {
    let n = classes.iter().count();
    match checked.contract.span {
        Some(prior) => tracing::info!(
            model_prior_span_m = prior.prior_m,
            prior_span_m = config.model.prior_span_m.unwrap_or(prior.prior_m),
            prior_span_spread = config.model.prior_span_spread.unwrap_or(prior.spread),
            classes = n,
            "answers scale with the target's span: request span_m, else [classes.<class_id>], \
             else the prior span"
        ),
        None => {
            if config.model.prior_span_m.is_some()
                || config.model.prior_span_spread.is_some()
                || n > 0
            {
                tracing::warn!(
                    classes = n,
                    prior_span_m = config.model.prior_span_m,
                    "the model takes no span (no dronedar.span in its metadata): \
                     model.prior_span_m, model.prior_span_spread and the class table are ignored"
                );
            }
        }
    }
}

/// Runs the server until `shutdown` resolves (or the model fails to load),
/// then drains. Returns an error if start-up failed.
pub async fn run(
    config: Config,
    listeners: Listeners,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let tables = config.validate()?;
    let cameras = tables.cameras;
    let checked = model::check(&config.model.path)?;
    announce_spans(&config, &tables.classes, &checked);
    if !cameras.is_empty() {
        let needs = checked.contract.box_features.needs_intrinsics();
        tracing::info!(
            cameras = cameras.len(),
            used = needs,
            "camera table loaded{}",
            if needs {
                ""
            } else {
                " (unused: the model's box features need no focal length)"
            }
        );
    }
    let tls = tls(&config)?;
    let prometheus = crate::metrics::handle()?;

    let (health, health_service) = tonic_health::server::health_reporter();
    set_health(&health, ServingStatus::NotServing).await;
    let reflection = |b: tonic_reflection::server::Builder<'static>| {
        b.register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection(tonic_reflection::server::Builder::configure())
        .build_v1()
        .map_err(|e| ServerError::Internal(format!("reflection: {e}")))?;
    let reflection_v1alpha = reflection(tonic_reflection::server::Builder::configure())
        .build_v1alpha()
        .map_err(|e| ServerError::Internal(format!("reflection: {e}")))?;

    let calibration = Arc::new(crate::calibration::Calibration::new(
        &config.calibration,
        config.limits.max_id_bytes,
    )?);
    let (draining_tx, draining_rx) = watch::channel(false);
    let pipeline = Arc::new(Pipeline {
        engine: OnceLock::new(),
        limits: config.limits.clone(),
        cameras,
        classes: tables.classes,
        decode_budget: crate::decode_budget::DecodeBudget::new(
            config.limits.max_decoded_bytes_in_flight,
            config.limits.max_decoded_bytes_per_request,
        ),
        draining: draining_rx.clone(),
        inline_prepare_bytes: config.server.inline_prepare_bytes,
        calibration: calibration.clone(),
    });
    if calibration.state_file().is_some() {
        // Only the calibration, not the pipeline: holding the pipeline
        // would keep the batcher's queue open past the drain.
        let calibration = calibration.clone();
        let mut d = draining_rx.clone();
        let every = std::time::Duration::from_secs_f64(config.calibration.state_write_interval_s);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tokio::select! {
                    _ = tick.tick() => save_calibration(&calibration).await,
                    // `changed`, not `wait_for`: its Ref is not Send.
                    r = d.changed() => if r.is_err() || *d.borrow() { break },
                }
            }
        });
    }
    if config.calibration.enabled && pipeline.calibration.loopback_only() {
        tracing::info!(
            "truth reports (ReportTruth) are taken from loopback callers only: \
             calibration.report_tokens is empty"
        );
    }
    let streams = StreamSettings {
        depth: config.server.stream_pipeline_depth,
        tracking: config.tracking.clone(),
        track_budget: Arc::new(crate::tracking::TrackBudget::new(
            config.tracking.max_total_track_bytes,
        )),
    };

    {
        let mut d = draining_rx.clone();
        tokio::spawn(crate::metrics::upkeep(prometheus.clone(), async move {
            let _ = d.wait_for(|v| *v).await;
        }));
    }
    if let Some(l) = listeners.metrics {
        let mut d = draining_rx.clone();
        tokio::spawn(crate::metrics::serve(l, prometheus, async move {
            let _ = d.wait_for(|v| *v).await;
        }));
    }

    // Load in the background so probes can see NOT_SERVING meanwhile.
    let (fatal_tx, fatal_rx) = oneshot::channel::<ServerError>();
    let loader = {
        let pipeline = pipeline.clone();
        let health = health.clone();
        let config = config.clone();
        tokio::spawn(async move {
            match Engine::start(&config, checked, &pipeline.cameras, &pipeline.classes).await {
                Ok((engine, workers)) => {
                    let _ = pipeline.engine.set(engine);
                    metrics::gauge!(crate::metrics::READY).set(1.0);
                    set_health(&health, ServingStatus::Serving).await;
                    workers
                }
                Err(e) => {
                    let _ = fatal_tx.send(e);
                    Vec::new()
                }
            }
        })
    };

    let fatal: Arc<std::sync::Mutex<Option<ServerError>>> = Arc::default();
    let signal = {
        let fatal = fatal.clone();
        let health = health.clone();
        async move {
            tokio::select! {
                () = shutdown => tracing::info!("shutdown requested: draining"),
                Ok(e) = fatal_rx => {
                    tracing::error!(error = %e, "model failed to load");
                    if let Ok(mut f) = fatal.lock() {
                        *f = Some(e);
                    }
                }
            }
            set_health(&health, ServingStatus::NotServing).await;
            metrics::gauge!(crate::metrics::READY).set(0.0);
            let _ = draining_tx.send(true);
        }
    };

    // With our own listener tonic ignores `Server::tcp_nodelay`; without
    // TCP_NODELAY a response's HEADERS, DATA and trailers frames meet Nagle
    // plus the client's delayed ACK, and about one call in ten waited an
    // extra ≈ 30 ms (seen as p95 ≈ 3× p50 at one client in `make bench`).
    let idle = crate::idle::IdleConnections::new(
        (config.server.idle_timeout_s > 0)
            .then(|| std::time::Duration::from_secs(config.server.idle_timeout_s)),
    );
    let limit = crate::connection_limit::ConnectionLimit::new(config.server.max_connections);
    let incoming = {
        let idle = idle.clone();
        TcpIncoming::from(listeners.grpc)
            .with_nodelay(Some(true))
            .filter_map(move |accepted| {
                futures::future::ready(match accepted {
                    Ok(socket) => {
                        let peer = socket.peer_addr().ok();
                        limit
                            .admit()
                            .map(|place| Ok(idle.wrap(socket, peer, place)))
                    }
                    Err(e) => Some(Err(e)),
                })
            })
    };
    let sv = &config.server;
    let mut builder = Server::builder()
        .initial_stream_window_size(sv.http2_stream_window_bytes)
        .initial_connection_window_size(sv.http2_connection_window_bytes)
        .http2_keepalive_interval(
            (sv.http2_keepalive_interval_s > 0)
                .then(|| std::time::Duration::from_secs(sv.http2_keepalive_interval_s)),
        )
        .http2_keepalive_timeout(Some(std::time::Duration::from_secs(
            sv.http2_keepalive_timeout_s,
        )));
    if let Some(tls) = tls {
        builder = builder.tls_config(tls).map_err(|e| ServerError::Config {
            key: "tls".into(),
            reason: e.to_string(),
        })?;
    }
    let ranging = tonic::service::interceptor::InterceptedService::new(
        RangingServer::new(RangingService::new(pipeline.clone(), streams))
            .max_decoding_message_size(config.limits.max_message_bytes)
            .max_encoding_message_size(config.limits.max_message_bytes),
        crate::deadline::refuse_expired,
    );
    let serve = builder
        .layer(idle.layer())
        .layer(crate::body_guard::BodyGuardLayer::new(
            std::time::Duration::from_secs_f64(config.server.message_timeout_s),
            config.server.max_connection_partial_bytes,
        ))
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(ranging)
        .serve_with_incoming_shutdown(incoming, signal);

    // Drain with a bound: past drain_timeout_s, stop waiting for stragglers.
    // The bound covers everything after SIGTERM, joining the model workers
    // included: the orchestrator's grace period is sized from it, and a pod
    // still running at the end of that grace is killed, not drained.
    let drain_timeout = std::time::Duration::from_secs(config.server.drain_timeout_s);
    let mut d = draining_rx.clone();
    let bounded = async move {
        let _ = d.wait_for(|v| *v).await;
        tokio::time::sleep(drain_timeout).await;
    };
    tokio::pin!(bounded);
    let drained = tokio::select! {
        r = serve => {
            r.map_err(|e| ServerError::Transport(e.to_string()))?;
            true
        }
        () = &mut bounded => false,
    };

    // Every report the handlers took is in the state before it is written
    // a last time.
    save_calibration(&calibration).await;
    let in_flight_crops = pipeline.engine.get().map_or(0, |e| e.queue.in_flight());
    // Every handler is done: dropping the last queue handle ends the batcher,
    // which ends the workers.
    drop(pipeline);
    let joined = drained && {
        let join = async {
            let workers = loader.await.unwrap_or_default();
            tokio::task::spawn_blocking(move || {
                for w in workers {
                    let _ = w.join();
                }
            })
            .await
        };
        tokio::select! {
            r = join => {
                r.map_err(|e| ServerError::Internal(format!("joining model workers: {e}")))?;
                true
            }
            () = &mut bounded => false,
        }
    };
    if !joined {
        // Decodes and model runs cannot be interrupted; they are left to the
        // process exit (main shuts the runtime down without waiting for its
        // blocking pool), so their requests get no answer.
        tracing::warn!(
            drain_timeout_s = config.server.drain_timeout_s,
            in_flight_crops,
            "drain timeout passed; abandoning the requests still open and the model \
             runs and decodes still in flight"
        );
    }
    let failed = fatal.lock().ok().and_then(|mut f| f.take());
    match failed {
        Some(e) => Err(e),
        None => {
            tracing::info!("drained; bye");
            Ok(())
        }
    }
}

/// Writes the calibration state file if it changed, off the runtime (file
/// I/O and fsync); a failure is logged and retried at the next tick.
async fn save_calibration(calibration: &Arc<crate::calibration::Calibration>) {
    let c = calibration.clone();
    match tokio::task::spawn_blocking(move || c.save_if_changed()).await {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => tracing::warn!(
            error = %e,
            path = ?calibration.state_file(),
            "could not write the calibration state file"
        ),
        Err(e) => tracing::warn!(error = %e, "calibration state writer failed"),
    }
}
