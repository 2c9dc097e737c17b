//! The server's one typed configuration: defaults, then an optional TOML
//! file, then `DRONEDAR_*` environment variables (`DRONEDAR_MODEL__PATH`,
//! double underscore between section and key), then command-line flags.
//!
//! Each section's type and its own checks live with the module that uses
//! it (`[model]` in `model`, `[batching]` in `batcher`, `[limits]` in
//! `limits`, `[tracking]` in `tracking`, `[telemetry]` in `telemetry`,
//! `[cameras]` in `cameras`, `[classes]` in `span`, `[calibration]` in
//! `calibration`); this module holds the sections only the
//! assembly reads (`[server]`, `[log]`, `[tls]`), loads the whole, and runs
//! the checks that span sections. [`Config::validate`] runs at start-up and
//! names the bad key.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

// Aliased: this module's own `Config` is the server's, the crate's is a
// loader of layered sources.
use ::config as layered;
use serde::Deserialize;

use crate::batcher::BatchingConfig;
use crate::calibration::CalibrationConfig;
use crate::cameras::{CameraConfig, CameraTable};
use crate::error::ServerError;
use crate::limits::Limits;
use crate::model::ModelConfig;
use crate::span::{ClassesConfig, class_table};
use crate::telemetry::TelemetryConfig;
use crate::tracking::{TrackingConfig, track_bytes};

/// Everything the server can be told.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub server: ServerConfig,
    pub model: ModelConfig,
    pub batching: BatchingConfig,
    pub limits: Limits,
    pub log: LogConfig,
    pub tracking: TrackingConfig,
    pub tls: Option<TlsConfig>,
    /// OpenTelemetry trace export (`[telemetry]`); see [`crate::telemetry`].
    pub telemetry: TelemetryConfig,
    /// Focal length per `camera_id` (`[cameras.<id>]`), for requests that
    /// send no intrinsics; see [`crate::cameras`].
    pub cameras: BTreeMap<String, CameraConfig>,
    /// What a detector's `class_id` says about the target's span
    /// (`[classes.<id>]`); see [`crate::span`].
    pub classes: ClassesConfig,
    /// Field calibration from truth reports (`[calibration]`); see
    /// [`crate::calibration`].
    pub calibration: CalibrationConfig,
}

/// The tables [`Config::validate`] checked, built once at start-up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tables {
    pub cameras: CameraTable,
    pub classes: dronedar_core::span::ClassTable,
}

/// Network endpoints.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// gRPC listen address.
    pub listen: String,
    /// Prometheus `/metrics` listen address; empty disables it.
    pub metrics_listen: String,
    /// Requests a stream works on at once (answers stay in request order).
    pub stream_pipeline_depth: usize,
    /// Longest time shutdown waits for admitted work, seconds.
    pub drain_timeout_s: u64,
    /// HTTP/2 flow-control window of one stream, bytes: what a client may
    /// send ahead of what a stream has read.
    pub http2_stream_window_bytes: u32,
    /// HTTP/2 window of a whole connection, bytes. h2 closes a connection
    /// (GOAWAY ENHANCE_YOUR_CALM) whose unread small DATA frames cost more
    /// than half this window in framing overhead; it must therefore be
    /// large against the stream window, or a fast producer of small
    /// requests is cut off instead of slowed down by flow control.
    pub http2_connection_window_bytes: u32,
    /// HTTP/2 keepalive ping interval, seconds; 0 turns pings off. A peer
    /// that does not answer within `http2_keepalive_timeout_s` is dropped.
    pub http2_keepalive_interval_s: u64,
    /// See `http2_keepalive_interval_s`.
    pub http2_keepalive_timeout_s: u64,
    /// A connection with no call open this long, seconds, is closed; 0
    /// keeps idle connections for as long as their peer answers pings.
    pub idle_timeout_s: u64,
    /// Longest a request message may stay incomplete after its first byte,
    /// seconds (DEADLINE_EXCEEDED beyond).
    pub message_timeout_s: f64,
    /// Bytes of incomplete request messages one connection may hold
    /// (RESOURCE_EXHAUSTED for the stream that would pass it).
    pub max_connection_partial_bytes: u64,
    /// A request with no encoded image whose preparation touches at most
    /// this many bytes (see `pipeline::inline_work_bytes`: each
    /// detection's resampled source area and its crop) is validated and
    /// preprocessed on the runtime's worker instead of the blocking pool;
    /// 0 sends every request to the pool.
    pub inline_prepare_bytes: usize,
    /// Connections open at once; a new one past it is closed at accept
    /// (`dronedar_connections_refused_total`).
    pub max_connections: usize,
}

