//! One synthetic flight: its plan (camera, airframe, trajectory, scenery,
//! sensor) and the frames it renders (the `writer` writes them out).

use super::airframe::AIRFRAMES;
use super::camera::Camera;
use super::config::SynthConfig;
use super::drone::{Drone, find_model};
use super::landscape;
use super::raster::{self, Extent, Look};
use super::scene::{self, Scene};
use super::sensor::{self, Encoder, SensorNoise};
use super::style::FlightStyle;
use crate::error::{Error, Result};
use rand::Rng;

const FT_PER_M: f64 = 1.0 / dronedar_core::units::METRES_PER_FOOT;
const MIN_RANGE_FT: f64 = 15.0;
const MAX_RANGE_FT: f64 = 660.0;

/// A smooth periodic signal: a sinusoid plus a weaker second harmonic.
#[derive(Debug, Clone, Copy)]
struct Wave {
    amp: f64,
    omega: f64,
    phase: f64,
}

impl Wave {
    fn random(rng: &mut impl Rng, amp: std::ops::Range<f64>, scale: f64, duration_s: f64) -> Self {
        // Cycles are counted over at least 10 s so that short flights move
        // at the pace of long ones instead of swinging through a whole cycle.
        let cycles = rng.random_range(0.3..1.5);
        Self {
            amp: rng.random_range(amp) * scale,
            omega: std::f64::consts::TAU * cycles / duration_s.max(10.0),
            phase: rng.random_range(0.0..std::f64::consts::TAU),
        }
    }

    fn at(&self, t: f64) -> f64 {
        self.amp
            * ((self.omega * t + self.phase).sin()
                + 0.3 * (2.3 * self.omega * t + 1.7 * self.phase).sin())
            / 1.3
    }
}

/// Everything about a flight drawn before its first frame.
#[derive(Debug, Clone)]
pub struct FlightPlan {
    pub camera: Camera,
    pub drone: Drone,
    pub style: FlightStyle,
    /// Camera height above the ground (0: on the ground, the drone always
    /// in the sky); a drone below the horizon stays above the ground.
    camera_height_m: f64,
    scene: Scene,
    noise: SensorNoise,
    noise_sigma: f32,
    centre: (f64, f64),
    wander: (Wave, Wave),
    range_ft: f64,
    /// The flight never comes nearer: its drone fits the frame there.
    min_range_ft: f64,
    range_wave: Wave,
    yaw0: f64,
    yaw_rate: f64,
    tilt: (Wave, Wave),
    exposure_s: f64,
    finish: Finish,
}

/// What the camera does to a frame after the optics have formed it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Finish {
    pub exposure_stops: f32,
    pub blur_sigma: f32,
    pub sharpen: f32,
    pub shake: Option<((f64, f64), f64, f64, f64)>,
    pub encoder: Encoder,
    pub quality: (u8, u8),
}

impl Finish {
    /// The original generator's: no exposure change, no blur, image-crate
    /// JPEG at the configured qualities.
    fn classic(cfg: &SynthConfig) -> Self {
        Self {
            exposure_stops: 0.0,
            blur_sigma: 0.0,
            sharpen: 0.0,
            shake: None,
            encoder: Encoder::ImageCrate,
            quality: cfg.jpeg_quality,
        }
    }

    /// Applies exposure, optics, sensor noise, sharpening and shake to the
    /// rendered frame, in a camera's order.
    fn apply(&self, plan: &FlightPlan, rgb: Vec<u8>, rng: &mut impl Rng) -> Vec<u8> {
        let (w, h) = (plan.camera.width, plan.camera.height);
        let mut rgb = rgb;
        if self.exposure_stops != 0.0 {
            sensor::expose(&mut rgb, self.exposure_stops);
        }
        if self.blur_sigma > 0.0 {
            rgb = sensor::gaussian_blur(&rgb, w, h, self.blur_sigma);
        }
        plan.noise.apply(&mut rgb, plan.noise_sigma, rng);
        if self.sharpen > 0.0 {
            sensor::unsharp(&mut rgb, w, h, self.sharpen);
        }
        if let Some((motion, wobble, period, phase)) = self.shake {
            rgb = sensor::shake(&rgb, w, h, motion, wobble, period, phase);
        }
        rgb
    }
}

