//! Arbitrary bytes as a protobuf EstimateRequest: what any client can put
//! on the wire.
#![no_main]

use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    if let Ok(req) = dronedar_server::proto::EstimateRequest::decode(data) {
        dronedar_fuzz::run(req);
    }
});