/// Largest `server.inline_prepare_bytes`: at the default (512 KiB) the
/// costliest requests that fit take 0.4 ms at p50 and 0.6 ms at p99 on the
/// 2-core benchmark machine (docs/BENCHMARKS.md, "Inline preparation"),
/// so 4 MiB of work holds a runtime worker for about 3–5 ms, already long
/// beside the other connections it serves.
pub const MAX_INLINE_PREPARE_BYTES: usize = 4 << 20;

/// Longest `server.idle_timeout_s`: a week is already "never" for a
/// connection, and a bound keeps the timer arithmetic far from overflow.
const MAX_IDLE_TIMEOUT_S: u64 = 7 * 24 * 3600;

/// Logging.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// `human` or `json`.
    pub format: LogFormat,
    /// A tracing filter such as `info` or `dronedar_server=debug`.
    pub filter: String,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Human,
    Json,
}

/// TLS with optional client-certificate authentication.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    pub cert: PathBuf,
    pub key: PathBuf,
    /// When set, clients must present a certificate signed by this CA.
    pub client_ca: Option<PathBuf>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            listen: "0.0.0.0:50051".into(),
            metrics_listen: "0.0.0.0:9090".into(),
            stream_pipeline_depth: 4,
            drain_timeout_s: 30,
            http2_stream_window_bytes: 1 << 20,
            // 16 × the stream window: one stream's window full of frames
            // of ≥ 28 bytes stays inside h2's overhead budget (8 MiB).
            http2_connection_window_bytes: 16 << 20,
            http2_keepalive_interval_s: 30,
            http2_keepalive_timeout_s: 20,
            idle_timeout_s: 300,
            message_timeout_s: 10.0,
            // Four largest messages at once.
            max_connection_partial_bytes: 64 << 20,
            // One pre-cut crop at a model's size, its resampling and the
            // crop made from it (435,600 bytes at 220²).
            inline_prepare_bytes: 512 << 10,
            // Far above any deployment's cameras and clients, and within a
            // container's usual descriptor limit (1,048,576); a bare host's
            // 1,024 needs `ulimit -n` raised or this lowered.
            max_connections: 4096,
        }
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            format: LogFormat::Human,
            filter: "info".into(),
        }
    }
}

fn bad(key: &str, reason: impl Into<String>) -> ServerError {
    ServerError::config(key, reason)
}

impl ServerConfig {
    /// Checks the `[server]` keys alone, naming the bad one.
    fn check(&self) -> Result<(), ServerError> {
        self.listen
            .parse::<SocketAddr>()
            .map_err(|e| bad("server.listen", format!("{:?}: {e}", self.listen)))?;
        if !self.metrics_listen.is_empty() {
            self.metrics_listen.parse::<SocketAddr>().map_err(|e| {
                bad(
                    "server.metrics_listen",
                    format!("{:?}: {e}", self.metrics_listen),
                )
            })?;
        }
        if self.stream_pipeline_depth == 0 {
            return Err(bad("server.stream_pipeline_depth", "must be ≥ 1"));
        }
        if self.http2_stream_window_bytes < 65_535 || self.http2_stream_window_bytes > (1 << 31) - 1
        {
            return Err(bad(
                "server.http2_stream_window_bytes",
                "must be within 65535..=2147483647 (HTTP/2's limits)",
            ));
        }
        if self.http2_connection_window_bytes > (1 << 31) - 1
            || u64::from(self.http2_connection_window_bytes)
                < 8 * u64::from(self.http2_stream_window_bytes)
        {
            return Err(bad(
                "server.http2_connection_window_bytes",
                "must be ≥ 8 × server.http2_stream_window_bytes and ≤ 2147483647, \
                 or one fast stream of small requests exhausts h2's frame-overhead budget",
            ));
        }
        if self.http2_keepalive_interval_s > 0 && self.http2_keepalive_timeout_s == 0 {
            return Err(bad(
                "server.http2_keepalive_timeout_s",
                "must be ≥ 1 when keepalive pings are on",
            ));
        }
        if self.idle_timeout_s > MAX_IDLE_TIMEOUT_S {
            return Err(bad(
                "server.idle_timeout_s",
                format!("must be ≤ {MAX_IDLE_TIMEOUT_S} (a week), or 0 for no idle timeout"),
            ));
        }
        if self.inline_prepare_bytes > MAX_INLINE_PREPARE_BYTES {
            return Err(bad(
                "server.inline_prepare_bytes",
                format!(
                    "must be ≤ {MAX_INLINE_PREPARE_BYTES} (4 MiB): larger requests would hold a runtime worker \
                     for milliseconds; 0 sends every request to the blocking pool"
                ),
            ));
        }
        if !(self.message_timeout_s.is_finite() && self.message_timeout_s > 0.0) {
            return Err(bad("server.message_timeout_s", "must be > 0"));
        }
        if self.max_connections == 0 {
            return Err(bad("server.max_connections", "must be ≥ 1"));
        }
        Ok(())
    }
}

