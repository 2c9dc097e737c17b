//! The LRDDv3 readers on arbitrary file contents: byte 0 picks the reader
//! (bit 1: metadata CSV, else YOLO labels) and strictness (bit 0: lenient);
//! the rest is the file. A bad file must be an error naming it, never a
//! panic.
#![no_main]

use std::path::Path;

use dronedar_dataset::{labels, metadata};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&flags, body)) = data.split_first() else {
        return;
    };
    let lenient = flags & 1 == 1;
    if flags & 2 == 2 {
        let _ = metadata::parse_metadata(body, Path::new("fuzz_metadata.csv"), lenient);
    } else if let Ok(text) = std::str::from_utf8(body) {
        // Label files are text: read_labels reads them as UTF-8 first.
        if let Ok(file) = labels::parse_labels(text, Path::new("fuzz.txt"), lenient) {
            // What the reader accepts, the sample builder may rely on.
            for b in &file.boxes {
                assert!([b.cx, b.cy, b.w, b.h].iter().all(|v| v.is_finite()));
                assert!(b.w > 0.0 && b.h > 0.0);
            }
        }
    }
});
