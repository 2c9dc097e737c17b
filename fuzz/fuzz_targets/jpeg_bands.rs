//! Band decoding on arbitrary bytes: the restart-marker index and the
//! mini-JPEGs it assembles must turn any file into `None`, an error or
//! rows of the declared width, never a panic or an out-of-bounds slice.
#![no_main]

use dronedar_core::jpeg_bands::RestartIndex;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some(index) = RestartIndex::parse(data) else {
        return;
    };
    let (w, h) = index.dimensions();
    for (y0, y1) in [(0, 1), (h / 3, h / 3 + 9), (h.saturating_sub(2), h)] {
        if let Ok(band) = index.decode_rows(y0, y1, 1 << 22) {
            assert_eq!(band.image.width, w);
            assert!(band.y <= y0 && band.y + band.image.height >= y1);
        }
    }
});