/// Base range of a flight: most under 200 ft, a tail to about 650 ft.
fn draw_range_ft(rng: &mut impl Rng) -> f64 {
    match rng.random_range(0.0..1.0) {
        p if p < 0.5 => rng.random_range(25.0..110.0),
        p if p < 0.8 => rng.random_range(110.0..220.0),
        p if p < 0.95 => rng.random_range(220.0..420.0),
        _ => rng.random_range(420.0..620.0),
    }
}

/// The deepest dip of a flight's range below its base: the range wave's
/// largest amplitude is 0.35 (`exp(-0.35)` ≈ 0.705).
const RANGE_DIP: f64 = 0.70;

/// The widest a drone's span may appear, as a fraction of the frame width,
/// so the track can keep it wholly in the frame.
const MAX_SPAN_FILL: f64 = 0.5;

/// The nearest range (ft) at which a drone of `span_m` spans at most
/// [`MAX_SPAN_FILL`] of the frame: a 2 m wing before a 20° camera is 37 ft
/// off, a quadcopter never nearer than [`MIN_RANGE_FT`] anyway.
fn fit_range_ft(camera: &Camera, span_m: f64) -> f64 {
    let fit_m = camera.focal_px * span_m / (MAX_SPAN_FILL * f64::from(camera.width));
    (fit_m * FT_PER_M).clamp(MIN_RANGE_FT, MAX_RANGE_FT)
}

/// A base range from [`draw_range_ft`] at which the whole flight stays at
/// or beyond `min_range_ft`: the LRDDv3-like distribution above that range.
/// At [`MIN_RANGE_FT`] no draw is refused (the distribution starts at
/// 25 ft), so such flights draw what they always drew. A few redraws
/// suffice for real cameras; the last resort keeps the bound.
fn draw_range_beyond(min_range_ft: f64, rng: &mut impl Rng) -> f64 {
    let floor = min_range_ft / RANGE_DIP;
    for _ in 0..64 {
        let r = draw_range_ft(rng);
        if r >= floor {
            return r;
        }
    }
    floor.min(MAX_RANGE_FT)
}

impl FlightPlan {
    pub fn new(cfg: &SynthConfig, rng: &mut impl Rng) -> Self {
        let (lo, hi) = cfg.hfov_deg;
        let hfov = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        // Only a list of sizes costs a draw, so single-size sets stay
        // identical to what earlier versions made from the same seed.
        let (width, height) = if cfg.frame_sizes.is_empty() {
            (cfg.width, cfg.height)
        } else {
            cfg.frame_sizes[rng.random_range(0..cfg.frame_sizes.len())]
        };
        let camera = Camera::from_hfov(
            width,
            height,
            hfov,
            rng.random_range(3f64..25.0).to_radians(),
        );
        let drone = Drone::classic(&AIRFRAMES[rng.random_range(0..AIRFRAMES.len())]);
        let scene = scene::build(&camera, rng);
        // The original generator keeps its fixed nearest range whatever the
        // camera, so its sets stay byte for byte what they were.
        Self::finish_plan(
            cfg,
            camera,
            drone,
            FlightStyle::CLASSIC,
            0.0,
            scene,
            Finish::classic(cfg),
            0.25..0.6,
            MIN_RANGE_FT,
            rng,
        )
    }

