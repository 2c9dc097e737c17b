//! The window of recently answered detections that truth reports join
//! with: per camera, keyed by the request's frame_id and the detection's
//! detection_id, and found also by track_id and capture time (a radar
//! track knows when, not which frame), bounded in age and in bytes (per
//! camera and in all), the oldest answers going first.

use std::collections::{HashMap, VecDeque};

/// One OK answer as the model gave it, before any calibration: a report
/// is compared with what the model said, not with what an earlier factor
/// made of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    pub range_m: f64,
    pub variance_m2: Option<f64>,
    pub at_s: f64,
    pub reported: bool,
}

/// What one entry costs, beyond its detection_id: the map's and the
/// queue's slots (152 bytes inline), the hash tables' spare room and the
/// allocator's share of its strings, about twice that.
const ENTRY_BYTES: usize = 320;
/// What a track index slot costs beyond its strings.
const TRACK_BYTES: usize = 144;
/// What a camera with entries costs beyond them and its id.
const CAMERA_BYTES: usize = 256;

type Key = (u64, String);

/// A tracked answer's other name: its track_id and its request's
/// capture_time (seconds, nanos).
pub type TrackKey = (String, i64, i32);

#[derive(Debug, Default)]
struct CameraWindow {
    entries: HashMap<Key, (Answer, Option<TrackKey>)>,
    /// The first answer of each track key, and how many kept answers share
    /// it: more than one (a track_id on several detections of a frame) is
    /// ambiguous, and no report may join it by track.
    tracks: HashMap<TrackKey, (Key, u32)>,
    order: VecDeque<(Key, f64)>,
    bytes: usize,
}

impl CameraWindow {
    fn pop_oldest(&mut self) -> usize {
        let Some((key, _)) = self.order.pop_front() else {
            return 0;
        };
        let track = self.entries.remove(&key).and_then(|(_, t)| t);
        if let Some(t) = &track
            && let Some((_, n)) = self.tracks.get_mut(t)
        {
            *n -= 1;
            if *n == 0 {
                self.tracks.remove(t);
            }
        }
        let freed = entry_bytes(&key.1, track.as_ref());
        self.bytes -= freed;
        freed
    }

    fn expire(&mut self, now_s: f64, window_s: f64) -> usize {
        let mut freed = 0;
        while self
            .order
            .front()
            .is_some_and(|(_, at)| now_s - at > window_s)
        {
            freed += self.pop_oldest();
        }
        freed
    }
}

/// A tracked answer's id is held a third time, in the track index, with
/// its own slot.
fn entry_bytes(detection_id: &str, track: Option<&TrackKey>) -> usize {
    ENTRY_BYTES
        + 2 * detection_id.len()
        + track.map_or(0, |t| TRACK_BYTES + 2 * t.0.len() + detection_id.len())
}

/// The bounds of the window (`[calibration] window_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowBounds {
    pub window_s: f64,
    pub bytes: usize,
    pub bytes_per_camera: usize,
    /// Cameras with kept answers; a new one past it takes the place of the
    /// camera whose oldest answer is the oldest, so that finding the oldest
    /// answer of all stays a scan of at most this many.
    pub cameras: usize,
}

#[derive(Debug)]
pub struct Window {
    cameras: HashMap<String, CameraWindow>,
    bytes: usize,
    bounds: WindowBounds,
}

/// How a report names its answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum By {
    /// The request's frame_id and the detection's detection_id.
    Detection(u64, String),
    /// The detection's track_id and the request's capture_time.
    Track(TrackKey),
}

/// Why a report found no answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Miss {
    /// Never answered, not OK, or gone from the window.
    NoMatch,
    /// Already reported.
    Duplicate,
    /// Several kept answers share the track and capture time.
    Ambiguous,
}

impl Window {
    pub fn new(bounds: WindowBounds) -> Self {
        Self {
            cameras: HashMap::new(),
            bytes: 0,
            bounds,
        }
    }

