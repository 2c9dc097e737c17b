//! Stage 6b, field calibration: the deployment's other sensors (radar,
//! Remote ID, GPS logs) report the true range of detections the server
//! answered (`ReportTruth`), and each camera's later answers are
//! multiplied by a robust running estimate of truth ÷ answer once enough
//! reports have arrived. Every OK answer is kept for a while in a bounded
//! [`window`] to be joined with; [`factor`] is the estimate; [`access`]
//! says who may report. The answers a report is compared with are the
//! model's own, before any factor, so a factor never feeds on itself.

mod access;
mod factor;
mod store;
mod window;

use std::collections::BTreeMap;
use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::Deserialize;
use tonic::metadata::MetadataMap;

use crate::error::ServerError;
use crate::proto;
use access::Access;
use factor::{Factor, FactorSettings};
use window::{Answer, By, Miss, Window, WindowBounds};

/// Bearer tokens, kept out of every `Debug` print of the config.
#[derive(Clone, Default, Deserialize, PartialEq)]
#[serde(transparent)]
pub struct Tokens(pub Vec<String>);

impl fmt::Debug for Tokens {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{} token(s), redacted]", self.0.len())
    }
}

/// `[calibration]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// On by default: nothing changes until reports arrive.
    pub enabled: bool,
    /// Reports a camera needs before its answers take the factor.
    pub min_reports: u64,
    /// The factor is bounded to 1/max_factor ..= max_factor.
    pub max_factor: f64,
    /// Half-life of a report's weight, seconds.
    pub horizon_s: f64,
    /// Residuals beyond this many σ are down-weighted (Huber).
    pub huber_k: f64,
    /// How long an answer can be reported on, seconds.
    pub window_s: f64,
    /// Bytes of kept answers in all.
    pub window_bytes: usize,
    /// Bytes of kept answers per camera.
    pub window_bytes_per_camera: usize,
    /// Cameras with calibration state; reports for another are refused.
    pub max_cameras: usize,
    /// Bearer tokens that may report; empty: loopback callers only.
    pub report_tokens: Tokens,
    /// Where each camera's factor is kept across restarts; none: in memory
    /// only. Read at start-up (a file that cannot be read whole is refused
    /// by name), rewritten atomically before a change is acknowledged.
    pub state_file: Option<PathBuf>,
    /// How often a change whose write failed is tried again, seconds (and
    /// once at shutdown).
    pub state_write_interval_s: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_reports: 5,
            max_factor: 3.0,
            horizon_s: 7.0 * 24.0 * 3600.0,
            huber_k: 2.5,
            window_s: 600.0,
            window_bytes: 32 << 20,
            window_bytes_per_camera: 4 << 20,
            max_cameras: 256,
            report_tokens: Tokens::default(),
            state_file: None,
            state_write_interval_s: 1.0,
        }
    }
}

/// Shortest token taken: a guessable one would let anyone move every
/// answer of a camera.
const MIN_TOKEN_BYTES: usize = 16;

impl CalibrationConfig {
    /// Names the first bad key.
    pub fn check(&self) -> Result<(), ServerError> {
        let bad =
            |key: &str, why: &str| Err(ServerError::config(&format!("calibration.{key}"), why));
        if !(1..=1_000_000).contains(&self.min_reports) {
            return bad("min_reports", "must be within 1..=1000000");
        }
        if !(self.max_factor.is_finite() && self.max_factor > 1.0 && self.max_factor <= 100.0) {
            return bad("max_factor", "must be > 1 and ≤ 100");
        }
        if !(self.horizon_s.is_finite() && self.horizon_s > 0.0) {
            return bad("horizon_s", "must be finite and > 0");
        }
        if !(self.huber_k.is_finite() && self.huber_k > 0.0) {
            return bad("huber_k", "must be finite and > 0");
        }
        if !(self.window_s.is_finite() && self.window_s > 0.0 && self.window_s <= 86_400.0) {
            return bad("window_s", "must be > 0 and ≤ 86400 (a day)");
        }
        if self.window_bytes < 4096 {
            return bad("window_bytes", "must be ≥ 4096");
        }
        if self.window_bytes_per_camera < 1024 || self.window_bytes_per_camera > self.window_bytes {
            return bad(
                "window_bytes_per_camera",
                "must be ≥ 1024 and ≤ calibration.window_bytes",
            );
        }
        if !(1..=100_000).contains(&self.max_cameras) {
            return bad("max_cameras", "must be within 1..=100000");
        }
        if !(self.state_write_interval_s.is_finite()
            && (0.01..=3600.0).contains(&self.state_write_interval_s))
        {
            return bad("state_write_interval_s", "must be within 0.01..=3600");
        }
        if let Some(i) = self.report_tokens.0.iter().position(|t| {
            t.len() < MIN_TOKEN_BYTES || t.chars().any(|c| c.is_whitespace() || c.is_control())
        }) {
            return Err(ServerError::config(
                &format!("calibration.report_tokens[{i}]"),
                format!("a token must be at least {MIN_TOKEN_BYTES} bytes with no whitespace"),
            ));
        }
        Ok(())
    }
}