    /// A flight drawn from style families: camera, airframe, scenery,
    /// lighting and sensor each from its family. The airframe model must be
    /// one of [`super::drone::CLASSES`].
    pub fn styled(cfg: &SynthConfig, mut style: FlightStyle, rng: &mut impl Rng) -> Result<Self> {
        let (class, model) = find_model(style.model)
            .ok_or_else(|| Error::Argument(format!("no airframe model {:?}", style.model)))?;
        let own = [(cfg.width, cfg.height)];
        let (sizes, (lo, hi)) = match style.camera_family() {
            Some(family) if !cfg.fixed_camera => family,
            _ => {
                style.camera = "fixed";
                let sizes: &[(u32, u32)] = if cfg.frame_sizes.is_empty() {
                    &own
                } else {
                    &cfg.frame_sizes
                };
                (sizes, cfg.hfov_deg)
            }
        };
        let (width, height) = sizes[rng.random_range(0..sizes.len())];
        let scaled = |side: u32| ((f64::from(side) * cfg.camera_scale).round() as u32).max(64);
        let (width, height) = (scaled(width), scaled(height));
        let hfov = rng.random_range(lo..=hi);
        let (pitch_deg, camera_height_m, centre_v) = match style.background {
            "terrain" => (
                rng.random_range(-2.0..6.0),
                rng.random_range(15.0..60.0),
                0.3..0.75,
            ),
            "urban" => (
                rng.random_range(0.0..12.0),
                rng.random_range(15.0..45.0),
                0.25..0.7,
            ),
            _ => (rng.random_range(3.0..25.0), 0.0, 0.25..0.6),
        };
        let camera = Camera::from_hfov(width, height, hfov, f64::to_radians(pitch_deg));
        let drone = Drone::draw(class.name, model, rng);
        style.airframe = class.name;
        let min_range_ft = fit_range_ft(&camera, drone.span_m);
        let scene = landscape::build_styled(
            &camera,
            camera_height_m,
            style.background,
            style.lighting,
            rng,
        );
        let exposure_stops = match style.lighting {
            "overexposed" => rng.random_range(1.0..2.0),
            "underexposed" => rng.random_range(-3.0..-1.5),
            _ => rng.random_range(-0.3..0.3),
        };
        let mut finish = Finish {
            exposure_stops,
            blur_sigma: 0.0,
            sharpen: 0.0,
            shake: None,
            encoder: Encoder::ImageCrate,
            quality: (60, 95),
        };
        match style.sensor {
            "soft" => {
                finish.blur_sigma = rng.random_range(0.6..1.3);
                finish.encoder = Encoder::JpegEncoder {
                    sampling: jpeg_encoder::SamplingFactor::R_4_2_0,
                    progressive: false,
                };
                finish.quality = (45, 90);
            }
            "shake" => {
                let (len, dir): (f64, f64) = (
                    rng.random_range(2.0..7.0),
                    rng.random_range(0.0..std::f64::consts::PI),
                );
                finish.shake = Some((
                    (len * dir.cos(), len * dir.sin()),
                    rng.random_range(0.5..2.0),
                    rng.random_range(150.0..600.0),
                    rng.random_range(0.0..std::f64::consts::TAU),
                ));
                finish.quality = (35, 75);
            }
            "noisy-sharpened" => {
                finish.sharpen = rng.random_range(0.6..1.5);
                finish.encoder = Encoder::JpegEncoder {
                    sampling: jpeg_encoder::SamplingFactor::R_4_2_2,
                    progressive: true,
                };
                finish.quality = (20, 50);
            }
            _ => {}
        }
        let mut plan = Self::finish_plan(
            cfg,
            camera,
            drone,
            style,
            camera_height_m,
            scene,
            finish,
            centre_v,
            min_range_ft,
            rng,
        );
        match style.sensor {
            "soft" => plan.noise_sigma = rng.random_range(2.0..6.0),
            "shake" => {
                plan.noise_sigma = rng.random_range(2.0..5.0);
                plan.exposure_s = 1.0 / rng.random_range(15.0..60.0);
            }
            "noisy-sharpened" => plan.noise_sigma = rng.random_range(6.0..12.0),
            _ => {}
        }
        Ok(plan)
    }

    /// The draws every flight makes after its camera, airframe and scenery,
    /// in the original generator's order.
    #[allow(clippy::too_many_arguments)]
    fn finish_plan(
        cfg: &SynthConfig,
        camera: Camera,
        drone: Drone,
        style: FlightStyle,
        camera_height_m: f64,
        scene: Scene,
        finish: Finish,
        centre_v: std::ops::Range<f64>,
        min_range_ft: f64,
        rng: &mut impl Rng,
    ) -> Self {
        let duration = f64::from(cfg.frames_per_flight) / cfg.fps;
        let noise = SensorNoise::new(rng);
        let (w, h) = (f64::from(camera.width), f64::from(camera.height));
        Self {
            camera,
            drone,
            style,
            camera_height_m,
            noise_sigma: rng.random_range(1.0..5.0),
            centre: (
                rng.random_range(0.3..0.7) * w,
                rng.random_range(centre_v) * h,
            ),
            wander: (
                Wave::random(rng, 0.0..0.25, w, duration),
                Wave::random(rng, 0.0..0.2, h, duration),
            ),
            range_ft: draw_range_beyond(min_range_ft, rng),
            min_range_ft,
            range_wave: Wave::random(rng, 0.05..0.35, 1.0, duration),
            yaw0: rng.random_range(0.0..std::f64::consts::TAU),
            yaw_rate: rng.random_range(-0.3..0.3),
            tilt: (
                Wave::random(rng, 0.0..0.25, 1.0, duration),
                Wave::random(rng, 0.0..0.2, 1.0, duration),
            ),
            exposure_s: 1.0 / rng.random_range(30.0..500.0),
            scene,
            noise,
            finish,
        }
    }

