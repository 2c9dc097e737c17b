//! Stage 0 for connections: at most `server.max_connections` open at once.
//!
//! Every other bound in the server is per call or per connection; this one
//! is the bound on how many there are. A connection costs a socket (one
//! descriptor of the process's limit), h2's buffers (about 44 kB each as
//! measured in issue 35) and a task, and every slow-client defence above it
//! (idle close, message timeouts) lets a patient client keep one for
//! minutes. Past the bound a new connection is closed as soon as it is
//! accepted, before any byte is read, and counted
//! (`dronedar_connections_refused_total`): its client sees UNAVAILABLE and
//! retries with backoff, while the connections already open are served as
//! before. Refusing at accept rather than leaving sockets in the listen
//! backlog gives that client an answer at once instead of a hang.
//!
//! There is no bound per peer address: behind a Kubernetes ingress, a
//! service mesh's sidecar or any L4/L7 proxy, every client arrives from the
//! proxy's few addresses, and such a bound would refuse the proxy. The
//! global bound holds whatever the topology.
//!
//! Hand-written because tonic's server takes any stream of sockets but has
//! no bound on how many it serves, and tower's concurrency limits count
//! requests, not connections. The place travels inside the socket's
//! [`crate::idle::IdleIo`] wrapper, which lives exactly as long as the
//! connection.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The count of open connections and its bound.
#[derive(Debug, Clone)]
pub struct ConnectionLimit {
    open: Arc<AtomicUsize>,
    max: usize,
}

impl ConnectionLimit {
    pub fn new(max: usize) -> Self {
        Self {
            open: Arc::default(),
            max,
        }
    }

    /// A place among the open connections for one just accepted, or
    /// `None` when all `max` are taken (the caller drops the socket, which
    /// closes it). The connection holds its place until it is dropped.
    pub fn admit(&self) -> Option<Place> {
        let admitted = self
            .open
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < self.max).then_some(n + 1)
            })
            .is_ok();
        if !admitted {
            metrics::counter!(crate::metrics::CONNECTIONS_REFUSED).increment(1);
            tracing::debug!(
                max_connections = self.max,
                "refusing a connection: server.max_connections are open"
            );
            return None;
        }
        metrics::gauge!(crate::metrics::CONNECTIONS_OPEN).increment(1.0);
        Some(Place(self.open.clone()))
    }

    /// Connections open now.
    #[cfg(test)]
    pub fn open(&self) -> usize {
        self.open.load(Ordering::Acquire)
    }
}

/// One connection's place; given back when dropped with the connection.
#[derive(Debug)]
pub struct Place(Arc<AtomicUsize>);

impl Drop for Place {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
        metrics::gauge!(crate::metrics::CONNECTIONS_OPEN).decrement(1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_are_bounded_and_given_back() {
        let limit = ConnectionLimit::new(2);
        let a = limit.admit().expect("first");
        let b = limit.admit().expect("second");
        assert!(limit.admit().is_none(), "a third passes the bound");
        assert_eq!(limit.open(), 2);
        drop(a);
        assert_eq!(limit.open(), 1);
        let c = limit.admit().expect("a place was given back");
        drop((b, c));
        assert_eq!(limit.open(), 0);
    }
}
