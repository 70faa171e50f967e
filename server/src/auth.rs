//! The shared-secret bearer token, checked in a tonic interceptor before any service code runs.
//!
//! Without it anyone who reaches the port could poison training with crafted batches. The
//! comparison is constant-time ([`subtle::ConstantTimeEq`]) so response timing leaks nothing about
//! the token's prefix. Refusals are counted in the shared [`crate::status::Counters`].

use std::sync::Arc;

use subtle::ConstantTimeEq;
use tonic::{Request, Status};

use crate::status::Counters;

/// Checks `authorization: Bearer <token>` on every request when a token is configured.
#[derive(Clone)]
pub struct TokenCheck {
    /// `None`: authentication disabled (loopback development only; the CLI warns).
    expected: Option<Arc<[u8]>>,
    counters: Arc<Counters>,
}

impl TokenCheck {
    /// A check for `token` (`None` lets every request through).
    pub fn new(token: Option<&str>, counters: Arc<Counters>) -> TokenCheck {
        TokenCheck {
            expected: token.map(|t| Arc::from(t.as_bytes())),
            counters,
        }
    }

    /// Whether the given metadata value (`Bearer <token>`) carries the expected token.
    pub fn accepts(&self, header: Option<&[u8]>) -> bool {
        let Some(expected) = &self.expected else {
            return true;
        };
        let Some(value) = header else {
            return false;
        };
        let Some(presented) = value.strip_prefix(b"Bearer ") else {
            return false;
        };
        // ct_eq on slices of different lengths returns false without comparing; the length of
        // the token is not a secret worth hiding.
        bool::from(presented.ct_eq(expected))
    }

    /// The interceptor function.
    #[allow(clippy::result_large_err)]
    pub fn check(&self, req: Request<()>) -> Result<Request<()>, Status> {
        let header = req
            .metadata()
            .get(proto::AUTHORIZATION_HEADER)
            .map(|v| v.as_bytes());
        if self.accepts(header) {
            Ok(req)
        } else {
            let reason = if header.is_none() {
                "missing token"
            } else {
                "wrong token"
            };
            self.counters.count_unauthenticated();
            tracing::warn!(reason, "refused a request without a valid token");
            Err(Status::unauthenticated(format!(
                "{reason}: send `authorization: Bearer <token>` (worker --token or WAVEBREAK_TOKEN)"
            )))
        }
    }
}

impl tonic::service::Interceptor for TokenCheck {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        self.check(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compares_tokens() {
        let counters = Arc::new(Counters::default());
        let check = TokenCheck::new(Some("s3cret"), counters.clone());
        assert!(check.accepts(Some(b"Bearer s3cret")));
        assert!(!check.accepts(Some(b"Bearer s3cre")));
        assert!(!check.accepts(Some(b"Bearer s3cret!")));
        assert!(!check.accepts(Some(b"s3cret")));
        assert!(!check.accepts(None));
        let open = TokenCheck::new(None, counters);
        assert!(open.accepts(None));
    }

    #[test]
    fn interceptor_counts_refusals() {
        let counters = Arc::new(Counters::default());
        let check = TokenCheck::new(Some("t"), counters.clone());
        let err = check.check(Request::new(())).unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated);
        assert_eq!(counters.rejects().get("unauthenticated"), Some(&1));
    }
}
