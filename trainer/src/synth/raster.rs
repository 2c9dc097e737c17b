//! Rasterising a posed airframe into a frame: supersampled triangles with a
//! depth buffer, blended rotor discs, haze, motion blur and alpha compositing.
//!
//! The label box is the extent of the projected vertices, which is exactly
//! the silhouette's bounding box (the union of the triangles' extents), at
//! sub-pixel precision and independent of the supersampling.

use super::airframe::{Skin, Tri, normal};
use super::camera::{Camera, Vec3, add, dot, scale};

/// Row-major 3×3 rotation, body → world.
pub type Mat3 = [[f64; 3]; 3];

pub fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// Yaw about z, then pitch about y, then roll about x (aerospace order).
pub fn attitude(yaw: f64, pitch: f64, roll: f64) -> Mat3 {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sr, cr) = roll.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// How the drone is lit and seen.
#[derive(Debug, Clone, Copy)]
pub struct Look {
    /// Unit vector towards the sun, world frame.
    pub sun: Vec3,
    /// Colour the atmosphere blends distant objects towards.
    pub haze_colour: [f32; 3],
    /// Fraction of haze at this range, 0..1.
    pub haze: f32,
    /// Motion during the exposure, pixels.
    pub blur: (f64, f64),
}

/// The drone's box in frame pixels: `x_min, y_min, x_max, y_max`.
pub type Extent = [f64; 4];

