//! Backgrounds with the clutter that matters at long range: sky gradients,
//! clouds, sun glare, a horizon with trees and buildings, and birds as
//! distractors. The camera is static within a flight, as in real footage,
//! so the background is rendered once per flight and birds move over it.

use rand::Rng;

use super::camera::{Camera, Vec3, normalize};

/// One flight's static scenery plus what the frames need to finish it.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Packed RGB background, `width × height × 3`.
    pub background: Vec<u8>,
    pub sun: Vec3,
    pub haze_colour: [f32; 3],
    /// Metres over which the atmosphere hides ~63 % of an object's contrast.
    pub visibility_m: f64,
    pub birds: Vec<Bird>,
    pub weather: &'static str,
}

/// A bird crossing the frame at constant velocity, flapping.
#[derive(Debug, Clone, Copy)]
pub struct Bird {
    pub start: (f64, f64),
    pub velocity: (f64, f64),
    pub half_span_px: f64,
    pub flap_rate: f64,
    pub grey: f32,
}

pub(super) fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * t)
}

fn smoothstep(lo: f32, hi: f32, x: f32) -> f32 {
    let t = ((x - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Lattice value noise with a per-flight seed. Hand-written because it is a
/// dozen lines and the hot loop of background rendering (millions of calls).
#[derive(Debug, Clone, Copy)]
pub(super) struct Noise(pub(super) u32);

impl Noise {
    pub(super) fn lattice(self, x: i32, y: i32) -> f32 {
        let mut h =
            (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ self.0;
        h ^= h >> 13;
        h = h.wrapping_mul(0x5bd1_e995);
        h ^= h >> 15;
        (h & 0xffff) as f32 / 65535.0
    }

    pub(super) fn value(self, x: f32, y: f32) -> f32 {
        let (xi, yi) = (x.floor() as i32, y.floor() as i32);
        let (fx, fy) = (x - xi as f32, y - yi as f32);
        let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
        let a = self.lattice(xi, yi) + (self.lattice(xi + 1, yi) - self.lattice(xi, yi)) * sx;
        let b = self.lattice(xi, yi + 1)
            + (self.lattice(xi + 1, yi + 1) - self.lattice(xi, yi + 1)) * sx;
        a + (b - a) * sy
    }

    /// Fractal sum in 0..1.
    pub(super) fn fbm(self, x: f32, y: f32, octaves: u32) -> f32 {
        let (mut sum, mut amp, mut freq, mut norm) = (0.0, 0.5, 1.0, 0.0);
        for o in 0..octaves {
            sum += amp * Noise(self.0.wrapping_add(o * 7919)).value(x * freq, y * freq);
            norm += amp;
            amp *= 0.5;
            freq *= 2.03;
        }
        sum / norm
    }
}

/// Sky colours, cloud cover and visibility of a weather.
fn atmosphere(weather: &str, rng: &mut impl Rng) -> ([f32; 3], [f32; 3], f32, f64) {
    match weather {
        "clear" => (
            [0.16, 0.36, 0.72],
            [0.62, 0.76, 0.92],
            rng.random_range(0.0..0.35),
            6000.0,
        ),
        "hazy" => (
            [0.38, 0.52, 0.72],
            [0.82, 0.85, 0.88],
            rng.random_range(0.1..0.4),
            1500.0,
        ),
        "overcast" => (
            [0.52, 0.55, 0.6],
            [0.78, 0.79, 0.8],
            rng.random_range(0.55..0.85),
            2500.0,
        ),
        _ => (
            [0.2, 0.27, 0.5],
            [0.95, 0.62, 0.38],
            rng.random_range(0.1..0.5),
            3000.0,
        ),
    }
}

/// Everything the sky above the horizon needs per pixel: gradient ends,
/// clouds and the sun's glare.
pub(super) struct Sky {
    zenith: [f32; 3],
    pub(super) horizon: [f32; 3],
    pub(super) cover: f32,
    noise: Noise,
    cloud_scale: f32,
    cloud_tint: f32,
    sun_px: Option<(f64, f64)>,
    glare: f32,
}

impl Sky {
    pub(super) fn row(&self, cam: &Camera, y: usize) -> [f32; 3] {
        let el = cam.elevation_of_row(y as f64 + 0.5);
        let t = ((el / 1.0).clamp(0.0, 1.0) as f32).powf(0.6);
        lerp3(self.horizon, self.zenith, t)
    }

    /// Clouds and glare over the row colour `c` at pixel `(x, y)`.
    pub(super) fn pixel(&self, cam: &Camera, x: usize, y: usize, mut c: [f32; 3]) -> [f32; 3] {
        let (xf, yf) = (x as f32, y as f32);
        let n = self
            .noise
            .fbm(xf / self.cloud_scale, yf / (self.cloud_scale * 0.45), 5);
        let density = smoothstep(1.0 - self.cover - 0.08, 1.0 - self.cover + 0.25, n);
        if density > 0.0 {
            let shadow = self.noise.fbm(
                xf / (self.cloud_scale * 0.5) + 31.0,
                yf / (self.cloud_scale * 0.3),
                3,
            );
            let cloud = [self.cloud_tint; 3].map(|v| v * (0.78 + 0.22 * shadow));
            c = lerp3(c, cloud, density * 0.95);
        }
        if let Some((sx, sy)) = self.sun_px {
            let d = ((x as f64 - sx).hypot(y as f64 - sy) / f64::from(cam.width)) as f32;
            let g = self.glare * ((-d * 6.0).exp() * 0.35 + (-d * 60.0).exp());
            c = c.map(|v| v + g * (1.0 - v));
        }
        c
    }
}

/// Draws the sun, sky and clouds of a weather (the draws every background
/// family shares, in the original generator's order).
pub(super) fn sky(
    cam: &Camera,
    weather: &'static str,
    rng: &mut impl Rng,
) -> (Sky, Vec3, f64, [f32; 3], Noise) {
    let (zenith, horizon, cover, visibility_m) = atmosphere(weather, rng);
    let jitter: [f32; 3] = std::array::from_fn(|_| rng.random_range(-0.04..0.04));
    let zenith = std::array::from_fn(|i| (zenith[i] + jitter[i]).clamp(0.0, 1.0));
    let sun_az: f64 = rng.random_range(-1.2..1.2);
    let sun_el: f64 = rng.random_range(0.15..1.0);
    let sun = normalize([
        sun_az.sin() * sun_el.cos(),
        sun_az.cos() * sun_el.cos(),
        sun_el.sin(),
    ]);
    let sun_px = cam.project(cam.to_camera([sun[0] * 1e6, sun[1] * 1e6, sun[2] * 1e6]));
    let glare = if weather == "overcast" {
        0.0
    } else {
        rng.random_range(0.2..0.9)
    };
    let noise = Noise(rng.random());
    let cloud_scale = rng.random_range(150.0..500.0f32) * cam.width as f32 / 1920.0;
    let cloud_tint: f32 = rng.random_range(0.85..1.0);
    let sky = Sky {
        zenith,
        horizon,
        cover,
        noise,
        cloud_scale,
        cloud_tint,
        sun_px,
        glare,
    };
    (sky, sun, visibility_m, horizon, noise)
}

pub(super) fn to_u8(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Draws a flight's scenery: the original generator's sky background.
pub fn build(cam: &Camera, rng: &mut impl Rng) -> Scene {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let weather = ["clear", "clear", "hazy", "overcast", "dusk"][rng.random_range(0..5)];
    let (sky, sun, visibility_m, horizon, noise) = sky(cam, weather, rng);
    let horizon_row = cam.horizon_row();
    let skyline = skyline(cam, rng, &noise);
    let ground = [
        rng.random_range(0.2..0.35),
        rng.random_range(0.3..0.42),
        rng.random_range(0.15..0.25),
    ];
    let mut bg = vec![0u8; w * h * 3];
    for (y, row) in bg.chunks_exact_mut(w * 3).enumerate() {
        let sky_row = sky.row(cam, y);
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let (xf, yf) = (x as f32, y as f32);
            let mut c = sky_row;
            if (y as f64) < horizon_row {
                c = sky.pixel(cam, x, y, c);
            }
            let top = horizon_row - skyline[x].0;
            if (y as f64) >= top {
                c = if (y as f64) < horizon_row {
                    let tex = noise.value(xf / 3.0, yf / 3.0) * 0.25 + 0.85;
                    lerp3(skyline[x].1.map(|v| v * tex), horizon, 0.35)
                } else {
                    let depth = ((y as f64 - horizon_row) / f64::from(cam.height)).min(1.0) as f32;
                    let tex = noise.fbm(xf / 40.0, yf / 12.0, 3) * 0.3 + 0.8;
                    lerp3(
                        horizon,
                        ground.map(|v| v * tex),
                        (depth * 6.0).min(1.0) * 0.85 + 0.15,
                    )
                };
            }
            px.copy_from_slice(&to_u8(c));
        }
    }
    let birds = birds(cam, rng, horizon_row);
    Scene {
        background: bg,
        sun,
        haze_colour: horizon,
        visibility_m,
        birds,
        weather,
    }
}

pub(super) fn birds(cam: &Camera, rng: &mut impl Rng, horizon_row: f64) -> Vec<Bird> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    (0..[0usize, 0, 1, 1, 2, 3][rng.random_range(0..6)])
        .map(|_| Bird {
            start: (
                rng.random_range(0.0..w as f64),
                rng.random_range(0.0..horizon_row.min(h as f64).max(1.0)),
            ),
            velocity: (rng.random_range(-12.0..12.0), rng.random_range(-3.0..3.0)),
            half_span_px: rng.random_range(2.0..9.0) * f64::from(cam.width) / 1920.0,
            flap_rate: rng.random_range(1.0..3.0),
            grey: rng.random_range(0.08..0.3),
        })
        .collect()
}

/// Height above the horizon (pixels) and colour of the tree/building line
/// per column, for scenery 300–1500 m away.
pub(super) fn skyline(cam: &Camera, rng: &mut impl Rng, noise: &Noise) -> Vec<(f64, [f32; 3])> {
    let w = cam.width as usize;
    let dist: f64 = rng.random_range(300.0..1500.0);
    let tree_m: f64 = rng.random_range(8.0..25.0);
    let tree = [
        rng.random_range(0.1..0.2),
        rng.random_range(0.18..0.3),
        rng.random_range(0.1..0.16),
    ];
    let mut line: Vec<(f64, [f32; 3])> = (0..w)
        .map(|x| {
            let n = f64::from(noise.fbm(x as f32 / 35.0 + 500.0, 0.5, 4));
            (cam.focal_px * tree_m * (0.4 + n) / dist, tree)
        })
        .collect();
    for _ in 0..rng.random_range(0..6) {
        let bw = rng.random_range(0.02..0.12) * w as f64;
        let x0 = rng.random_range(0.0..w as f64);
        let height = cam.focal_px * rng.random_range(10.0..60.0) / dist;
        let grey: f32 = rng.random_range(0.3..0.7);
        let tint = [grey, grey * 0.97, grey * 0.95];
        for slot in line.iter_mut().skip(x0 as usize).take(bw as usize) {
            if height > slot.0 {
                *slot = (height, tint);
            }
        }
    }
    line
}

/// Draws the birds at frame `t` as anti-aliased flapping chevrons.
pub fn draw_birds(frame: &mut [u8], width: u32, height: u32, birds: &[Bird], t: f64) {
    for b in birds {
        let cx = b.start.0 + b.velocity.0 * t;
        let cy = b.start.1 + b.velocity.1 * t;
        let flap = (t * b.flap_rate).sin() * 0.6;
        let s = b.half_span_px;
        let tips = [(cx - s, cy - s * flap), (cx + s, cy - s * flap)];
        let thick = (s * 0.35).max(0.8);
        let (x0, x1) = (
            (cx - s - 2.0).floor().max(0.0),
            (cx + s + 2.0).ceil().min(f64::from(width)),
        );
        let (y0, y1) = (
            (cy - s - 2.0).floor().max(0.0),
            (cy + s + 2.0).ceil().min(f64::from(height)),
        );
        if x0 >= x1 || y0 >= y1 {
            continue;
        }
        for y in y0 as usize..y1 as usize {
            for x in x0 as usize..x1 as usize {
                let p = (x as f64 + 0.5, y as f64 + 0.5);
                let d = tips
                    .iter()
                    .map(|&tip| segment_distance(p, (cx, cy), tip))
                    .fold(f64::INFINITY, f64::min);
                let cov = (thick / 2.0 + 0.5 - d).clamp(0.0, 1.0) as f32;
                if cov > 0.0 {
                    let o = (y * width as usize + x) * 3;
                    for k in 0..3 {
                        let bg = f32::from(frame[o + k]);
                        frame[o + k] = (bg + (b.grey * 255.0 - bg) * cov).round() as u8;
                    }
                }
            }
        }
    }
}

fn segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p.0 - a.0 - t * dx).hypot(p.1 - a.1 - t * dy)
}
