//! Winged airframes: small fixed-wing aircraft (fuselage, wing, tail) and
//! flying wings (a swept wing with a blended centre body, no tailplane, no
//! fuselage). Proportions are fractions of the span, so one shape serves
//! every size; the wing tips sit at exactly ±span/2 so the recorded span is
//! the mesh's sideways reach.

use super::airframe::{Skin, Tri, cuboid};

/// Tail and propeller arrangement of a fixed wing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Layout {
    /// Tractor propeller, tailplane low on the fuselage, one fin.
    Conventional,
    /// Tractor propeller, tailplane on top of the fin.
    TTail,
    /// A short pod with a pusher propeller behind it, two booms to an H tail.
    TwinBoomPusher,
}

/// A small fixed-wing aircraft: fuselage along x, wing along y.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedWing {
    pub name: &'static str,
    pub span_m: f64,
    /// Fuselage (or pod) length as a fraction of the span.
    pub length: f64,
    /// Fuselage width and height as a fraction of the span.
    pub body: f64,
    /// Wing chord as a fraction of the span.
    pub chord: f64,
    /// Wing height above the fuselage axis as a fraction of the span
    /// (above the fuselage's half height: a high wing).
    pub wing_z: f64,
    pub layout: Layout,
    pub colour: [f32; 3],
}

const PROP: [f32; 3] = [0.08, 0.08, 0.09];

impl FixedWing {
    pub fn mesh(&self, skin: Skin) -> Vec<Tri> {
        let s = self.span_m;
        let (len, chord, body) = (self.length * s, self.chord * s, self.body * s);
        let wing_z = self.wing_z * s;
        let c = self.colour;
        let mut tris = Vec::new();
        // Where the propeller's edge-on blur goes: a dark stub at the nose,
        // or behind the pod of a pusher.
        let prop_at = match self.layout {
            Layout::Conventional | Layout::TTail => {
                cuboid(&mut tris, [0.0, 0.0, 0.0], [len, body, body], 0.0, c);
                cuboid(
                    &mut tris,
                    [0.08 * len, 0.0, wing_z],
                    [chord, s, 0.015 * s],
                    0.0,
                    c,
                );
                let tail_x = -0.45 * len;
                cuboid(
                    &mut tris,
                    [tail_x, 0.0, 0.09 * s],
                    [0.6 * chord, 0.012 * s, 0.14 * s],
                    0.0,
                    c,
                );
                let (tail_z, tail_span) = if self.layout == Layout::TTail {
                    (0.16 * s, 0.28 * s)
                } else {
                    (0.02 * s, 0.36 * s)
                };
                cuboid(
                    &mut tris,
                    [tail_x, 0.0, tail_z],
                    [0.6 * chord, tail_span, 0.012 * s],
                    0.0,
                    c,
                );
                0.52 * len
            }
            Layout::TwinBoomPusher => {
                // Forward of the wing, so that the tail reaches no further
                // from the origin than a conventional airframe's nose.
                let (pod_x, wing_x, tail_x) = (0.28 * s, 0.15 * s, -0.45 * s);
                cuboid(&mut tris, [pod_x, 0.0, 0.0], [len, body, body], 0.0, c);
                cuboid(
                    &mut tris,
                    [wing_x, 0.0, wing_z],
                    [chord, s, 0.015 * s],
                    0.0,
                    c,
                );
                let boom_y = 0.14 * s;
                for side in [-1.0, 1.0] {
                    cuboid(
                        &mut tris,
                        [(wing_x + tail_x) / 2.0, side * boom_y, wing_z],
                        [wing_x - tail_x, 0.025 * s, 0.025 * s],
                        0.0,
                        c,
                    );
                    cuboid(
                        &mut tris,
                        [tail_x, side * boom_y, wing_z + 0.05 * s],
                        [0.6 * chord, 0.012 * s, 0.1 * s],
                        0.0,
                        c,
                    );
                }
                cuboid(
                    &mut tris,
                    [tail_x, 0.0, wing_z],
                    [0.6 * chord, 2.0 * boom_y, 0.012 * s],
                    0.0,
                    c,
                );
                pod_x - 0.52 * len
            }
        };
        for t in &mut tris {
            t.skin = skin;
        }
        cuboid(
            &mut tris,
            [prop_at, 0.0, 0.0],
            [0.04 * len, 0.05 * s, 0.05 * s],
            0.0,
            PROP,
        );
        tris
    }
}

