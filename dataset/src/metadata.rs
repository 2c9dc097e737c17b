//! Per-flight metadata CSVs: one row per image, with the measured range in
//! `distance_3d_ft` and, for synthetic data, the generator's truths.

use std::path::Path;

use crate::drops::SkippedLine;
use crate::error::{Error, Result};

/// Column naming the image a row describes.
pub const IMG_NAME: &str = "img_name";
/// Column with the camera-to-drone distance in feet.
pub const DISTANCE: &str = "distance_3d_ft";
/// Optional truth column: the drone's span in metres.
pub const SPAN_M: &str = "span_m";
/// Optional column: the target's class name (synthetic data: its airframe
/// class, e.g. `quad` or `fixed-wing`), for size priors by class.
pub const CLASS: &str = "airframe_class";
/// Optional truth column: the camera's focal length in pixels.
pub const FOCAL_PX: &str = "focal_px";
/// Optional column: which drone of the frame's label file (0-based, in
/// file order among the drone-class lines) the row's distance belongs to;
/// needed for frames with several drones, which may then have one row per
/// drone. Empty means "the frame's only drone".
pub const BOX_INDEX: &str = "box_index";

/// A row's distance, or why it has none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distance {
    Feet(f64),
    Nan,
    NonNumeric,
    Negative,
}

impl Distance {
    fn parse(text: &str) -> Self {
        match text.trim().parse::<f64>() {
            Ok(x) if x.is_nan() => Distance::Nan,
            Ok(x) if !x.is_finite() => Distance::NonNumeric,
            Ok(x) if x < 0.0 => Distance::Negative,
            Ok(x) => Distance::Feet(x),
            // Pandas writes missing values as an empty field.
            Err(_) if text.trim().is_empty() => Distance::Nan,
            Err(_) => Distance::NonNumeric,
        }
    }
}

/// One metadata row.
#[derive(Debug, Clone, PartialEq)]
pub struct MetaRow {
    /// 1-based line in the CSV, for messages.
    pub line: u64,
    pub img_name: String,
    pub distance: Distance,
    pub span_m: Option<f64>,
    /// The target's class ([`CLASS`]), where the row says.
    pub class: Option<String>,
    pub focal_px: Option<f64>,
    /// The drone the row is about ([`BOX_INDEX`]), where it says.
    pub box_index: Option<u32>,
}

/// The rows of one file, with the lines skipped in lenient mode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MetadataFile {
    pub rows: Vec<MetaRow>,
    pub skipped: Vec<SkippedLine>,
    /// The `img_name` of each skipped line that has one, so that its image
    /// is not counted a second time as having no row.
    pub skipped_images: Vec<String>,
}

/// Reads a metadata CSV. A missing required column is always an error; a
/// line with the wrong number of fields or an empty image name is an error
/// naming file and line, or a counted skip when `lenient`.
pub fn read_metadata(path: &Path, lenient: bool) -> Result<MetadataFile> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    parse_metadata(file, path, lenient)
}

