"""Generated ``dronedar.v1`` protobuf and gRPC stubs (from ``proto/dronedar/v1/ranging.proto``).

Do not edit ``ranging_pb2*.py``: regenerate with ``clients/python/tools/generate_stubs.py``.
"""

from . import ranging_pb2, ranging_pb2_grpc

__all__ = ["ranging_pb2", "ranging_pb2_grpc"]
