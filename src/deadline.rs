//! Stage 0, the caller's deadline: the `grpc-timeout` header read into an
//! instant, the margin the server keeps before it, and the interceptor
//! that refuses a call already out of time. The service times the whole
//! call out at [`give_up`] and the decoders stop there; the batcher drops
//! a crop still queued at the caller's own deadline.

use std::time::Duration;

use tokio::time::Instant;
use tonic::{Request, Status};

use crate::error::ServerError;

/// tonic's server enforces `grpc-timeout` itself, but answers CANCELLED
/// ("Timeout expired") when it fires, where gRPC and this API say
/// DEADLINE_EXCEEDED. The server therefore gives up this much before the
/// caller's deadline, so that its own DEADLINE_EXCEEDED comes first; the
/// caller, whose deadline it is, loses nothing.
pub const DEADLINE_MARGIN: Duration = Duration::from_millis(5);

/// The caller's timeout from the `grpc-timeout` header ("100m" = 100 ms).
fn timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let v = metadata.get("grpc-timeout")?.to_str().ok()?;
    if v.len() < 2 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.checked_mul(3600)?),
        "M" => Duration::from_secs(n.checked_mul(60)?),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// The caller's deadline, from the `grpc-timeout` header.
pub fn of<T>(req: &Request<T>) -> Option<Instant> {
    Instant::now().checked_add(timeout(req.metadata())?)
}

/// When the server stops working for a caller whose deadline is
/// `deadline`: [`DEADLINE_MARGIN`] before it.
pub fn give_up(deadline: Option<Instant>) -> Option<Instant> {
    deadline.and_then(|d| d.checked_sub(DEADLINE_MARGIN))
}

/// Interceptor of the Ranging service: a call whose deadline is (all but)
/// past on arrival is DEADLINE_EXCEEDED at once, before tonic reads the
/// body and while its own timer could still win.
pub fn refuse_expired(req: Request<()>) -> Result<Request<()>, Status> {
    match timeout(req.metadata()) {
        Some(t) if t <= DEADLINE_MARGIN => Err(ServerError::DeadlineExceeded.into()),
        _ => Ok(req),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_timeout(v: &str) -> Request<()> {
        let mut req = Request::new(());
        req.metadata_mut()
            .insert("grpc-timeout", v.parse().expect("ascii header value"));
        req
    }

    #[test]
    fn grpc_timeout_units_parse_and_nonsense_is_no_deadline() {
        let t = |v: &str| timeout(with_timeout(v).metadata());
        assert_eq!(t("100m"), Some(Duration::from_millis(100)));
        assert_eq!(t("2S"), Some(Duration::from_secs(2)));
        assert_eq!(t("3M"), Some(Duration::from_secs(180)));
        assert_eq!(t("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(t("7u"), Some(Duration::from_micros(7)));
        assert_eq!(t("9n"), Some(Duration::from_nanos(9)));
        for bad in ["m", "10x", "-5m", "", "18446744073709551615H"] {
            assert_eq!(t(bad), None, "{bad:?}");
        }
        assert_eq!(timeout(Request::new(()).metadata()), None);
    }

    #[test]
    fn calls_out_of_time_on_arrival_are_refused() {
        let code = |v: &str| refuse_expired(with_timeout(v)).err().map(|s| s.code());
        assert_eq!(code("5m"), Some(tonic::Code::DeadlineExceeded));
        assert_eq!(code("6m"), None);
        assert!(refuse_expired(Request::new(())).is_ok());
        assert_eq!(give_up(None), None);
        let now = Instant::now();
        assert_eq!(
            give_up(Some(now + Duration::from_secs(1))),
            Some(now + Duration::from_secs(1) - DEADLINE_MARGIN)
        );
    }
}
