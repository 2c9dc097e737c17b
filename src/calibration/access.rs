//! Who may report truth: a report changes every later answer of its
//! camera, so it needs a bearer token of `calibration.report_tokens`, or,
//! with none configured, a caller on the loopback interface.

use std::net::SocketAddr;

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use tonic::metadata::MetadataMap;

use crate::error::ServerError;

/// Tokens are compared as SHA-256 digests: `ct_eq` on slices of unequal
/// length returns at once, which would tell a guess's length.
fn digest(token: &[u8]) -> [u8; 32] {
    Sha256::digest(token).into()
}

#[derive(Clone, Default)]
pub struct Access {
    tokens: Vec<[u8; 32]>,
}

impl std::fmt::Debug for Access {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Access({} token(s))", self.tokens.len())
    }
}

impl Access {
    pub fn new(tokens: &[String]) -> Self {
        Self {
            tokens: tokens.iter().map(|t| digest(t.as_bytes())).collect(),
        }
    }

    /// Whether only loopback callers may report (said at start-up).
    pub fn loopback_only(&self) -> bool {
        self.tokens.is_empty()
    }

    /// PERMISSION_DENIED unless the caller may report. The token is never
    /// logged or echoed, and every configured token is compared in
    /// constant time, so neither the answer's timing nor its text tells how
    /// much of a guess was right.
    pub fn check(
        &self,
        metadata: &MetadataMap,
        peer: Option<SocketAddr>,
    ) -> Result<(), ServerError> {
        if self.tokens.is_empty() {
            return if peer.is_some_and(|p| p.ip().to_canonical().is_loopback()) {
                Ok(())
            } else {
                Err(ServerError::PermissionDenied(
                    "truth reports are taken only from loopback callers when \
                     calibration.report_tokens is empty"
                        .into(),
                ))
            };
        }
        // The scheme is case-insensitive (RFC 7235), the token is not.
        let given = metadata
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| {
                v.get(..7)
                    .filter(|s| s.eq_ignore_ascii_case("bearer "))
                    .map(|_| &v[7..])
            })
            .map(|t| digest(t.as_bytes()));
        let Some(given) = given else {
            return Err(ServerError::PermissionDenied(
                "truth reports need an `authorization: Bearer <token>` of \
                 calibration.report_tokens"
                    .into(),
            ));
        };
        let mut ok = subtle::Choice::from(0);
        for t in &self.tokens {
            ok |= t.ct_eq(&given);
        }
        if bool::from(ok) {
            Ok(())
        } else {
            Err(ServerError::PermissionDenied(
                "the bearer token is not one of calibration.report_tokens".into(),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_auth(v: &str) -> MetadataMap {
        let mut m = MetadataMap::new();
        m.insert("authorization", v.parse().unwrap());
        m
    }

    #[test]
    fn loopback_callers_only_without_tokens() {
        let a = Access::new(&[]);
        let none = MetadataMap::new();
        assert!(a.check(&none, Some("127.0.0.1:5".parse().unwrap())).is_ok());
        assert!(a.check(&none, Some("[::1]:5".parse().unwrap())).is_ok());
        assert!(
            a.check(&none, Some("[::ffff:127.0.0.1]:5".parse().unwrap()))
                .is_ok()
        );
        for peer in [Some("10.0.0.7:5".parse().unwrap()), None] {
            let e = a.check(&none, peer).unwrap_err();
            assert_eq!(e.code(), tonic::Code::PermissionDenied);
        }
    }

    #[test]
    fn with_tokens_a_listed_bearer_token_from_anywhere() {
        let a = Access::new(&["s3cret".into(), "other-token".into()]);
        let far = Some("10.0.0.7:5".parse().unwrap());
        assert!(a.check(&with_auth("Bearer other-token"), far).is_ok());
        assert!(a.check(&with_auth("bearer s3cret"), far).is_ok());
        for bad in ["Bearer s3cre", "Bearer s3cret2", "s3cret", "Basic s3cret"] {
            let e = a.check(&with_auth(bad), far).unwrap_err();
            assert_eq!(e.code(), tonic::Code::PermissionDenied, "{bad}");
            assert!(!e.to_string().contains("s3cret"), "{e}");
        }
        // Tokens configured: loopback is no pass.
        let e = a
            .check(&MetadataMap::new(), Some("127.0.0.1:5".parse().unwrap()))
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied);
    }
}