#[derive(Debug)]
struct State {
    window: Window,
    cameras: BTreeMap<String, Factor>,
}

/// ln(truth ÷ answer) of a report and its variance, or why the report
/// cannot be taken. A truth beyond max_factor² of the answer is a wrong
/// join, not a bias the factor (bounded by max_factor) could take; one
/// whose σ is as large as itself tells nothing; a non-finite one would
/// poison the sums.
fn judge(r: &proto::TruthReport, a: &Answer, max_factor: f64) -> Result<(f64, f64), String> {
    let x = (r.range_m / a.range_m).ln();
    let var_x = (r.range_sigma_m / r.range_m).powi(2)
        + a.variance_m2.map_or(0.0, |v| v / a.range_m.powi(2));
    if !(x.is_finite() && x.abs() <= 2.0 * max_factor.ln()) {
        return Err(format!(
            "range_m {} is {:.3e} × the answer {} m, beyond max_factor² (a wrong join?)",
            r.range_m,
            r.range_m / a.range_m,
            a.range_m
        ));
    }
    if !(var_x.is_finite() && r.range_sigma_m < r.range_m) {
        return Err(format!(
            "range_sigma_m {} must be below range_m {}",
            r.range_sigma_m, r.range_m
        ));
    }
    Ok((x, var_x))
}

/// The calibration every request shares.
#[derive(Debug)]
pub struct Calibration {
    enabled: bool,
    settings: FactorSettings,
    max_cameras: usize,
    access: Access,
    epoch: Instant,
    state: Mutex<State>,
    state_file: Option<PathBuf>,
    /// Changes (accepted reports, resets) made so far, counted under the
    /// state's lock, and how many of them the state file holds: an
    /// acknowledgement waits until the second reaches the first.
    changes: AtomicU64,
    persisted: AtomicU64,
    /// Held while the state file is written.
    writing: Mutex<()>,
}

impl Calibration {
    /// The calibration of `c`, with the cameras of its state file when
    /// there is one; a file that cannot be read whole is an error that
    /// names it.
    pub fn new(c: &CalibrationConfig, max_id_bytes: usize) -> Result<Self, ServerError> {
        let epoch = Instant::now();
        let cameras = match &c.state_file {
            Some(path) => store::read(path, c.max_cameras, max_id_bytes, 0.0)
                .map_err(|e| ServerError::config("calibration.state_file", e))?,
            None => BTreeMap::new(),
        };
        for id in cameras.keys() {
            tracing::info!(camera_id = %id, "calibration state restored");
        }
        Ok(Self {
            enabled: c.enabled,
            settings: FactorSettings {
                min_reports: c.min_reports,
                max_factor: c.max_factor,
                horizon_s: c.horizon_s,
                huber_k: c.huber_k,
            },
            max_cameras: c.max_cameras,
            access: Access::new(&c.report_tokens.0),
            epoch,
            state: Mutex::new(State {
                window: Window::new(WindowBounds {
                    window_s: c.window_s,
                    bytes: c.window_bytes,
                    bytes_per_camera: c.window_bytes_per_camera,
                    cameras: c.max_cameras,
                }),
                cameras,
            }),
            state_file: c.state_file.clone(),
            changes: AtomicU64::new(0),
            persisted: AtomicU64::new(0),
            writing: Mutex::new(()),
        })
    }

    /// Where the state is kept, if anywhere.
    pub fn state_file(&self) -> Option<&Path> {
        self.state_file.as_deref()
    }

