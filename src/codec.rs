//! The protobuf codec of the generated `dronedar.v1` code: tonic-prost's,
//! except that bytes which do not parse as the message become
//! INVALID_ARGUMENT. tonic-prost answers INTERNAL (gRPC's table of library
//! errors says so), but on this server the only bytes it parses are the
//! client's, so the fault is the caller's and the API promises
//! INVALID_ARGUMENT for unusable requests. The generated client shares the
//! codec, so a malformed *answer* also reads as INVALID_ARGUMENT there.

use std::marker::PhantomData;

use prost::Message;
use tonic::Status;
use tonic::codec::{Codec, DecodeBuf, Decoder};

use crate::error::ServerError;

/// Named by `build.rs` (`codec_path`) for every method of the service.
#[derive(Debug, Clone, Copy)]
pub struct ProstCodec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for ProstCodec<T, U> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<T, U> Codec for ProstCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = tonic_prost::ProstEncoder<T>;
    type Decoder = ProstDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        tonic_prost::ProstEncoder::default()
    }

    fn decoder(&mut self) -> Self::Decoder {
        ProstDecoder(PhantomData)
    }
}

/// Decodes `U`, mapping parse errors to INVALID_ARGUMENT.
#[derive(Debug, Clone, Copy)]
pub struct ProstDecoder<U>(PhantomData<U>);

impl<U: Message + Default> Decoder for ProstDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(buf).map(Some).map_err(|e| {
            ServerError::InvalidArgument(format!("the message is not valid protobuf: {e}")).into()
        })
    }
}