impl Config {
    /// Defaults ← `file` (if given) ← `DRONEDAR_*` process environment.
    pub fn load(file: Option<&Path>) -> Result<Self, ServerError> {
        Self::load_from(file, std::env::vars())
    }

    /// [`Config::load`] with an explicit environment (tests pass their own).
    /// `DRONEDAR_CONFIG` names the file itself and is not a key.
    pub fn load_from(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ServerError> {
        let env: layered::Map<String, String> = env
            .into_iter()
            .filter(|(k, _)| k.starts_with("DRONEDAR_") && k != "DRONEDAR_CONFIG")
            .collect();
        let mut b = layered::Config::builder();
        if let Some(f) = file {
            if !f.exists() {
                return Err(ServerError::config(
                    "--config",
                    format!("{} does not exist", f.display()),
                ));
            }
            b = b.add_source(layered::File::from(f).format(layered::FileFormat::Toml));
        }
        b = b.add_source(
            layered::Environment::with_prefix("DRONEDAR")
                .prefix_separator("_")
                .separator("__")
                .try_parsing(true)
                // The one list a deployment sets from its secrets:
                // `DRONEDAR_CALIBRATION__REPORT_TOKENS=tok1,tok2`.
                .list_separator(",")
                .with_list_parse_key("calibration.report_tokens")
                .source(Some(env)),
        );
        let cfg: Config = b
            .build()
            .and_then(layered::Config::try_deserialize)
            .map_err(|e| ServerError::config("config", e.to_string()))?;
        Ok(cfg)
    }

    /// Checks values that parse but cannot work, naming the key: each
    /// section's own checks, then those that span sections. Returns the
    /// camera and class tables it checked, so that start-up builds them once.
    pub fn validate(&self) -> Result<Tables, ServerError> {
        self.server.check()?;
        self.model.check()?;
        self.batching.check()?;
        self.limits.check()?;
        self.tracking.check()?;
        let l = &self.limits;
        if self.batching.max_in_flight_crops < l.max_detections {
            return Err(bad(
                "batching.max_in_flight_crops",
                format!(
                    "must be ≥ limits.max_detections ({}) or a full request could never be admitted",
                    l.max_detections
                ),
            ));
        }
        if self.server.max_connection_partial_bytes < l.max_message_bytes as u64 {
            return Err(bad(
                "server.max_connection_partial_bytes",
                "must be ≥ limits.max_message_bytes or the largest message could never arrive",
            ));
        }
        // At least one track with ids of the longest allowed size must fit.
        let one = track_bytes(l.max_id_bytes, l.max_id_bytes);
        if self.tracking.max_stream_track_bytes < one {
            return Err(bad(
                "tracking.max_stream_track_bytes",
                format!("must be ≥ {one} (one track whose ids are limits.max_id_bytes long)"),
            ));
        }
        tracing_subscriber::EnvFilter::try_new(&self.log.filter)
            .map_err(|e| bad("log.filter", e.to_string()))?;
        self.telemetry.check()?;
        self.calibration.check()?;
        Ok(Tables {
            cameras: CameraTable::new(&self.cameras, l)?,
            classes: class_table(&self.classes)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ExecutionProvider;

    #[test]
    fn defaults_are_valid() {
        Config::default().validate().unwrap();
    }

    #[test]
    fn file_overrides_defaults_and_unknown_keys_are_named() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let f = dir.join("a.toml");
        std::fs::write(
            &f,
            "[batching]\nmax_batch_size = 8\n[model]\ninstances = 2\n",
        )
        .unwrap();
        let c = Config::load(Some(&f)).unwrap();
        assert_eq!(c.batching.max_batch_size, 8);
        assert_eq!(c.model.instances, 2);
        assert_eq!(c.limits, Limits::default());

        std::fs::write(&f, "[batching]\nmax_batch_sise = 8\n").unwrap();
        let e = Config::load(Some(&f)).unwrap_err().to_string();
        assert!(e.contains("max_batch_sise"), "{e}");

        std::fs::write(&f, "[model]\nexecution_provider = \"tpu\"\n").unwrap();
        let e = Config::load(Some(&f)).unwrap_err().to_string();
        assert!(e.contains("tpu"), "{e}");
        assert!(Config::load(Some(&dir.join("missing.toml"))).is_err());
    }

    #[test]
    fn environment_overrides_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let f = tmp.path().join("a.toml");
        std::fs::write(&f, "[batching]\nmax_batch_size = 8\n").unwrap();
        let env = [
            ("DRONEDAR_BATCHING__MAX_BATCH_SIZE", "32"),
            ("DRONEDAR_MODEL__PATH", "/m/x.onnx"),
            ("DRONEDAR_MODEL__EXECUTION_PROVIDER", "cpu"),
            ("DRONEDAR_CONFIG", "/ignored/as/a/key.toml"),
            ("UNRELATED", "1"),
        ]
        .map(|(k, v)| (k.to_owned(), v.to_owned()));
        let c = Config::load_from(Some(&f), env).unwrap();
        assert_eq!(c.batching.max_batch_size, 32);
        assert_eq!(c.model.path, PathBuf::from("/m/x.onnx"));
        assert_eq!(c.model.execution_provider, ExecutionProvider::Cpu);
        let bad = [(
            "DRONEDAR_BATCHING__MAX_BATCH_SIZE".to_owned(),
            "many".to_owned(),
        )];
        let e = Config::load_from(None, bad).unwrap_err().to_string();
        assert!(e.contains("max_batch_size"), "{e}");
    }

    #[test]
    fn report_tokens_come_from_the_environment_as_a_list() {
        let env = [
            (
                "DRONEDAR_CALIBRATION__REPORT_TOKENS",
                "radar-token-0000001,remote-id-token-002",
            ),
            // Other keys keep their commas.
            ("DRONEDAR_LOG__FILTER", "info,dronedar_server=debug"),
        ]
        .map(|(k, v)| (k.to_owned(), v.to_owned()));
        let c = Config::load_from(None, env).unwrap();
        assert_eq!(c.log.filter, "info,dronedar_server=debug");
        assert_eq!(
            c.calibration.report_tokens.0,
            ["radar-token-0000001", "remote-id-token-002"]
        );
        c.validate().unwrap();
        let env =
            [("DRONEDAR_CALIBRATION__MIN_REPORTS", "0")].map(|(k, v)| (k.to_owned(), v.to_owned()));
        let e = Config::load_from(None, env)
            .and_then(|c| c.validate())
            .unwrap_err()
            .to_string();
        assert!(e.contains("calibration.min_reports"), "{e}");
    }

    /// `toml` as a file, with the directory that removes it when dropped.
    fn write(toml: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.toml");
        std::fs::write(&f, toml).unwrap();
        (dir, f)
    }

    #[test]
    fn classes_load_from_the_file_and_the_environment_and_bad_ones_are_named() {
        let (_dir, f) = write(
            "[model]\nprior_span_m = 0.4\n\
             [classes.0]\nname = \"quad\"\nspan_m = 0.35\nspan_spread = 0.25\n\
             [classes.12]\nname = \"fixed-wing\"\nspan_m = 1.8\n",
        );
        let env = [("DRONEDAR_CLASSES__12__SPAN_SPREAD", "0.3")]
            .map(|(k, v)| (k.to_owned(), v.to_owned()));
        let c = Config::load_from(Some(&f), env).unwrap();
        assert_eq!(c.model.prior_span_m, Some(0.4));
        let t = c.validate().unwrap().classes;
        let quad = t.get(0).unwrap();
        assert_eq!(
            (quad.name.as_str(), quad.span.span_m, quad.span.spread),
            ("quad", 0.35, 0.25)
        );
        let wing = t.get(12).unwrap();
        assert_eq!((wing.span.span_m, wing.span.spread), (1.8, 0.3));
        for (text, key) in [
            (
                "[classes.0]\nname = \"q\"\nspan_m = 0.01\n",
                "classes.0.span_m: a span must be finite and within 0.05..=50 m",
            ),
            (
                "[classes.quad]\nname = \"q\"\nspan_m = 0.3\n",
                "classes.quad: a class id must be a whole number",
            ),
            (
                "[classes.1]\nname = \"q\"\nspan_m = 0.3\nspan_spread = 3\n",
                "classes.1.span_spread",
            ),
            (
                "[model]\nprior_span_m = 60\n",
                "model.prior_span_m: a span must be finite and within 0.05..=50 m",
            ),
            (
                "[model]\nprior_span_spread = 2\n",
                "model.prior_span_spread: a span spread (σ of ln span) must be finite and within 0..=1",
            ),
        ] {
            let (_dir, f) = write(text);
            let e = Config::load_from(Some(&f), [])
                .and_then(|c| c.validate())
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        // An unknown field in an entry is refused by the loader, by name.
        let (_dir, f) = write("[classes.1]\nname = \"q\"\nspan = 0.3\n");
        let e = Config::load_from(Some(&f), []).unwrap_err().to_string();
        assert!(e.contains("span"), "{e}");
    }

    #[test]
    fn cameras_load_from_the_file_and_the_environment() {
        let (_dir, f) = write(
            "[cameras.north-mast]\nhfov_deg = 50.0\nwidth = 1920\nheight = 1080\n\
             [cameras.\"Gate 2.east\"]\nfx = 800\nfy = 810.5\ncx = 320\ncy = 240\n\
             [cameras.cam7]\nwidth = 1280\nheight = 720\n",
        );
        // Env keys: DRONEDAR_CAMERAS__<ID>__<KEY>; the config crate
        // lowercases the whole name, and `-` survives.
        let env = [
            ("DRONEDAR_CAMERAS__CAM7__HFOV_DEG", "60"),
            ("DRONEDAR_CAMERAS__DOCK_1__FX", "1200.5"),
            ("DRONEDAR_CAMERAS__SOUTH-MAST__FX", "900"),
            ("DRONEDAR_CAMERAS__NORTH-MAST__WIDTH", "3840"),
            ("DRONEDAR_CAMERAS__NORTH-MAST__HEIGHT", "2160"),
        ]
        .map(|(k, v)| (k.to_owned(), v.to_owned()));
        let c = Config::load_from(Some(&f), env).unwrap();
        let t = c.validate().unwrap();
        let ids: Vec<&str> = c.cameras.keys().map(String::as_str).collect();
        assert_eq!(
            ids,
            ["Gate 2.east", "cam7", "dock_1", "north-mast", "south-mast"]
        );
        let north = &c.cameras["north-mast"];
        assert_eq!(north.hfov_deg, Some(50.0));
        assert_eq!((north.width, north.height), (Some(3840), Some(2160)));
        let gate = &c.cameras["Gate 2.east"];
        assert_eq!(
            (gate.fx, gate.fy, gate.cx),
            (Some(800.0), Some(810.5), Some(320.0))
        );
        // The file's size and the environment's field of view merge.
        let cam7 = &c.cameras["cam7"];
        assert_eq!((cam7.hfov_deg, cam7.width), (Some(60.0), Some(1280)));
        assert_eq!(c.cameras["dock_1"].fx, Some(1200.5));
        let k = t
            .cameras
            .get("cam7")
            .unwrap()
            .intrinsics(
                "cam7",
                dronedar_core::geometry::FrameSize::new(1280, 720).unwrap(),
            )
            .unwrap();
        assert!((k.fx - 640.0 * 3f64.sqrt()).abs() < 1e-9, "{}", k.fx);

        // An upper-case id in the environment becomes lower case: it is a
        // new camera, not the file's `Gate`.
        let (_dir, f) = write("[cameras.Gate]\nfx = 800\n");
        let env =
            [("DRONEDAR_CAMERAS__GATE__FX", "900")].map(|(k, v)| (k.to_owned(), v.to_owned()));
        let c = Config::load_from(Some(&f), env).unwrap();
        assert_eq!(c.cameras["Gate"].fx, Some(800.0));
        assert_eq!(c.cameras["gate"].fx, Some(900.0));
    }

    #[test]
    fn bad_camera_entries_fail_loading_or_validation_naming_the_key() {
        let validate = |toml: &str, env: &[(&str, &str)]| {
            let (_dir, f) = write(toml);
            let env: Vec<(String, String)> = env
                .iter()
                .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
                .collect();
            Config::load_from(Some(&f), env)
                .and_then(|c| c.validate())
                .unwrap_err()
                .to_string()
        };
        /// TOML file, environment, what the error must say.
        type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], &'a str);
        let cases: [Case; 8] = [
            (
                "[cameras.north-mast]\nhfov_deg = 190\nwidth = 1920\nheight = 1080\n",
                &[],
                "cameras.north-mast.hfov_deg: must be in (0, 180)",
            ),
            (
                "[cameras.north-mast]\nhfov_deg = 50\nfx = 800\nwidth = 1920\nheight = 1080\n",
                &[],
                "cameras.north-mast.hfov_deg: given together with fx",
            ),
            (
                "[cameras.north-mast]\nhfov_deg = 50\n",
                &[],
                "cameras.north-mast.hfov_deg: needs width and height",
            ),
            (
                "[cameras.north-mast]\nfx = nan\n",
                &[],
                "cameras.north-mast.fx: must be finite",
            ),
            (
                "",
                &[("DRONEDAR_CAMERAS__CAM7__FX", "inf")],
                "cameras.cam7.fx: must be finite",
            ),
            (
                "",
                &[("DRONEDAR_CAMERAS__CAM7__HFOV_DEG", "NaN")],
                "cameras.cam7.hfov_deg: must be in (0, 180)",
            ),
            // Typos and wrong types are the config crate's errors, naming
            // the field.
            ("[cameras.north-mast]\nhfov = 50\n", &[], "hfov"),
            (
                "[cameras.north-mast]\nfx = 800\nwidth = -4\nheight = 3\n",
                &[],
                "width",
            ),
        ];
        for (toml, env, want) in cases {
            let e = validate(toml, env);
            assert!(e.contains(want), "{e:?} should contain {want:?}");
        }
    }

    #[test]
    fn validation_names_the_key() {
        type Mutation = fn(&mut Config);
        let cases: Vec<(Mutation, &str)> = vec![
            (|c| c.server.listen = "nowhere".into(), "server.listen"),
            (
                |c| c.server.metrics_listen = "x:y".into(),
                "server.metrics_listen",
            ),
            (|c| c.model.instances = 0, "model.instances"),
            (|c| c.batching.max_batch_size = 0, "batching.max_batch_size"),
            (
                |c| c.batching.max_queue_delay_us = 5_000_000,
                "batching.max_queue_delay_us",
            ),
            (
                |c| c.batching.max_in_flight_crops = 1,
                "batching.max_in_flight_crops",
            ),
            (|c| c.limits.max_detections = 0, "limits.max_detections"),
            (|c| c.log.filter = "=[".into(), "log.filter"),
            (
                |c| c.tracking.persistent_error_fraction = 1.0,
                "tracking.persistent_error_fraction",
            ),
            (
                |c| c.tracking.relative_sigma = 0.0,
                "tracking.relative_sigma",
            ),
            (|c| c.limits.max_id_bytes = 0, "limits.max_id_bytes"),
            (
                |c| c.server.idle_timeout_s = u64::MAX,
                "server.idle_timeout_s",
            ),
            (
                |c| c.server.inline_prepare_bytes = usize::MAX,
                "server.inline_prepare_bytes",
            ),
            (
                |c| c.limits.max_box_frame_ratio = f64::NAN,
                "limits.max_box_frame_ratio",
            ),
            (|c| c.limits.range_margin = 0.5, "limits.range_margin"),
            (
                |c| c.limits.fallback_min_range_ft = 0.0,
                "limits.fallback_min_range_ft",
            ),
            (
                |c| c.limits.fallback_max_range_ft = 0.5,
                "limits.fallback_max_range_ft",
            ),
            (
                |c| c.tracking.max_time_jump_s = -1.0,
                "tracking.max_time_jump_s",
            ),
            (
                |c| c.tracking.max_stream_track_bytes = 1,
                "tracking.max_stream_track_bytes",
            ),
            (
                |c| c.tracking.max_total_track_bytes = 1,
                "tracking.max_total_track_bytes",
            ),
            (
                |c| c.telemetry.otlp_endpoint = "collector:4317".into(),
                "telemetry.otlp_endpoint",
            ),
            (
                |c| c.telemetry.sampling_ratio = -0.1,
                "telemetry.sampling_ratio",
            ),
        ];
        for (mutate, key) in cases {
            let mut c = Config::default();
            mutate(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{e} should name {key}");
        }
    }
}
