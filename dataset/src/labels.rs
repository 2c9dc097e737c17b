//! YOLO label files: one `cls cx cy w h` line per object, coordinates
//! normalised to the frame.

use std::path::Path;

use dronedar_core::geometry::{BoxPx, FrameSize};

use crate::drops::SkippedLine;
use crate::error::{Error, Result};

/// Normalised coordinates a little outside [0, 1] occur in hand labels of
/// objects touching the frame edge; the crop rule clamps them, so only values
/// well outside are treated as a broken line.
const EDGE_TOLERANCE: f64 = 0.05;

/// One labelled object, in normalised YOLO coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YoloBox {
    pub class: u32,
    pub cx: f64,
    pub cy: f64,
    pub w: f64,
    pub h: f64,
}

impl YoloBox {
    /// The box in full-frame pixels. Computed in f64 and rounded once to the
    /// f32 the core takes, so the same label always gives the same crop.
    pub fn to_px(&self, frame: FrameSize) -> BoxPx {
        let (fw, fh) = (f64::from(frame.width), f64::from(frame.height));
        BoxPx {
            x_min: ((self.cx - self.w / 2.0) * fw) as f32,
            y_min: ((self.cy - self.h / 2.0) * fh) as f32,
            width: (self.w * fw) as f32,
            height: (self.h * fh) as f32,
        }
    }

    /// The label of a pixel box (what the generator writes).
    pub fn from_px(class: u32, x_min: f64, y_min: f64, w: f64, h: f64, frame: FrameSize) -> Self {
        let (fw, fh) = (f64::from(frame.width), f64::from(frame.height));
        Self {
            class,
            cx: (x_min + w / 2.0) / fw,
            cy: (y_min + h / 2.0) / fh,
            w: w / fw,
            h: h / fh,
        }
    }

    /// The label file line; eight decimals keep sub-pixel precision at 4K.
    pub fn to_line(&self) -> String {
        format!(
            "{} {:.8} {:.8} {:.8} {:.8}",
            self.class, self.cx, self.cy, self.w, self.h
        )
    }

    /// Parses one non-blank line; the error says what is wrong with it.
    pub fn parse(line: &str) -> std::result::Result<Self, String> {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 5 {
            return Err(format!(
                "expected 5 fields `cls cx cy w h`, found {}",
                fields.len()
            ));
        }
        let class = fields[0]
            .parse::<u32>()
            .map_err(|_| format!("class {:?} is not a non-negative integer", fields[0]))?;
        let mut v = [0.0f64; 4];
        for (slot, (name, text)) in v
            .iter_mut()
            .zip(["cx", "cy", "w", "h"].into_iter().zip(&fields[1..]))
        {
            let x: f64 = text
                .parse()
                .map_err(|_| format!("{name} {text:?} is not a number"))?;
            if !x.is_finite() {
                return Err(format!("{name} is {x}"));
            }
            *slot = x;
        }
        let [cx, cy, w, h] = v;
        for (name, x) in [("cx", cx), ("cy", cy)] {
            if !(-EDGE_TOLERANCE..=1.0 + EDGE_TOLERANCE).contains(&x) {
                return Err(format!("{name} {x} is outside the frame"));
            }
        }
        for (name, x) in [("w", w), ("h", h)] {
            if x <= 0.0 || x > 1.0 + EDGE_TOLERANCE {
                return Err(format!("{name} {x} must be in (0, 1]"));
            }
        }
        Ok(Self {
            class,
            cx,
            cy,
            w,
            h,
        })
    }
}

/// The objects of one label file, with the lines skipped in lenient mode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelFile {
    pub boxes: Vec<YoloBox>,
    pub skipped: Vec<SkippedLine>,
}

/// Reads a label file. A malformed line is an error naming file and line,
/// or, when `lenient`, is skipped and counted.
pub fn read_labels(path: &Path, lenient: bool) -> Result<LabelFile> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_labels(&text, path, lenient)
}

/// [`read_labels`] on text already in memory; `path` is for messages.
pub fn parse_labels(text: &str, path: &Path, lenient: bool) -> Result<LabelFile> {
    let mut out = LabelFile::default();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match YoloBox::parse(line) {
            Ok(b) => out.boxes.push(b),
            Err(reason) if lenient => out.skipped.push(SkippedLine {
                path: path.to_owned(),
                line: i as u64 + 1,
                reason,
            }),
            Err(reason) => {
                return Err(Error::Label {
                    path: path.to_owned(),
                    line: i as u64 + 1,
                    reason,
                });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_conversion_matches_hand_computation() {
        let f = FrameSize::new(1000, 500).unwrap();
        let b = YoloBox::parse("0 0.5 0.25 0.1 0.04").unwrap();
        let px = b.to_px(f);
        assert_eq!(
            px,
            BoxPx {
                x_min: 450.0,
                y_min: 115.0,
                width: 100.0,
                height: 20.0
            }
        );
        let back = YoloBox::from_px(0, 450.0, 115.0, 100.0, 20.0, f);
        assert!((back.cx - 0.5).abs() < 1e-12 && (back.h - 0.04).abs() < 1e-12);
        assert_eq!(YoloBox::parse(&back.to_line()).unwrap().to_px(f), px);
    }

    #[test]
    fn malformed_lines_name_the_line_or_are_counted() {
        let text = "0 0.5 0.5 0.1 0.1\n\n1 0.2 0.2 0.1 0.1\n0 0.5 abc 0.1 0.1\n0 0.5 0.5 0 0.1\n";
        let p = Path::new("flight/labels/f1.txt");
        let err = parse_labels(text, p, false).unwrap_err().to_string();
        assert!(err.starts_with("flight/labels/f1.txt:4:"), "{err}");
        assert!(err.contains("cy \"abc\""), "{err}");
        let ok = parse_labels(text, p, true).unwrap();
        assert_eq!(ok.boxes.len(), 2);
        assert_eq!(ok.boxes[1].class, 1);
        assert_eq!(
            ok.skipped.iter().map(|s| s.line).collect::<Vec<_>>(),
            [4, 5]
        );
        assert!(
            ok.skipped[0].reason.contains("cy \"abc\""),
            "{:?}",
            ok.skipped
        );
        for bad in [
            "0 0.5 0.5 0.1",
            "x 0.5 0.5 0.1 0.1",
            "0 2 0.5 0.1 0.1",
            "0 0.5 0.5 0.1 NaN",
        ] {
            assert!(YoloBox::parse(bad).is_err(), "{bad}");
        }
    }
}