/// [`read_metadata`] on any reader; `path` names the source in errors.
pub fn parse_metadata(
    source: impl std::io::Read,
    path: &Path,
    lenient: bool,
) -> Result<MetadataFile> {
    let csv_err = |line: u64, reason: String| Error::Csv {
        path: path.to_owned(),
        line,
        reason,
    };
    let mut reader = csv::ReaderBuilder::new().flexible(true).from_reader(source);
    let headers = reader
        .headers()
        .map_err(|e| csv_err(1, e.to_string()))?
        .clone();
    let col = |name: &str| headers.iter().position(|h| h.trim() == name);
    let need =
        |name: &'static str| col(name).ok_or_else(|| csv_err(1, format!("no `{name}` column")));
    let (img_col, dist_col) = (need(IMG_NAME)?, need(DISTANCE)?);
    let (span_col, focal_col, box_col) = (col(SPAN_M), col(FOCAL_PX), col(BOX_INDEX));
    let class_col = col(CLASS);
    let optional = |rec: &csv::StringRecord, c: Option<usize>| {
        c.and_then(|c| rec.get(c))
            .and_then(|s| s.trim().parse::<f64>().ok())
            .filter(|x| x.is_finite())
    };
    let mut out = MetadataFile::default();
    for rec in reader.records() {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line());
                if lenient {
                    out.skipped.push(SkippedLine {
                        path: path.to_owned(),
                        line,
                        reason: e.to_string(),
                    });
                    continue;
                }
                return Err(csv_err(line, e.to_string()));
            }
        };
        let line = rec.position().map_or(0, |p| p.line());
        let problem = if rec.len() != headers.len() {
            Some(format!(
                "{} fields, header has {}",
                rec.len(),
                headers.len()
            ))
        } else if rec.get(img_col).is_none_or(|s| s.trim().is_empty()) {
            Some(format!("empty `{IMG_NAME}`"))
        } else {
            box_col
                .and_then(|c| rec.get(c))
                .map(str::trim)
                .filter(|b| !b.is_empty() && b.parse::<u32>().is_err())
                .map(|b| format!("`{BOX_INDEX}` {b:?} is not a non-negative integer"))
        };
        if let Some(reason) = problem {
            if lenient {
                out.skipped.push(SkippedLine {
                    path: path.to_owned(),
                    line,
                    reason,
                });
                if let Some(name) = rec.get(img_col).map(str::trim).filter(|n| !n.is_empty()) {
                    out.skipped_images.push(name.to_owned());
                }
                continue;
            }
            return Err(csv_err(line, reason));
        }
        out.rows.push(MetaRow {
            line,
            img_name: rec.get(img_col).unwrap_or_default().trim().to_owned(),
            distance: Distance::parse(rec.get(dist_col).unwrap_or_default()),
            span_m: optional(&rec, span_col),
            class: class_col
                .and_then(|c| rec.get(c))
                .map(str::trim)
                .filter(|c| !c.is_empty())
                .map(str::to_owned),
            focal_px: optional(&rec, focal_col),
            box_index: box_col
                .and_then(|c| rec.get(c))
                .and_then(|b| b.trim().parse::<u32>().ok()),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_classified() {
        assert_eq!(Distance::parse("12.5"), Distance::Feet(12.5));
        assert_eq!(Distance::parse(" 0 "), Distance::Feet(0.0));
        assert_eq!(Distance::parse("nan"), Distance::Nan);
        assert_eq!(Distance::parse("NaN"), Distance::Nan);
        assert_eq!(Distance::parse(""), Distance::Nan);
        assert_eq!(Distance::parse("far"), Distance::NonNumeric);
        assert_eq!(Distance::parse("inf"), Distance::NonNumeric);
        assert_eq!(Distance::parse("-3"), Distance::Negative);
    }

    #[test]
    fn rows_columns_and_malformed_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d_f_metadata.csv");
        std::fs::write(
            &p,
            "frame,img_name,distance_3d_ft,span_m\n1,a.jpg,100.5,0.35\n2,b.jpg,nan,0.35\n3,c.jpg\n4,,5,0.3\n",
        )
        .unwrap();
        let err = read_metadata(&p, false).unwrap_err().to_string();
        assert!(err.contains("d_f_metadata.csv:4:"), "{err}");
        let m = read_metadata(&p, true).unwrap();
        assert_eq!(m.skipped.iter().map(|s| s.line).collect::<Vec<_>>(), [4, 5]);
        assert!(
            m.skipped[1].reason.contains("empty `img_name`"),
            "{:?}",
            m.skipped
        );
        assert_eq!(m.rows.len(), 2);
        assert_eq!(m.rows[0].img_name, "a.jpg");
        assert_eq!(m.rows[0].distance, Distance::Feet(100.5));
        assert_eq!(m.rows[0].span_m, Some(0.35));
        assert_eq!(m.rows[0].focal_px, None);
        assert_eq!(m.rows[1].line, 3);
        assert_eq!(m.rows[1].distance, Distance::Nan);
        assert_eq!(m.rows[1].box_index, None);

        std::fs::write(
            &p,
            "img_name,distance_3d_ft,box_index\na.jpg,10,1\na.jpg,20,\nb.jpg,30,x\n",
        )
        .unwrap();
        let err = read_metadata(&p, false).unwrap_err().to_string();
        assert!(
            err.contains(":4:") && err.contains("`box_index` \"x\""),
            "{err}"
        );
        let m = read_metadata(&p, true).unwrap();
        let boxes: Vec<_> = m.rows.iter().map(|r| r.box_index).collect();
        assert_eq!(boxes, [Some(1), None]);

        std::fs::write(&p, "img_name,range\na.jpg,3\n").unwrap();
        let err = read_metadata(&p, true).unwrap_err().to_string();
        assert!(
            err.contains(":1:") && err.contains("distance_3d_ft"),
            "{err}"
        );
    }
}
