//! The style families' backgrounds below the horizon: terrain (fields,
//! woods and hills seen from a mast) and urban (buildings and streets seen
//! from a rooftop), over the same sky as [`super::scene`], so that the ground
//! lies behind a drone flying below the horizon.

use rand::Rng;

use super::camera::Camera;
use super::scene::{Noise, Scene, birds, lerp3, sky, skyline, to_u8};

/// Draws a flight's scenery for a background and lighting family, seen by
/// a camera `height_m` above the ground (terrain and urban scenes are
/// watched from a mast, hill or rooftop, so the ground lies behind a drone
/// below the horizon).
pub fn build_styled(
    cam: &Camera,
    height_m: f64,
    background: &str,
    lighting: &str,
    rng: &mut impl Rng,
) -> Scene {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let weather = if lighting == "haze" {
        "hazy"
    } else {
        ["clear", "clear", "hazy", "overcast", "dusk"][rng.random_range(0..5)]
    };
    let (mut sky, sun, mut visibility_m, mut horizon, noise) = sky(cam, weather, rng);
    if lighting == "haze" {
        visibility_m = rng.random_range(500.0..1200.0);
        horizon = lerp3(horizon, [0.86, 0.86, 0.85], 0.5);
        sky.horizon = horizon;
        sky.cover = sky.cover.min(0.2);
    }
    let horizon_row = cam.horizon_row();
    let skyline = skyline(cam, rng, &noise);
    let urban = background == "urban";
    let palette: Vec<[f32; 3]> = if urban {
        vec![[0.36, 0.36, 0.37], [0.42, 0.41, 0.4], [0.3, 0.31, 0.33]]
    } else {
        (0..5)
            .map(|_| {
                [
                    rng.random_range(0.18..0.55),
                    rng.random_range(0.25..0.5),
                    rng.random_range(0.1..0.28),
                ]
            })
            .collect()
    };
    let field_m: f64 = rng.random_range(40.0..160.0);
    let mut bg = vec![0u8; w * h * 3];
    for (y, row) in bg.chunks_exact_mut(w * 3).enumerate() {
        let sky_row = sky.row(cam, y);
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let mut c = sky_row;
            if (y as f64) < horizon_row {
                c = sky.pixel(cam, x, y, c);
                if background == "terrain" && (y as f64) >= horizon_row - skyline[x].0 {
                    let tex = noise.value(x as f32 / 3.0, y as f32 / 3.0) * 0.25 + 0.85;
                    c = lerp3(skyline[x].1.map(|v| v * tex), horizon, 0.35);
                }
            } else {
                let ray = cam.to_world(cam.unproject(x as f64 + 0.5, y as f64 + 0.5, 1.0));
                if ray[2] < -1e-6 {
                    let d = height_m / -ray[2];
                    let (gx, gy) = ((ray[0] * d) as f32, (ray[1] * d) as f32);
                    let cell = Noise(noise.0 ^ 0x5eed).lattice(
                        (f64::from(gx) / field_m).floor() as i32,
                        (f64::from(gy) / field_m).floor() as i32,
                    );
                    let mut g = palette[(cell * palette.len() as f32) as usize % palette.len()];
                    let detail = noise.fbm(gx / 6.0, gy / 6.0, 2) * 0.3 + 0.85;
                    g = g.map(|v| v * detail);
                    if !urban && noise.fbm(gx / 150.0 + 100.0, gy / 150.0, 3) > 0.6 {
                        g = [0.1, 0.17, 0.09].map(|v| v * detail);
                    }
                    let haze = (1.0 - (-d / visibility_m).exp()) as f32;
                    c = lerp3(g, horizon, haze);
                } else {
                    c = horizon;
                }
            }
            px.copy_from_slice(&to_u8(c));
        }
    }
    if urban {
        buildings(&mut bg, cam, height_m, visibility_m, horizon, rng);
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

/// Paints 8–24 buildings 250–900 m away, far to near, each a facade with a
/// grid of windows (3 m bays, 3.5 m floors) standing on the ground plane.
fn buildings(
    bg: &mut [u8],
    cam: &Camera,
    height_m: f64,
    visibility_m: f64,
    haze_colour: [f32; 3],
    rng: &mut impl Rng,
) {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut list: Vec<(f64, f64, f64, f64, [f32; 3])> = (0..rng.random_range(8..25))
        .map(|_| {
            let grey: f32 = rng.random_range(0.35..0.8);
            let tint = [
                grey,
                grey * rng.random_range(0.92..1.0),
                grey * rng.random_range(0.85..1.05),
            ];
            (
                rng.random_range(250.0..900.0),
                rng.random_range(-0.1..1.1) * w as f64,
                rng.random_range(15.0..60.0),
                rng.random_range(15.0..150.0),
                tint,
            )
        })
        .collect();
    list.sort_by(|a, b| b.0.total_cmp(&a.0));
    let horizon_row = cam.horizon_row();
    for (dist, cx, width_m, tall_m, tint) in list {
        let px_per_m = cam.focal_px / dist;
        let x0 = (cx - width_m * px_per_m / 2.0).max(0.0) as usize;
        let x1 = ((cx + width_m * px_per_m / 2.0).max(0.0) as usize).min(w);
        let top = horizon_row - (tall_m - height_m) * px_per_m;
        let base = horizon_row + height_m * px_per_m;
        let (y0, y1) = (top.max(0.0) as usize, (base.max(0.0) as usize).min(h));
        let haze = (1.0 - (-dist / visibility_m).exp()) as f32;
        let lit: f32 = rng.random_range(0.0..0.15);
        for y in y0..y1 {
            let up_m = (base - y as f64) / px_per_m;
            for x in x0..x1 {
                let across_m = (x as f64 - (cx - width_m * px_per_m / 2.0)) / px_per_m;
                let window = (across_m / 3.0).rem_euclid(1.0) > 0.25
                    && (up_m / 3.5).rem_euclid(1.0) > 0.3
                    && (up_m / 3.5).rem_euclid(1.0) < 0.8;
                let c = if window {
                    let on = Noise(0x77).lattice((across_m / 3.0) as i32, (up_m / 3.5) as i32);
                    if on < lit {
                        [0.95, 0.85, 0.55]
                    } else {
                        [0.18, 0.22, 0.28]
                    }
                } else {
                    tint
                };
                let o = (y * w + x) * 3;
                bg[o..o + 3].copy_from_slice(&to_u8(lerp3(c, haze_colour, haze)));
            }
        }
    }
}
