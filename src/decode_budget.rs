//! Stage 2, admission: memory for decoded pixels. A PNG of 48 KB can declare
//! 4072×4072 and decode to 50 MB, so counting crops (the queue's admission)
//! does not bound memory: 64 such crops in one 3 MB message held 3.2 GB.
//! Each request's images are costed from their headers (validate) and
//! admitted against a per-request and a server-wide budget before any is
//! decoded; beyond either, RESOURCE_EXHAUSTED. The permit lives as long as
//! the decoded pixels: until decoding and cropping end on the blocking pool.

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::error::ServerError;

/// The semaphore counts KiB, so one acquire (a u32 of permits) spans up to
/// 4 TiB and the budget can be any configured size.
const UNIT: u64 = 1024;

const MIB: f64 = 1024.0 * 1024.0;

/// Decoded bytes admitted and not yet released.
#[derive(Debug)]
pub struct DecodePermit {
    _permit: Option<OwnedSemaphorePermit>,
}

/// The server-wide budget of decoded bytes in flight.
#[derive(Debug, Clone)]
pub struct DecodeBudget {
    sem: Arc<Semaphore>,
    in_flight_units: u64,
    per_request: u64,
}

impl DecodeBudget {
    /// `in_flight` bytes for all requests together, `per_request` for one
    /// (config validation keeps `per_request ≤ in_flight`).
    pub fn new(in_flight: u64, per_request: u64) -> Self {
        let units = in_flight.div_ceil(UNIT).min(Semaphore::MAX_PERMITS as u64);
        Self {
            sem: Arc::new(Semaphore::new(units as usize)),
            in_flight_units: units,
            per_request,
        }
    }

    /// Reserves `bytes` of decoded pixels or says which budget refused.
    pub fn admit(&self, bytes: u64) -> Result<DecodePermit, ServerError> {
        if bytes == 0 {
            return Ok(DecodePermit { _permit: None });
        }
        if bytes > self.per_request {
            return Err(ServerError::ResourceExhausted(format!(
                "the request's images decode to {:.1} MiB, above the limit of {:.1} MiB a request \
                 (limits.max_decoded_bytes_per_request)",
                bytes as f64 / MIB,
                self.per_request as f64 / MIB
            )));
        }
        let units = u32::try_from(bytes.div_ceil(UNIT)).map_err(|_| {
            ServerError::ResourceExhausted(format!("{bytes} decoded bytes is too many"))
        })?;
        let permit = self
            .sem
            .clone()
            .try_acquire_many_owned(units)
            .map_err(|_| {
                ServerError::ResourceExhausted(format!(
                    "the server's budget of {:.1} MiB of decoded images in flight \
                 (limits.max_decoded_bytes_in_flight) has {:.1} MiB free, {:.1} MiB needed; \
                 retry with backoff",
                    (self.in_flight_units * UNIT) as f64 / MIB,
                    (self.sem.available_permits() as u64 * UNIT) as f64 / MIB,
                    bytes as f64 / MIB
                ))
            })?;
        Ok(DecodePermit {
            _permit: Some(permit),
        })
    }

    /// Bytes admitted now (to KiB), for the tests' accounting.
    #[cfg(test)]
    pub fn in_flight_bytes(&self) -> u64 {
        (self.in_flight_units - self.sem.available_permits() as u64) * UNIT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_budgets_refuse_and_permits_release_on_drop() {
        let b = DecodeBudget::new(10 * UNIT, 6 * UNIT);
        let e = b.admit(6 * UNIT + 1).unwrap_err();
        assert!(
            e.to_string()
                .contains("limits.max_decoded_bytes_per_request"),
            "{e}"
        );
        let first = b.admit(6 * UNIT).unwrap();
        assert_eq!(b.in_flight_bytes(), 6 * UNIT);
        let e = b.admit(5 * UNIT).unwrap_err();
        assert!(matches!(e, ServerError::ResourceExhausted(_)), "{e}");
        assert!(
            e.to_string().contains("limits.max_decoded_bytes_in_flight"),
            "{e}"
        );
        let second = b.admit(4 * UNIT).unwrap();
        drop(first);
        assert_eq!(b.in_flight_bytes(), 4 * UNIT);
        drop(second);
        assert_eq!(b.in_flight_bytes(), 0);
        assert!(b.admit(0).is_ok());
    }
}