    /// Bytes held now, as the bounds count them.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Keeps one answer, found by `track` too when it is tracked. The
    /// first answer of a (frame_id, detection_id) stays: a frame answered
    /// again (by anyone) neither reopens a reported answer nor changes
    /// what a report will be joined with.
    pub fn insert(
        &mut self,
        camera: &str,
        frame_id: u64,
        detection_id: &str,
        track: Option<TrackKey>,
        answer: Answer,
    ) {
        let b = self.bounds;
        let cost = entry_bytes(detection_id, track.as_ref());
        if cost + CAMERA_BYTES + camera.len() > b.bytes_per_camera.min(b.bytes) {
            return;
        }
        if !self.cameras.contains_key(camera) {
            while self.cameras.len() >= b.cameras.max(1) {
                let Some(oldest) = self.oldest_camera() else {
                    break;
                };
                self.drop_camera(&oldest);
            }
            self.cameras
                .insert(camera.to_owned(), CameraWindow::default());
            self.bytes += CAMERA_BYTES + camera.len();
        }
        let Some(w) = self.cameras.get_mut(camera) else {
            return;
        };
        self.bytes -= w.expire(answer.at_s, b.window_s);
        let key = (frame_id, detection_id.to_owned());
        if w.entries.contains_key(&key) {
            return;
        }
        w.order.push_back((key.clone(), answer.at_s));
        if let Some(t) = &track {
            w.tracks
                .entry(t.clone())
                .and_modify(|(_, n)| *n += 1)
                .or_insert((key.clone(), 1));
        }
        w.entries.insert(key, (answer, track));
        w.bytes += cost;
        self.bytes += cost;
        while w.bytes > b.bytes_per_camera - CAMERA_BYTES - camera.len() {
            self.bytes -= w.pop_oldest();
        }
        while self.bytes > b.bytes {
            let Some(oldest) = self.oldest_camera() else {
                break;
            };
            if let Some(w) = self.cameras.get_mut(&oldest) {
                self.bytes -= w.pop_oldest();
            }
            self.drop_if_empty(&oldest);
        }
    }