    /// Image position and range (ft) at time `t`, kept inside the frame and
    /// above the horizon so that the drone is always wholly visible in the sky.
    fn track(&self, t: f64) -> (f64, f64, f64) {
        let range_ft =
            (self.range_ft * self.range_wave.at(t).exp()).clamp(self.min_range_ft, MAX_RANGE_FT);
        let half = self.camera.focal_px * self.drone.span_m / (range_ft / FT_PER_M) * 0.6 + 4.0;
        let (w, h) = (f64::from(self.camera.width), f64::from(self.camera.height));
        let sky_floor = if self.camera_height_m > 0.0 {
            // Low enough to stand against the ground, high enough to stay
            // above it: depression δ with range · sin δ < 0.85 · height.
            let depression = (0.85 * self.camera_height_m / (range_ft / FT_PER_M))
                .min(0.95)
                .asin();
            let angle = (self.camera.pitch + depression).min(1.4);
            (h / 2.0 + self.camera.focal_px * angle.tan()).min(h)
        } else {
            (self.camera.horizon_row() - self.camera.focal_px * 0.01).min(h)
        };
        let u = (self.centre.0 + self.wander.0.at(t)).clamp(half, (w - half).max(half));
        let v = (self.centre.1 + self.wander.1.at(t)).clamp(half, (sky_floor - half).max(half));
        (u, v, range_ft)
    }
}

impl FlightPlan {
    /// The camera's processing of a rendered frame, then the JPEG quality it
    /// is written at (in that order: both draw from the flight's stream).
    pub(super) fn develop(&self, rgb: Vec<u8>, rng: &mut impl Rng) -> (Vec<u8>, u8) {
        let rgb = self.finish.apply(self, rgb, rng);
        let (lo, hi) = self.finish.quality;
        (rgb, rng.random_range(lo..=hi))
    }

    /// JPEG bytes of a developed frame, by the sensor family's encoder.
    pub(super) fn encode(&self, rgb: &[u8], quality: u8) -> std::result::Result<Vec<u8>, String> {
        self.finish
            .encoder
            .encode(rgb, self.camera.width, self.camera.height, quality)
    }

    pub(super) fn weather(&self) -> &'static str {
        self.scene.weather
    }
}

/// What one rendered frame is.
#[derive(Debug, Clone)]
pub struct RenderedFrame {
    pub rgb: Vec<u8>,
    pub range_ft: f64,
    /// Silhouette box (`None` if the drone left the frame).
    pub extent: Option<Extent>,
    pub yaw_deg: f64,
}