    /// Writes the state file if anything changed since the last write;
    /// blocking (file I/O and fsync). On failure the changes stay
    /// unwritten, for the next try.
    pub fn save_if_changed(&self) -> std::io::Result<bool> {
        self.persist_upto(self.changes.load(Ordering::Acquire))
    }

    /// Returns once every change made before the call is in the state
    /// file (at once when there is none, or nothing is unwritten), so a
    /// report or reset is acknowledged only when a crash can no longer
    /// lose it. Concurrent callers share writes: a caller that waited for
    /// the writer finds its change already written by the one before.
    pub async fn durable(self: &Arc<Self>) -> Result<(), ServerError> {
        let target = self.changes.load(Ordering::Acquire);
        if self.state_file.is_none() || self.persisted.load(Ordering::Acquire) >= target {
            return Ok(());
        }
        let me = self.clone();
        let written = tokio::task::spawn_blocking(move || me.persist_upto(target))
            .await
            .map_err(|e| ServerError::Internal(format!("calibration state writer: {e}")))?;
        written.map(|_| ()).map_err(|e| {
            tracing::error!(error = %e, path = ?self.state_file, "could not write the calibration state file");
            ServerError::Unavailable(format!(
                "the change was made but could not be written to the calibration state file ({e}); \
                 it is kept in memory and written by the next write that succeeds"
            ))
        })
    }

    /// Writes the state, with at least the first `target` changes, unless
    /// the file already holds them; blocking.
    fn persist_upto(&self, target: u64) -> std::io::Result<bool> {
        let Some(path) = &self.state_file else {
            return Ok(false);
        };
        // One writer at a time, so an older state never renames over a
        // newer one (acknowledgements, the periodic writer and the last
        // save at shutdown).
        let _writing = self
            .writing
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if self.persisted.load(Ordering::Acquire) >= target {
            return Ok(false);
        }
        // Copied under the state's lock with the count of the changes the
        // copy holds, serialised outside it.
        let now = self.now_s();
        let (saved, holds) = {
            let st = self.lock();
            let saved: Vec<_> = st
                .cameras
                .iter()
                .map(|(id, f)| (id.clone(), f.saved(now)))
                .collect();
            (saved, self.changes.load(Ordering::Acquire))
        };
        store::write(path, &store::encode(saved))?;
        self.persisted.store(holds, Ordering::Release);
        Ok(true)
    }

    /// Whether only loopback callers may report.
    pub fn loopback_only(&self) -> bool {
        self.access.loopback_only()
    }

    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // The state is consistent after every statement that changes it, so
        // a panic elsewhere while it was held leaves nothing half-done.
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn describe_one(&self, camera_id: &str, f: &Factor) -> proto::CameraCalibration {
        let s = &self.settings;
        proto::CameraCalibration {
            camera_id: camera_id.to_owned(),
            reports: f.reports(),
            factor: f.factor(s),
            log_sigma: f.log_var().sqrt(),
            applied: f.applied(s),
        }
    }

    /// Keeps the response's OK answers for reports to join with, then
    /// multiplies them by the camera's factor once it applies: the
    /// variance by its square, plus the factor's own uncertainty. An
    /// answer the factor would take out of `bounds_m` (the plausible
    /// ranges) stays uncalibrated.
    pub fn answered(&self, resp: &mut proto::EstimateResponse, bounds_m: (f64, f64)) {
        if !self.enabled || resp.estimates.is_empty() {
            return;
        }
        let ok = proto::DetectionStatus::Ok as i32;
        let now = self.now_s();
        let applied = {
            let mut st = self.lock();
            for e in resp.estimates.iter().filter(|e| e.status == ok) {
                // An answer without an id cannot be named by a report.
                if !e.detection_id.is_empty() {
                    let answer = Answer {
                        range_m: f64::from(e.range_m),
                        variance_m2: e.range_variance_m2.map(f64::from),
                        at_s: now,
                        reported: false,
                    };
                    let track = match (&resp.capture_time, e.track_id.is_empty()) {
                        (Some(t), false) => Some((e.track_id.clone(), t.seconds, t.nanos)),
                        _ => None,
                    };
                    st.window.insert(
                        &resp.camera_id,
                        resp.frame_id,
                        &e.detection_id,
                        track,
                        answer,
                    );
                }
            }
            metrics::gauge!(crate::metrics::CALIBRATION_WINDOW_BYTES).set(st.window.bytes() as f64);
            st.cameras
                .get(&resp.camera_id)
                .filter(|f| f.applied(&self.settings))
                .map(|f| (f.factor(&self.settings), f.log_var()))
        };
        let Some((k, log_var)) = applied else {
            return;
        };
        for e in resp.estimates.iter_mut().filter(|e| e.status == ok) {
            let r = f64::from(e.range_m) * k;
            if !(bounds_m.0..=bounds_m.1).contains(&r) {
                continue;
            }
            e.range_m = r as f32;
            e.range_ft = (f64::from(e.range_ft) * k) as f32;
            e.range_variance_m2 = e
                .range_variance_m2
                .map(|v| (f64::from(v) * k * k + r * r * log_var) as f32);
            e.calibration_factor = Some(k as f32);
        }
    }