    /// The camera whose oldest answer is the oldest of all.
    fn oldest_camera(&self) -> Option<String> {
        self.cameras
            .iter()
            .filter_map(|(id, w)| w.order.front().map(|(_, at)| (id, *at)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(id, _)| id.clone())
    }

    fn drop_camera(&mut self, camera: &str) {
        if let Some(w) = self.cameras.remove(camera) {
            self.bytes -= w.bytes + CAMERA_BYTES + camera.len();
        }
    }

    fn drop_if_empty(&mut self, camera: &str) {
        if self
            .cameras
            .get(camera)
            .is_some_and(|w| w.entries.is_empty())
        {
            self.cameras.remove(camera);
            self.bytes -= CAMERA_BYTES + camera.len();
        }
    }

    /// What `accept` makes of the answer a report names, which is marked
    /// reported only when it accepts (a report refused for its own values
    /// leaves the answer open for a good one); an answer older than the
    /// window is gone.
    pub fn take<R, E>(
        &mut self,
        camera: &str,
        by: &By,
        now_s: f64,
        accept: impl FnOnce(&Answer) -> Result<R, E>,
    ) -> Result<Result<R, E>, Miss> {
        let window_s = self.bounds.window_s;
        let Some(w) = self.cameras.get_mut(camera) else {
            return Err(Miss::NoMatch);
        };
        self.bytes -= w.expire(now_s, window_s);
        let key = match by {
            By::Detection(frame_id, detection_id) => Some((*frame_id, detection_id.clone())),
            By::Track(t) => match w.tracks.get(t) {
                Some((_, n)) if *n > 1 => return Err(Miss::Ambiguous),
                found => found.map(|(k, _)| k.clone()),
            },
        };
        let found = match key.and_then(|k| w.entries.get_mut(&k)) {
            None => Err(Miss::NoMatch),
            Some((a, _)) if a.reported => Err(Miss::Duplicate),
            Some((a, _)) => {
                let r = accept(a);
                a.reported = r.is_ok();
                Ok(r)
            }
        };
        self.drop_if_empty(camera);
        found
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(at_s: f64) -> Answer {
        Answer {
            range_m: 100.0,
            variance_m2: Some(25.0),
            at_s,
            reported: false,
        }
    }

    fn take(w: &mut Window, camera: &str, by: &By, now_s: f64) -> Result<Answer, Miss> {
        w.take(camera, by, now_s, |a| Ok::<_, ()>(*a))
            .map(|r| r.unwrap_or_else(|()| unreachable!()))
    }

    fn by(frame_id: u64, detection_id: &str) -> By {
        By::Detection(frame_id, detection_id.to_owned())
    }

    const B: WindowBounds = WindowBounds {
        window_s: 60.0,
        bytes: 1 << 20,
        bytes_per_camera: 1 << 20,
        cameras: 64,
    };

    #[test]
    fn the_first_answer_stays_and_a_shared_track_is_ambiguous() {
        let mut w = Window::new(B);
        let t = |s: i64| ("trk".to_owned(), s, 0);
        w.insert("cam", 1, "d", Some(t(5)), answer(0.0));
        assert!(take(&mut w, "cam", &by(1, "d"), 1.0).is_ok());
        // Answered again (another caller, another track): still the first,
        // still reported.
        let other = Answer {
            range_m: 900.0,
            ..answer(2.0)
        };
        w.insert("cam", 1, "d", Some(t(6)), other);
        assert_eq!(take(&mut w, "cam", &by(1, "d"), 3.0), Err(Miss::Duplicate));
        assert_eq!(
            take(&mut w, "cam", &By::Track(t(6)), 3.0),
            Err(Miss::NoMatch)
        );
        // Two detections of one frame on one track: no join by track, each
        // by its own id; the index goes when both have.
        w.insert("cam", 2, "a", Some(t(7)), answer(4.0));
        w.insert("cam", 2, "b", Some(t(7)), other);
        assert_eq!(
            take(&mut w, "cam", &By::Track(t(7)), 5.0),
            Err(Miss::Ambiguous)
        );
        assert_eq!(
            take(&mut w, "cam", &by(2, "b"), 5.0).unwrap().range_m,
            900.0
        );
        assert_eq!(take(&mut w, "cam", &by(9, "z"), 100.0), Err(Miss::NoMatch));
        assert_eq!(w.bytes(), 0);
        assert!(w.cameras.is_empty());
    }

    #[test]
    fn a_new_camera_past_the_cap_takes_the_oldest_cameras_place() {
        let mut w = Window::new(WindowBounds { cameras: 3, ..B });
        for (i, cam) in ["a", "b", "c", "d"].iter().enumerate() {
            w.insert(cam, 1, "x", None, answer(i as f64));
        }
        assert_eq!(w.cameras.len(), 3);
        assert_eq!(take(&mut w, "a", &by(1, "x"), 5.0), Err(Miss::NoMatch));
        assert!(take(&mut w, "d", &by(1, "x"), 5.0).is_ok());
        let kept: usize = w
            .cameras
            .iter()
            .map(|(id, c)| c.bytes + CAMERA_BYTES + id.len())
            .sum();
        assert_eq!(w.bytes(), kept);
    }

    #[test]
    fn a_report_finds_its_answer_once_and_not_after_the_window() {
        let mut w = Window::new(B);
        let t = |s: i64| Some(("trk".to_owned(), s, 0));
        w.insert("cam", 7, "d1", t(100), answer(0.0));
        w.insert("cam", 8, "d1", t(101), answer(10.0));
        assert_eq!(
            take(&mut w, "cam", &by(7, "d1"), 5.0).unwrap().range_m,
            100.0
        );
        assert_eq!(take(&mut w, "cam", &by(7, "d1"), 5.0), Err(Miss::Duplicate));
        assert_eq!(
            take(&mut w, "cam", &By::Track(t(100).unwrap()), 5.0),
            Err(Miss::Duplicate)
        );
        assert_eq!(take(&mut w, "cam", &by(7, "d2"), 5.0), Err(Miss::NoMatch));
        assert_eq!(take(&mut w, "other", &by(7, "d1"), 5.0), Err(Miss::NoMatch));
        assert_eq!(
            take(&mut w, "cam", &By::Track(t(102).unwrap()), 5.0),
            Err(Miss::NoMatch)
        );
        assert!(
            take(&mut w, "cam", &By::Track(t(101).unwrap()), 6.0).is_ok(),
            "by track"
        );
        w.insert("cam", 9, "d1", None, answer(10.0));
        assert_eq!(
            take(&mut w, "cam", &by(9, "d1"), 71.0),
            Err(Miss::NoMatch),
            "expired"
        );
        assert_eq!(w.bytes(), 0, "an empty window holds nothing");
        assert!(w.cameras.is_empty());
    }

    #[test]
    fn bytes_stay_within_both_bounds_and_the_oldest_go_first() {
        let bounds = WindowBounds {
            window_s: 1e9,
            bytes: 60_000,
            bytes_per_camera: 24_000,
            cameras: 64,
        };
        let mut w = Window::new(bounds);
        for i in 0..1000u64 {
            for cam in ["a", "b", "c", "d"] {
                w.insert(
                    cam,
                    i,
                    "det",
                    Some((format!("t{}", i % 7), i as i64, 0)),
                    answer(i as f64),
                );
                assert!(w.bytes() <= bounds.bytes, "{}", w.bytes());
            }
        }
        for cam in ["a", "b", "c", "d"] {
            let c = &w.cameras[cam];
            assert!(c.bytes + CAMERA_BYTES < bounds.bytes_per_camera);
        }
        // The newest answers are kept, the oldest gone.
        assert!(take(&mut w, "d", &by(999, "det"), 999.0).is_ok());
        assert_eq!(take(&mut w, "a", &by(0, "det"), 999.0), Err(Miss::NoMatch));
        // The track index goes with its entries.
        for cam in ["a", "b", "c", "d"] {
            let c = &w.cameras[cam];
            assert!(c.tracks.values().all(|(k, _)| c.entries.contains_key(k)));
            assert!(c.tracks.len() <= c.entries.len());
        }
        // An id too long for any window is not kept at all.
        let mut small = Window::new(WindowBounds {
            bytes_per_camera: 300,
            ..bounds
        });
        small.insert("a", 1, &"x".repeat(400), None, answer(0.0));
        assert_eq!(small.bytes(), 0);
    }
}
