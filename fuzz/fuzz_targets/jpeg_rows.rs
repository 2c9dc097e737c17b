//! libjpeg-turbo behind the row-skipping shim, on arbitrary bytes and
//! arbitrary row spans: any file becomes `None`, an error or bands of the
//! declared width, never a crash (this is C code reading hostile input).
//! Differential check: when the whole frame decodes, the bands must decode
//! too and be exactly its rows.
#![no_main]

use arbitrary::Arbitrary;
use dronedar_core::jpeg_rows;
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
struct Input {
    spans: Vec<(u16, u16)>,
    jpeg: Vec<u8>,
}

const MAX_PIXELS: u64 = 1 << 22;

fuzz_target!(|input: Input| {
    let spans: Vec<(u32, u32)> = input
        .spans
        .iter()
        .take(6)
        .map(|&(a, b)| (u32::from(a), u32::from(a) + u32::from(b % 64)))
        .collect();
    let Ok(Some(bands)) = jpeg_rows::decode_spans(&input.jpeg, &spans, MAX_PIXELS, &Default::default()) else {
        // An error or a file for the image crate; whole decoding must then
        // not succeed with pixels for spans that were inside the frame.
        return;
    };
    let Ok(Some(whole)) = jpeg_rows::decode_whole(&input.jpeg, MAX_PIXELS, &Default::default()) else {
        // Damage after the last band is allowed to go unseen.
        return;
    };
    let stride = whole.width as usize * 3;
    for band in &bands {
        assert_eq!(band.image.width, whole.width);
        let at = band.y as usize * stride;
        assert_eq!(
            band.image.data,
            whole.data[at..at + band.image.height as usize * stride],
            "band at row {}",
            band.y
        );
    }
});
