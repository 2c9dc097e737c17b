"""Channel credentials shared by Client and AsyncClient."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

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