/// Draws `mesh` at `pos` (world, metres) with attitude `rot` into the
/// packed RGB `frame`, returning the silhouette box, or `None` when the
/// drone is not wholly in front of the camera and inside the frame.
pub fn draw(
    frame: &mut [u8],
    cam: &Camera,
    mesh: &[Tri],
    pos: Vec3,
    rot: &Mat3,
    look: &Look,
) -> Option<Extent> {
    let (fw, fh) = (f64::from(cam.width), f64::from(cam.height));
    let mut projected = Vec::with_capacity(mesh.len());
    let mut ext = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for t in mesh {
        let mut p = [[0.0; 3]; 3];
        for (slot, v) in p.iter_mut().zip(t.v) {
            let q = cam.to_camera(add(pos, mat_vec(rot, v)));
            let (u, w) = cam.project(q)?;
            *slot = [u, w, q[2]];
            ext = [ext[0].min(u), ext[1].min(w), ext[2].max(u), ext[3].max(w)];
        }
        projected.push(p);
    }
    if ext[0] < 0.0 || ext[1] < 0.0 || ext[2] > fw || ext[3] > fh {
        return None;
    }
    let margin = look.blur.0.abs().max(look.blur.1.abs()).ceil() + 2.0;
    let x0 = (ext[0] - margin).floor().max(0.0) as usize;
    let y0 = (ext[1] - margin).floor().max(0.0) as usize;
    let x1 = ((ext[2] + margin).ceil().min(fw)) as usize;
    let y1 = ((ext[3] + margin).ceil().min(fh)) as usize;
    let (pw, ph) = (x1 - x0, y1 - y0);
    // Small drones get more samples per pixel: their edges are the signal.
    let ss = match pw.max(ph) {
        0..=64 => 8,
        65..=256 => 4,
        _ => 2,
    };
    let (sw, sh) = (pw * ss, ph * ss);
    let mut depth = vec![f64::INFINITY; sw * sh];
    let mut colour = vec![[0f32; 3]; sw * sh];
    let mut alpha = vec![0f32; sw * sh];
    for (t, p) in mesh.iter().zip(&projected) {
        let shade = shade(t, rot, pos, look.sun);
        let hazed = |tone: f32| {
            let c = t.colour.map(|x| x * shade * tone);
            std::array::from_fn::<f32, 3, _>(|i| {
                c[i] * (1.0 - look.haze) + look.haze_colour[i] * look.haze
            })
        };
        let c = hazed(1.0);
        let skinned = t.skin != Skin::Plain;
        // Triangle corners in sample coordinates.
        let s = p.map(|q| {
            [
                (q[0] - x0 as f64) * ss as f64,
                (q[1] - y0 as f64) * ss as f64,
                q[2],
            ]
        });
        let area = edge(s[0], s[1], s[2]);
        if area.abs() < 1e-12 {
            continue;
        }
        let bx0 = s
            .iter()
            .map(|q| q[0])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let by0 = s
            .iter()
            .map(|q| q[1])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let bx1 = (s.iter().map(|q| q[0]).fold(0.0, f64::max).ceil() as usize).min(sw);
        let by1 = (s.iter().map(|q| q[1]).fold(0.0, f64::max).ceil() as usize).min(sh);
        for sy in by0..by1 {
            for sx in bx0..bx1 {
                let pt = [sx as f64 + 0.5, sy as f64 + 0.5, 0.0];
                let w0 = edge(s[1], s[2], pt) / area;
                let w1 = edge(s[2], s[0], pt) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * s[0][2] + w1 * s[1][2] + w2 * s[2][2];
                let i = sy * sw + sx;
                if t.alpha >= 1.0 {
                    if z < depth[i] {
                        depth[i] = z;
                        colour[i] = if skinned {
                            let p = std::array::from_fn(|k| {
                                w0 * t.v[0][k] + w1 * t.v[1][k] + w2 * t.v[2][k]
                            });
                            hazed(t.skin.tone(p))
                        } else {
                            c
                        };
                        alpha[i] = 1.0;
                    }
                } else if z < depth[i] {
                    // Rotor blur over whatever is behind it (body or sky).
                    let a = t.alpha;
                    let under = alpha[i];
                    let out_a = a + under * (1.0 - a);
                    for k in 0..3 {
                        colour[i][k] = (c[k] * a + colour[i][k] * under * (1.0 - a)) / out_a;
                    }
                    alpha[i] = out_a;
                }
            }
        }
    }
    // Box-filter the samples to premultiplied pixels.
    let inv = 1.0 / (ss * ss) as f32;
    let mut pre = vec![[0f32; 4]; pw * ph];
    for py in 0..ph {
        for px in 0..pw {
            let mut acc = [0f32; 4];
            for sy in py * ss..(py + 1) * ss {
                for sx in px * ss..(px + 1) * ss {
                    let i = sy * sw + sx;
                    let a = alpha[i];
                    acc[0] += colour[i][0] * a;
                    acc[1] += colour[i][1] * a;
                    acc[2] += colour[i][2] * a;
                    acc[3] += a;
                }
            }
            pre[py * pw + px] = acc.map(|v| v * inv);
        }
    }
    let pre = motion_blur(&pre, pw, ph, look.blur);
    let stride = cam.width as usize * 3;
    for py in 0..ph {
        for px in 0..pw {
            let [r, g, b, a] = pre[py * pw + px];
            if a <= 0.0 {
                continue;
            }
            let o = (y0 + py) * stride + (x0 + px) * 3;
            for (k, v) in [r, g, b].into_iter().enumerate() {
                let bg = f32::from(frame[o + k]);
                frame[o + k] = (bg * (1.0 - a) + v * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    Some(ext)
}

/// Flat Lambert shading with sky fill light; faces are lit from the side
/// the camera sees, so winding does not matter.
fn shade(t: &Tri, rot: &Mat3, pos: Vec3, sun: Vec3) -> f32 {
    let mut n = mat_vec(rot, normal(t));
    let centre = add(
        pos,
        mat_vec(rot, scale(add(add(t.v[0], t.v[1]), t.v[2]), 1.0 / 3.0)),
    );
    if dot(n, centre) > 0.0 {
        n = scale(n, -1.0);
    }
    let sun_term = dot(n, sun).max(0.0);
    let sky_term = 0.5 + 0.5 * n[2];
    (0.25 + 0.6 * sun_term + 0.3 * sky_term) as f32
}

fn edge(a: [f64; 3], b: [f64; 3], p: [f64; 3]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Averages taps along the exposure's motion vector (premultiplied, so
/// edges fade into the background rather than darkening).
fn motion_blur(src: &[[f32; 4]], w: usize, h: usize, blur: (f64, f64)) -> Vec<[f32; 4]> {
    let len = blur.0.hypot(blur.1);
    if len < 0.5 {
        return src.to_vec();
    }
    let taps = len.ceil() as usize + 1;
    let mut out = vec![[0f32; 4]; w * h];
    let inv = 1.0 / taps as f32;
    for k in 0..taps {
        let f = k as f64 / (taps - 1) as f64 - 0.5;
        let (dx, dy) = ((blur.0 * f).round() as isize, (blur.1 * f).round() as isize);
        for y in 0..h {
            let sy = y as isize - dy;
            if sy < 0 || sy >= h as isize {
                continue;
            }
            for x in 0..w {
                let sx = x as isize - dx;
                if sx < 0 || sx >= w as isize {
                    continue;
                }
                let s = src[sy as usize * w + sx as usize];
                let o = &mut out[y * w + x];
                for c in 0..4 {
                    o[c] += s[c] * inv;
                }
            }
        }
    }
    out
}