    /// PERMISSION_DENIED unless the caller may report or reset.
    pub fn check_caller(
        &self,
        metadata: &MetadataMap,
        peer: Option<SocketAddr>,
    ) -> Result<(), ServerError> {
        self.access.check(metadata, peer)
    }

    /// Joins one report with its answer and takes it into the camera's
    /// factor. Ids over `max_id_bytes` are INVALID_ARGUMENT; everything
    /// else that cannot be taken is an ack that says why.
    pub fn report(
        &self,
        r: &proto::TruthReport,
        max_id_bytes: usize,
    ) -> Result<proto::TruthAck, ServerError> {
        for (field, v) in [
            ("camera_id", &r.camera_id),
            ("detection_id", &r.detection_id),
            ("track_id", &r.track_id),
            ("source", &r.source),
        ] {
            if let Some(why) = crate::validate::id_over(field, v, max_id_bytes) {
                return Err(ServerError::InvalidArgument(why));
            }
        }
        let ack = self.take(r);
        let status =
            proto::TruthStatus::try_from(ack.status).unwrap_or(proto::TruthStatus::Unspecified);
        metrics::counter!(crate::metrics::TRUTH_REPORTS, "status" => status.as_str_name())
            .increment(1);
        if let Some(c) = &ack.calibration {
            metrics::gauge!(crate::metrics::CALIBRATION_FACTOR, "camera_id" => c.camera_id.clone())
                .set(if c.applied { c.factor } else { 1.0 });
        }
        tracing::info!(
            camera_id = %r.camera_id,
            frame_id = r.frame_id,
            detection_id = %r.detection_id,
            source = %r.source,
            status = status.as_str_name(),
            log_ratio = ack.log_ratio,
            "truth report"
        );
        Ok(ack)
    }

    /// The reports an EstimateRequest carries, each acknowledged in order:
    /// refused, all of them, when the caller may not report (`refused`
    /// says why), and one by one for an id over `max_id_bytes`.
    pub fn report_all(
        &self,
        reports: &[proto::TruthReport],
        refused: Option<&ServerError>,
        max_id_bytes: usize,
    ) -> Vec<proto::TruthAck> {
        let refuse = |message: String| proto::TruthAck {
            status: proto::TruthStatus::Refused as i32,
            message,
            log_ratio: None,
            calibration: None,
        };
        reports
            .iter()
            .map(|r| match refused {
                Some(e) => refuse(e.to_string()),
                None => self
                    .report(r, max_id_bytes)
                    .unwrap_or_else(|e| refuse(e.to_string())),
            })
            .collect()
    }

