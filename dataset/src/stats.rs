//! What `data inspect` reports per split: sample and drop counts, a range
//! histogram and box-size percentiles.

use std::fmt::Write as _;

use serde::Serialize;

use crate::dataset::{Dataset, FlightSummary, SplitData};
use crate::drops::{
    DropCounts, DropReason, DuplicateRows, LabelDirChoice, MissingMetadata, UnreadableImage,
};

/// Unreadable images named in [`render`]'s text; the JSON names them all.
pub const NAMED_UNREADABLE: usize = 3;

/// Flights with drops named in [`render`]'s text, most drops first.
pub const NAMED_FLIGHTS: usize = 5;

/// `… and N more WHAT` where `n` exceed the `named` ones.
fn more(out: &mut String, n: usize, named: usize, what: &str) {
    if n > named {
        let _ = writeln!(out, "    … and {} more {what}", n - named);
    }
}

/// Range bins of the histogram, in feet: the paper's regimes.
pub const RANGE_BINS: [(f32, f32); 4] = [
    (0.0, 100.0),
    (100.0, 200.0),
    (200.0, 300.0),
    (300.0, f32::INFINITY),
];

/// Percentiles reported for box sizes.
pub const PERCENTILES: [f64; 7] = [0.0, 5.0, 25.0, 50.0, 75.0, 95.0, 100.0];

/// Statistics of one split.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitStats {
    pub split: &'static str,
    pub flights: usize,
    pub samples: usize,
    pub drops: DropCounts,
    /// The images behind the `unreadable_image` drops, each with its reason.
    pub unreadable_images: Vec<UnreadableImage>,
    /// Sample counts per [`RANGE_BINS`] entry.
    pub range_histogram: [usize; 4],
    /// Box width and height percentiles in pixels, per [`PERCENTILES`];
    /// empty for a split without samples.
    pub box_width_px: Vec<f32>,
    pub box_height_px: Vec<f32>,
    /// Samples and drops per flight.
    pub per_flight: Vec<FlightSummary>,
    /// The rows behind the `duplicate_row` drops.
    pub duplicate_rows: Vec<DuplicateRows>,
    /// The flights behind the `no_metadata_file` drops.
    pub missing_metadata: Vec<MissingMetadata>,
    /// Flights with both label folders, and the one read.
    pub label_dir_choices: Vec<LabelDirChoice>,
}

impl SplitStats {
    pub fn of(data: &SplitData) -> Self {
        let mut hist = [0usize; 4];
        for s in &data.samples {
            if let Some(i) = RANGE_BINS
                .iter()
                .position(|&(lo, hi)| s.range_ft >= lo && s.range_ft < hi)
            {
                hist[i] += 1;
            }
        }
        let widths: Vec<f32> = data.samples.iter().map(|s| s.bbox.width).collect();
        let heights: Vec<f32> = data.samples.iter().map(|s| s.bbox.height).collect();
        Self {
            split: data.split.name(),
            flights: data.flights,
            samples: data.samples.len(),
            drops: data.drops.clone(),
            unreadable_images: data.unreadable_images.clone(),
            range_histogram: hist,
            box_width_px: percentiles(widths),
            box_height_px: percentiles(heights),
            per_flight: data.per_flight.clone(),
            duplicate_rows: data.duplicate_rows.clone(),
            missing_metadata: data.missing_metadata.clone(),
            label_dir_choices: data.label_dir_choices.clone(),
        }
    }
}

/// Nearest-rank percentiles of `values` at [`PERCENTILES`] (empty in, empty out).
pub fn percentiles(mut values: Vec<f32>) -> Vec<f32> {
    if values.is_empty() {
        return Vec::new();
    }
    values.sort_by(f32::total_cmp);
    let n = values.len();
    PERCENTILES
        .iter()
        .map(|p| {
            let rank = ((p / 100.0) * n as f64).ceil() as usize;
            values[rank.clamp(1, n) - 1]
        })
        .collect()
}

/// Statistics of every split of a dataset.
pub fn dataset_stats(ds: &Dataset) -> Vec<SplitStats> {
    ds.splits.iter().map(SplitStats::of).collect()
}

