"""Channel credentials shared by Client and AsyncClient."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import grpc


@dataclass(frozen=True)
class TLS:
    """PEM files for a TLS channel: the CA that signed the server's certificate
    (None: the system roots) and, for servers that require client certificates
    (``tls.client_ca``), this client's certificate chain and key."""

    ca: Optional[str] = None
    cert: Optional[str] = None
    key: Optional[str] = None

    def credentials(self) -> grpc.ChannelCredentials:
        def read(path: Optional[str]) -> Optional[bytes]:
            if path is None:
                return None
            with open(path, "rb") as f:
                return f.read()

        return grpc.ssl_channel_credentials(root_certificates=read(self.ca),
                                            private_key=read(self.key),
                                            certificate_chain=read(self.cert))


TLSLike = Union[None, bool, TLS, grpc.ChannelCredentials]


def credentials(tls: TLSLike) -> Optional[grpc.ChannelCredentials]:
    """None for plaintext; tls=True is TLS with the system roots."""
    if tls is None or tls is False:
        return None
    if tls is True:
        return grpc.ssl_channel_credentials()
    if isinstance(tls, TLS):
        return tls.credentials()
    if isinstance(tls, grpc.ChannelCredentials):
        return tls
    raise TypeError(f"tls must be None, True, dronedar_client.TLS or grpc.ChannelCredentials, "
                    f"got {type(tls).__name__}")


# The server's default max_message_bytes; a 4K RGB frame (24.9 MB) is above it.
DEFAULT_OPTIONS = (
    ("grpc.max_send_message_length", 64 * 1024 * 1024),
    ("grpc.max_receive_message_length", 64 * 1024 * 1024),
)


@dataclass(frozen=True)
class Retry:
    """How a client rides out a server that restarts (a crash, a rollout, a
    pod rescheduled): the channel reconnects with a backoff of
    ``reconnect_min_s`` growing to at most ``reconnect_max_s`` (gRPC's own
    default grows to 120 s, so a client could wait minutes after the server
    is back); with ``wait_for_ready`` a unary call made while the server is
    down waits for it, up to the call's timeout, instead of failing at once;
    and a unary call that fails with UNAVAILABLE (the connection dropped
    under it, or the server draining) is sent again, at most
    ``max_attempts`` times in all (gRPC caps it at 5), ``initial_backoff_s``
    apart, growing by ``multiplier`` to ``max_backoff_s``. gRPC keeps a
    sent request for its retry only up to ``buffer_bytes`` (its own default
    is 256 KiB, less than one 640×480 RGB frame, so a frame sent raw could
    never be retried): the default is the clients' largest message.

    Every unary method is safe to send again: Estimate has no side effect
    beyond the answer (a truth report it carries is acknowledged
    ``DUPLICATE`` the second time, and the first counts), ReportTruth the
    same, ResetCalibration and health checks are idempotent. A stream is not
    retried: when it fails with UNAVAILABLE the caller opens a new one (see
    the README). With ``wait_for_ready``, give calls a timeout: without one
    a call to a server that never comes back waits for ever.
    """

    max_attempts: int = 5
    initial_backoff_s: float = 0.05
    max_backoff_s: float = 1.0
    multiplier: float = 2.0
    wait_for_ready: bool = True
    reconnect_min_s: float = 0.1
    reconnect_max_s: float = 1.0
    buffer_bytes: int = 64 * 1024 * 1024

    def __post_init__(self):
        if not 1 <= self.max_attempts <= 5:
            raise ValueError(f"Retry.max_attempts must be 1..5, got {self.max_attempts}")
        for name in ("initial_backoff_s", "max_backoff_s", "reconnect_min_s", "reconnect_max_s"):
            v = getattr(self, name)
            if not 1e-3 <= v <= 3600:
                raise ValueError(f"Retry.{name} must be within 0.001..3600 s, got {v}")
        if self.buffer_bytes < 0:
            raise ValueError(f"Retry.buffer_bytes must be >= 0, got {self.buffer_bytes}")
        if self.multiplier < 1:
            raise ValueError(f"Retry.multiplier must be >= 1, got {self.multiplier}")

    def options(self) -> list:
        """The channel options that carry it (a gRPC service config)."""
        # The unary methods by name: a stream is the caller's to reopen.
        unary = ("Estimate", "GetModelInfo", "ReportTruth", "ResetCalibration")
        policy = {"name": [{"service": "dronedar.v1.Ranging", "method": m} for m in unary]
                  + [{"service": "grpc.health.v1.Health", "method": "Check"}],
                  "waitForReady": self.wait_for_ready}
        if self.max_attempts > 1:
            policy["retryPolicy"] = {
                "maxAttempts": self.max_attempts,
                "initialBackoff": _duration(self.initial_backoff_s),
                "maxBackoff": _duration(self.max_backoff_s),
                "backoffMultiplier": self.multiplier,
                "retryableStatusCodes": ["UNAVAILABLE"],
            }
        ms = lambda s: int(s * 1000)  # noqa: E731
        return [
            ("grpc.enable_retries", 1 if self.max_attempts > 1 else 0),
            ("grpc.service_config", json.dumps({"methodConfig": [policy]})),
            ("grpc.initial_reconnect_backoff_ms", ms(self.reconnect_min_s)),
            ("grpc.min_reconnect_backoff_ms", ms(self.reconnect_min_s)),
            ("grpc.max_reconnect_backoff_ms", ms(self.reconnect_max_s)),
            ("grpc.per_rpc_retry_buffer_size", self.buffer_bytes),
        ]


def _duration(seconds: float) -> str:
    # A service config's durations are decimal seconds with at most nine
    # fractional digits and no exponent ("1e-05s" makes it invalid whole).
    return f"{seconds:.9f}".rstrip("0").rstrip(".") + "s"


def channel_options(options: Sequence[tuple], retry: Optional[Retry]) -> list:
    """``options`` with ``retry``'s; an option given in both is the caller's."""
    mine = {k for k, _ in options}
    extra = [] if retry is None else [o for o in retry.options() if o[0] not in mine]
    return list(options) + extra