    fn take(&self, r: &proto::TruthReport) -> proto::TruthAck {
        let refused = |status: proto::TruthStatus, message: String, c| proto::TruthAck {
            status: status as i32,
            message,
            log_ratio: None,
            calibration: c,
        };
        if !self.enabled {
            return refused(
                proto::TruthStatus::Disabled,
                "calibration is off (calibration.enabled = false)".into(),
                None,
            );
        }
        for (field, v) in [("range_m", r.range_m), ("range_sigma_m", r.range_sigma_m)] {
            if !(v.is_finite() && v > 0.0) {
                return refused(
                    proto::TruthStatus::Invalid,
                    format!("{field} must be finite and > 0 (got {v})"),
                    None,
                );
            }
        }
        let by = if !r.detection_id.is_empty() {
            By::Detection(r.frame_id, r.detection_id.clone())
        } else if let (false, Some(t)) = (r.track_id.is_empty(), &r.capture_time) {
            By::Track((r.track_id.clone(), t.seconds, t.nanos))
        } else {
            return refused(
                proto::TruthStatus::Invalid,
                "a report names its answer by detection_id (with frame_id), or by track_id \
                 with capture_time"
                    .into(),
                None,
            );
        };
        let now = self.now_s();
        let mut st = self.lock();
        let current = |st: &State| {
            st.cameras
                .get(&r.camera_id)
                .map(|f| self.describe_one(&r.camera_id, f))
        };
        if !st.cameras.contains_key(&r.camera_id) && st.cameras.len() >= self.max_cameras {
            return refused(
                proto::TruthStatus::CameraLimit,
                format!(
                    "{} cameras already have calibration state (calibration.max_cameras)",
                    st.cameras.len()
                ),
                None,
            );
        }
        let max_factor = self.settings.max_factor;
        let joined = st
            .window
            .take(&r.camera_id, &by, now, |a| judge(r, a, max_factor));
        let (x, var_x) = match joined {
            Ok(Ok(v)) => v,
            Ok(Err(message)) => {
                return refused(proto::TruthStatus::Invalid, message, current(&st));
            }
            Err(Miss::NoMatch) => {
                return refused(
                    proto::TruthStatus::NoMatch,
                    format!(
                        "no OK answer for camera {:?}, {} in the window (never answered, or \
                         older than calibration.window_s, or evicted by its byte bounds)",
                        r.camera_id,
                        match &by {
                            By::Detection(f, d) => format!("frame {f}, detection {d:?}"),
                            By::Track((t, s, n)) => format!("track {t:?} at {s}.{n:09} s"),
                        }
                    ),
                    current(&st),
                );
            }
            Err(Miss::Duplicate) => {
                return refused(
                    proto::TruthStatus::Duplicate,
                    "this answer already had a report; the first one counts".into(),
                    current(&st),
                );
            }
            Err(Miss::Ambiguous) => {
                return refused(
                    proto::TruthStatus::Invalid,
                    "several answers share this track_id and capture_time: name the answer by \
                     frame_id and detection_id"
                        .into(),
                    current(&st),
                );
            }
        };
        let f = st.cameras.entry(r.camera_id.clone()).or_default();
        f.add(x, var_x, now, &self.settings);
        self.changes.fetch_add(1, Ordering::AcqRel);
        proto::TruthAck {
            status: proto::TruthStatus::Accepted as i32,
            message: String::new(),
            log_ratio: Some(x),
            calibration: Some(self.describe_one(&r.camera_id, f)),
        }
    }

    /// Forgets a camera's reports; its answers are uncalibrated again.
    pub fn reset(&self, camera_id: &str) -> proto::CameraCalibration {
        // Only a camera with state has a series (max_cameras bounds them).
        let removed = {
            let mut st = self.lock();
            let removed = st.cameras.remove(camera_id).is_some();
            if removed {
                self.changes.fetch_add(1, Ordering::AcqRel);
            }
            removed
        };
        if removed {
            metrics::gauge!(crate::metrics::CALIBRATION_FACTOR, "camera_id" => camera_id.to_owned())
                .set(1.0);
        }
        tracing::info!(camera_id, "calibration reset");
        self.describe_one(camera_id, &Factor::default())
    }