/// The human-readable report `data inspect` prints and saves.
pub fn render(stats: &[SplitStats]) -> String {
    let mut out = String::new();
    for s in stats {
        let _ = writeln!(
            out,
            "[{}] flights {}, samples {}, dropped {}",
            s.split,
            s.flights,
            s.samples,
            s.drops.total()
        );
        for r in DropReason::ALL {
            let n = s.drops.get(r);
            if n > 0 {
                let _ = writeln!(out, "  drop {:<22} {n}", r.name());
            }
        }
        for u in s.unreadable_images.iter().take(NAMED_UNREADABLE) {
            let _ = writeln!(out, "    unreadable {} ({})", u.path.display(), u.reason);
        }
        if let Some(more) = s.unreadable_images.len().checked_sub(NAMED_UNREADABLE)
            && more > 0
        {
            let _ = writeln!(out, "    … and {more} more unreadable image(s)");
        }
        for m in s.missing_metadata.iter().take(NAMED_UNREADABLE) {
            let _ = writeln!(
                out,
                "    no metadata file {} ({}/{}, {} image(s))",
                m.expected.display(),
                m.date,
                m.flight,
                m.images
            );
        }
        more(
            &mut out,
            s.missing_metadata.len(),
            NAMED_UNREADABLE,
            "flight(s) without metadata",
        );
        for d in s.duplicate_rows.iter().take(NAMED_UNREADABLE) {
            let lines: Vec<String> = d.lines.iter().map(u64::to_string).collect();
            let _ = writeln!(
                out,
                "    duplicate {} at {}:{}",
                d.img_name,
                d.path.display(),
                lines.join(",")
            );
        }
        more(
            &mut out,
            s.duplicate_rows.len(),
            NAMED_UNREADABLE,
            "duplicated img_name(s)",
        );
        for c in s.label_dir_choices.iter().take(NAMED_UNREADABLE) {
            let _ = writeln!(
                out,
                "    labels from {}/{}/ ({} files), not {}/ ({} files)",
                c.flight_dir.display(),
                c.used,
                c.used_files,
                c.ignored,
                c.ignored_files
            );
        }
        more(
            &mut out,
            s.label_dir_choices.len(),
            NAMED_UNREADABLE,
            "flight(s) with both label folders",
        );
        // The flights that lost samples, most drops first (summary.json
        // has every flight).
        let mut lossy: Vec<&FlightSummary> = s
            .per_flight
            .iter()
            .filter(|f| f.drops.total() > 0)
            .collect();
        if s.per_flight.len() > 1 && !lossy.is_empty() {
            lossy.sort_by_key(|f| std::cmp::Reverse(f.drops.total()));
            for f in lossy.iter().take(NAMED_FLIGHTS) {
                let reasons: Vec<String> = f
                    .drops
                    .0
                    .iter()
                    .map(|(r, n)| format!("{} {n}", r.name()))
                    .collect();
                let _ = writeln!(
                    out,
                    "  flight {}/{}: samples {}, dropped {} ({})",
                    f.date,
                    f.flight,
                    f.samples,
                    f.drops.total(),
                    reasons.join(", ")
                );
            }
            more(&mut out, lossy.len(), NAMED_FLIGHTS, "flight(s) with drops");
        }
        let _ = writeln!(
            out,
            "  range ft   0-100: {}  100-200: {}  200-300: {}  300+: {}",
            s.range_histogram[0], s.range_histogram[1], s.range_histogram[2], s.range_histogram[3]
        );
        let header: Vec<String> = PERCENTILES.iter().map(|p| format!("p{p:<5}")).collect();
        let _ = writeln!(out, "  box px     {}", header.join(" "));
        for (name, v) in [("width", &s.box_width_px), ("height", &s.box_height_px)] {
            let cells: Vec<String> = v.iter().map(|x| format!("{x:<6.1}")).collect();
            let _ = writeln!(out, "  {name:<10} {}", cells.join(" "));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f32> = (1..=20).map(|i| i as f32).collect();
        // n = 20: p5 → rank 1, p25 → 5, p50 → 10, p75 → 15, p95 → 19.
        assert_eq!(percentiles(v), vec![1.0, 1.0, 5.0, 10.0, 15.0, 19.0, 20.0]);
        assert_eq!(percentiles(vec![7.0]), vec![7.0; 7]);
        assert!(percentiles(Vec::new()).is_empty());
    }
}