/// Renders frame `i` of a flight (before sensor noise and JPEG).
pub fn render_frame(plan: &FlightPlan, i: u32, fps: f64) -> RenderedFrame {
    let t = f64::from(i) / fps;
    let (u, v, range_ft) = plan.track(t);
    let cam = &plan.camera;
    let pos = cam.to_world(cam.unproject(u, v, range_ft / FT_PER_M));
    let (u2, v2, r2) = plan.track(t + plan.exposure_s);
    let pos2 = cam.to_world(cam.unproject(u2, v2, r2 / FT_PER_M));
    let blur = match (
        cam.project(cam.to_camera(pos)),
        cam.project(cam.to_camera(pos2)),
    ) {
        (Some(a), Some(b)) => (b.0 - a.0, b.1 - a.1),
        _ => (0.0, 0.0),
    };
    let yaw = plan.yaw0 + plan.yaw_rate * t;
    let rot = raster::attitude(yaw, plan.tilt.0.at(t), plan.tilt.1.at(t));
    let look = Look {
        sun: plan.scene.sun,
        haze_colour: plan.scene.haze_colour,
        haze: (1.0 - (-(range_ft / FT_PER_M) / plan.scene.visibility_m).exp()) as f32,
        blur,
    };
    let mut rgb = plan.scene.background.clone();
    scene::draw_birds(
        &mut rgb,
        cam.width,
        cam.height,
        &plan.scene.birds,
        f64::from(i),
    );
    let extent = raster::draw(&mut rgb, cam, &plan.drone.mesh, pos, &rot, &look);
    RenderedFrame {
        rgb,
        range_ft,
        extent,
        yaw_deg: yaw.to_degrees().rem_euclid(360.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::style::{Pool, StylePlan};
    use rand::SeedableRng;

    /// Styled flights of every pool, small frames (the nearest range a
    /// drone fits at does not depend on the frame's pixel count).
    fn plans(pool: Pool, n: u32) -> Vec<FlightPlan> {
        let cfg = SynthConfig {
            camera_scale: 0.1,
            frames_per_flight: 30,
            styles: Some(StylePlan::default()),
            ..SynthConfig::default()
        };
        let plan = StylePlan::default();
        (0..n)
            .map(|k| {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(u64::from(k) + 100);
                let style = plan.draw(pool, &mut rng);
                FlightPlan::styled(&cfg, style, &mut rng).unwrap()
            })
            .collect()
    }

    #[test]
    fn large_airframes_fit_the_frame_and_ranges_stay_lrddv3_like() {
        let mut winged = (0, 0);
        for pool in [Pool::Training, Pool::Shifted] {
            let (mut under_200, mut frames, mut tail) = (0, 0, 0);
            for p in plans(pool, 48) {
                let mut nearest = (f64::INFINITY, 0);
                for i in 0..30 {
                    let (_, _, r) = p.track(f64::from(i) / 5.0);
                    assert!((MIN_RANGE_FT..=MAX_RANGE_FT).contains(&r), "{r}");
                    assert!(r >= p.min_range_ft - 1e-9);
                    // The span never fills more than half the frame width.
                    let px = p.camera.focal_px * p.drone.span_m / (r / FT_PER_M);
                    assert!(px <= MAX_SPAN_FILL * f64::from(p.camera.width) + 1e-9);
                    frames += 1;
                    under_200 += usize::from(r < 200.0);
                    tail += usize::from(r > 300.0);
                    if r < nearest.0 {
                        nearest = (r, i);
                    }
                }
                // Where it comes nearest, the drone is wholly in the frame.
                let f = render_frame(&p, nearest.1, 5.0);
                assert!(
                    f.extent.is_some(),
                    "{} at {:.0} ft",
                    p.drone.name,
                    nearest.0
                );
                if matches!(p.drone.class, "fixed-wing" | "flying-wing") {
                    winged.0 += 1;
                    winged.1 += usize::from(p.min_range_ft > MIN_RANGE_FT);
                }
            }
            let share = under_200 as f64 / f64::from(frames);
            assert!(
                (0.6..0.9).contains(&share),
                "{pool:?}: {share} under 200 ft"
            );
            assert!(tail > 0, "{pool:?}: a long-range tail");
        }
        // Some wings were kept back by the frame, not by the fixed bound.
        assert!(winged.0 > 10 && winged.1 > 0, "{winged:?}");
    }

    #[test]
    fn the_nearest_range_grows_with_span_and_narrows_with_the_lens() {
        let wide = Camera::from_hfov(1920, 1080, 90.0, 0.1);
        let tele = Camera::from_hfov(3840, 2160, 20.0, 0.1);
        assert_eq!(fit_range_ft(&wide, 0.5), MIN_RANGE_FT);
        // span / tan(hfov / 2), whatever the pixel count.
        let want = 2.0 / 10f64.to_radians().tan() * FT_PER_M;
        assert!((fit_range_ft(&tele, 2.0) - want).abs() < 1e-6);
        let small = Camera::from_hfov(384, 216, 20.0, 0.1);
        assert!((fit_range_ft(&small, 2.0) - want).abs() < 1e-6);
        // Nothing is refused at the fixed bound, so those flights draw
        // what they always drew.
        let (mut a, mut b) = (
            rand_chacha::ChaCha8Rng::seed_from_u64(9),
            rand_chacha::ChaCha8Rng::seed_from_u64(9),
        );
        for _ in 0..200 {
            assert_eq!(
                draw_range_beyond(MIN_RANGE_FT, &mut a),
                draw_range_ft(&mut b)
            );
        }
        for _ in 0..200 {
            assert!(draw_range_beyond(60.0, &mut a) >= 60.0 / RANGE_DIP);
        }
    }
}