    /// Every camera with state, for `GetModelInfo`.
    pub fn describe(&self) -> Vec<proto::CameraCalibration> {
        let st = self.lock();
        st.cameras
            .iter()
            .map(|(id, f)| self.describe_one(id, f))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_keys_are_named() {
        CalibrationConfig::default().check().unwrap();
        for (c, key) in [
            (
                CalibrationConfig {
                    max_factor: 1.0,
                    ..Default::default()
                },
                "calibration.max_factor",
            ),
            (
                CalibrationConfig {
                    window_bytes_per_camera: 64 << 20,
                    ..Default::default()
                },
                "calibration.window_bytes_per_camera",
            ),
            (
                CalibrationConfig {
                    report_tokens: Tokens(vec!["short".into()]),
                    ..Default::default()
                },
                "calibration.report_tokens[0]",
            ),
            (
                CalibrationConfig {
                    min_reports: 0,
                    ..Default::default()
                },
                "calibration.min_reports",
            ),
        ] {
            let e = c.check().unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
        let c = CalibrationConfig {
            report_tokens: Tokens(vec!["a-long-enough-token".into()]),
            ..Default::default()
        };
        assert!(!format!("{c:?}").contains("a-long-enough-token"));
    }

    fn response(camera: &str, frame_id: u64, ranges: &[(&str, f32)]) -> proto::EstimateResponse {
        proto::EstimateResponse {
            camera_id: camera.into(),
            frame_id,
            estimates: ranges
                .iter()
                .map(|(id, r)| proto::RangeEstimate {
                    detection_id: (*id).into(),
                    status: proto::DetectionStatus::Ok as i32,
                    range_m: *r,
                    range_ft: *r / 0.3048,
                    range_variance_m2: Some(r * r * 0.01),
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        }
    }

    fn truth(camera: &str, frame_id: u64, det: &str, range_m: f64) -> proto::TruthReport {
        proto::TruthReport {
            camera_id: camera.into(),
            frame_id,
            detection_id: det.into(),
            range_m,
            range_sigma_m: 1.0,
            source: "gps".into(),
            ..Default::default()
        }
    }

    impl Calibration {
        fn with(c: CalibrationConfig) -> Self {
            Self::new(&c, 256).unwrap()
        }
    }

    #[tokio::test]
    async fn an_acknowledged_change_is_in_the_file_before_durable_returns() {
        let dir = tempfile::tempdir().unwrap();
        let c = CalibrationConfig {
            min_reports: 1,
            state_file: Some(dir.path().join("state.json")),
            // The periodic writer never runs in this test anyway; the
            // point is that durable() alone writes.
            state_write_interval_s: 3600.0,
            ..Default::default()
        };
        let cal = Arc::new(Calibration::new(&c, 256).unwrap());
        cal.durable().await.unwrap();
        assert!(
            !dir.path().join("state.json").exists(),
            "nothing to write yet"
        );
        let mut r = response("a", 1, &[("d", 100.0), ("e", 100.0)]);
        cal.answered(&mut r, (1.0, 1e4));
        cal.report(&truth("a", 1, "d", 130.0), 256).unwrap();
        cal.durable().await.unwrap();
        // What a process started now (after a crash) would restore.
        let restored = Calibration::new(&c, 256).unwrap().describe();
        assert_eq!(restored.len(), 1);
        assert_eq!(restored[0].reports, 1);
        assert!(!cal.save_if_changed().unwrap(), "already written");
        cal.report(&truth("a", 1, "e", 130.0), 256).unwrap();
        cal.reset("a");
        cal.durable().await.unwrap();
        assert!(Calibration::new(&c, 256).unwrap().describe().is_empty());
        // An unwritable file is an error for the caller, and the change is
        // written by the next try that can.
        std::fs::remove_dir_all(dir.path()).unwrap();
        let mut r = response("b", 2, &[("d", 100.0)]);
        cal.answered(&mut r, (1.0, 1e4));
        cal.report(&truth("b", 2, "d", 130.0), 256).unwrap();
        let e = cal.durable().await.unwrap_err();
        assert!(matches!(e, ServerError::Unavailable(_)), "{e}");
        std::fs::create_dir_all(dir.path()).unwrap();
        cal.durable().await.unwrap();
        assert_eq!(Calibration::new(&c, 256).unwrap().describe().len(), 1);
    }

    #[test]
    fn the_state_file_survives_a_restart_and_a_corrupt_one_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let c = CalibrationConfig {
            min_reports: 1,
            state_file: Some(dir.path().join("state.json")),
            ..Default::default()
        };
        let cal = Calibration::new(&c, 256).unwrap();
        assert!(!cal.save_if_changed().unwrap(), "nothing changed yet");
        let mut r = response("a", 1, &[("d", 100.0)]);
        cal.answered(&mut r, (1.0, 1e4));
        cal.report(&truth("a", 1, "d", 130.0), 256).unwrap();
        assert!(cal.save_if_changed().unwrap());
        assert!(!cal.save_if_changed().unwrap());
        let again = Calibration::new(&c, 256).unwrap();
        let d = again.describe();
        assert_eq!(d.len(), 1);
        assert!((d[0].factor - 1.3).abs() < 1e-6 && d[0].applied, "{d:?}");
        std::fs::write(c.state_file.as_ref().unwrap(), "{\"version\": 1, \"cam").unwrap();
        let e = Calibration::new(&c, 256).unwrap_err().to_string();
        assert!(
            e.contains("calibration.state_file") && e.contains("state.json"),
            "{e}"
        );
    }

    #[test]
    fn reports_calibrate_later_answers_of_their_camera_only() {
        let cal = Calibration::with(CalibrationConfig {
            min_reports: 3,
            ..Default::default()
        });
        let bounds = (1.0, 10_000.0);
        for frame in 0..3u64 {
            let mut r = response("a", frame, &[("d", 100.0)]);
            cal.answered(&mut r, bounds);
            assert_eq!(r.estimates[0].calibration_factor, None);
            let ack = cal.report(&truth("a", frame, "d", 125.0), 256).unwrap();
            assert_eq!(ack.status, proto::TruthStatus::Accepted as i32, "{ack:?}");
            assert!((ack.log_ratio.unwrap() - 1.25f64.ln()).abs() < 1e-6);
        }
        let mut r = response("a", 9, &[("d", 200.0)]);
        cal.answered(&mut r, bounds);
        let e = &r.estimates[0];
        assert!((e.calibration_factor.unwrap() - 1.25).abs() < 1e-5, "{e:?}");
        assert!((e.range_m - 250.0).abs() < 1e-3);
        assert!((e.range_ft * 0.3048 - e.range_m).abs() < 1e-3);
        assert!(e.range_variance_m2.unwrap() > 250.0 * 250.0 * 0.01);
        let mut other = response("b", 9, &[("d", 200.0)]);
        cal.answered(&mut other, bounds);
        assert_eq!(other.estimates[0].range_m, 200.0);
        // The answer kept for frame 9 is the model's, not the calibrated one.
        let ack = cal.report(&truth("a", 9, "d", 250.0), 256).unwrap();
        assert!((ack.log_ratio.unwrap() - 1.25f64.ln()).abs() < 1e-6);
        assert_eq!(cal.describe().len(), 1);
        let reset = cal.reset("a");
        assert!(!reset.applied && reset.reports == 0);
        let mut r = response("a", 10, &[("d", 200.0)]);
        cal.answered(&mut r, bounds);
        assert_eq!(r.estimates[0].calibration_factor, None);
    }

    #[test]
    fn bad_reports_change_nothing() {
        let cal = Calibration::with(CalibrationConfig {
            max_cameras: 1,
            ..Default::default()
        });
        let mut r = response("a", 1, &[("d", 100.0)]);
        cal.answered(&mut r, (1.0, 1e4));
        let status = |t: proto::TruthReport| cal.report(&t, 256).unwrap().status;
        use proto::TruthStatus as S;
        assert_eq!(status(truth("a", 1, "x", 90.0)), S::NoMatch as i32);
        assert_eq!(status(truth("a", 1, "d", f64::NAN)), S::Invalid as i32);
        assert_eq!(
            status(proto::TruthReport {
                range_sigma_m: 0.0,
                ..truth("a", 1, "d", 90.0)
            }),
            S::Invalid as i32
        );
        // Not finite after the division, far beyond max_factor², or a σ
        // as large as the truth: refused, and the answer still open.
        for bad in [
            truth("a", 1, "d", 5e-324),
            truth("a", 1, "d", f64::MAX),
            truth("a", 1, "d", 1000.0),
            proto::TruthReport {
                range_sigma_m: 1e300,
                ..truth("a", 1, "d", 90.0)
            },
        ] {
            assert_eq!(status(bad.clone()), S::Invalid as i32, "{bad:?}");
        }
        assert_eq!(status(truth("a", 1, "d", 90.0)), S::Accepted as i32);
        assert_eq!(status(truth("a", 1, "d", 90.0)), S::Duplicate as i32);
        let mut b = response("b", 1, &[("d", 100.0)]);
        cal.answered(&mut b, (1.0, 1e4));
        assert_eq!(status(truth("b", 1, "d", 90.0)), S::CameraLimit as i32);
        let e = cal
            .report(&truth(&"c".repeat(300), 1, "d", 1.0), 256)
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        let off = Calibration::with(CalibrationConfig {
            enabled: false,
            ..Default::default()
        });
        assert_eq!(
            off.report(&truth("a", 1, "d", 90.0), 256).unwrap().status,
            S::Disabled as i32
        );
    }
}