/// A flying wing: two swept panels from a thicker blended centre body,
/// optional winglets at the tips, a pusher propeller at the trailing edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlyingWing {
    pub name: &'static str,
    pub span_m: f64,
    /// Chord at the centre line and at the tips, fractions of the span.
    pub root_chord: f64,
    pub tip_chord: f64,
    /// Leading-edge sweep, degrees.
    pub sweep_deg: f64,
    /// Width of the thicker centre body, fraction of the span.
    pub centre: f64,
    /// Winglet height, fraction of the span (0: none).
    pub winglet: f64,
    pub colour: [f32; 3],
}

impl FlyingWing {
    pub fn mesh(&self, skin: Skin) -> Vec<Tri> {
        let s = self.span_m;
        let c = self.colour;
        let (root, tip) = (self.root_chord * s, self.tip_chord * s);
        let sweep = self.sweep_deg.to_radians().tan();
        // The root chord is centred on the origin, so the mesh turns about
        // the middle of the wing rather than its nose.
        let nose = root / 2.0;
        let le = |y: f64| nose - sweep * y.abs();
        let te = |y: f64| le(y) - (root - (root - tip) * 2.0 * y.abs() / s);
        let mut tris = Vec::new();
        let half = s / 2.0;
        let body = self.centre * s / 2.0;
        for side in [-1.0, 1.0] {
            slab(
                &mut tris,
                &[
                    [le(0.0), 0.0],
                    [le(half), side * half],
                    [te(half), side * half],
                    [te(0.0), 0.0],
                ],
                0.0,
                0.018 * s,
                c,
            );
            if body > 0.0 {
                slab(
                    &mut tris,
                    &[
                        [le(0.0) + 0.03 * s, 0.0],
                        [le(body), side * body],
                        [te(body), side * body],
                        [te(0.0), 0.0],
                    ],
                    0.0,
                    0.055 * s,
                    c,
                );
            }
            if self.winglet > 0.0 {
                let t = 0.008 * s;
                // The outer face lies on the tip, so the winglet adds no span.
                cuboid(
                    &mut tris,
                    [
                        le(half) - tip / 2.0,
                        side * (half - t / 2.0),
                        self.winglet * s / 2.0,
                    ],
                    [tip, t, self.winglet * s],
                    0.0,
                    c,
                );
            }
        }
        for t in &mut tris {
            t.skin = skin;
        }
        cuboid(
            &mut tris,
            [te(0.0) - 0.015 * s, 0.0, 0.0],
            [0.03 * s, 0.045 * s, 0.045 * s],
            0.0,
            PROP,
        );
        tris
    }
}

/// A flat plate of `thickness` over a convex planform (corners `[x, y]` in
/// order round the outline): a wing panel whose edges need not be square.
fn slab(out: &mut Vec<Tri>, outline: &[[f64; 2]], z: f64, thickness: f64, colour: [f32; 3]) {
    let at = |p: [f64; 2], dz: f64| [p[0], p[1], z + dz];
    let (top, bottom) = (thickness / 2.0, -thickness / 2.0);
    let tri = |v| Tri {
        v,
        colour,
        alpha: 1.0,
        skin: Skin::Plain,
    };
    let n = outline.len();
    for i in 1..n.saturating_sub(1) {
        let (a, b, c) = (outline[0], outline[i], outline[i + 1]);
        out.push(tri([at(a, top), at(b, top), at(c, top)]));
        out.push(tri([at(a, bottom), at(c, bottom), at(b, bottom)]));
    }
    for i in 0..n {
        let (a, b) = (outline[i], outline[(i + 1) % n]);
        out.push(tri([at(a, top), at(a, bottom), at(b, bottom)]));
        out.push(tri([at(a, top), at(b, bottom), at(b, top)]));
    }
}
