"""Python client of the DroneDAR ranging service (``dronedar.v1.Ranging``).

::

    from dronedar_client import Client

    with Client("localhost:50051", timeout=5) as client:
        result = client.estimate(frame_bgr, boxes_xyxy, camera_id="cam0",
                                 channels="bgr", box_format="xyxy")
        for r in result:
            print(r.detection_id, r.status.name, r.range_m)

The generated stubs are ``dronedar_client.v1.ranging_pb2`` and
``dronedar_client.v1.ranging_pb2_grpc``.
"""

from ._channel import TLS, Retry
from ._request import build_request
from ._types import (
    CameraCalibration,
    ClassSpan,
    DetectionStatus,
    DronedarError,
    EstimateResult,
    HealthStatus,
    Intrinsics,
    ModelInfo,
    RangeResult,
    Timings,
    TruthAck,
)
from .aio import AsyncClient, AsyncEstimateStream
from .client import Client, EstimateStream

__version__ = "0.1.0"

__all__ = [
    "AsyncClient",
    "CameraCalibration",
    "AsyncEstimateStream",
    "ClassSpan",
    "Client",
    "DetectionStatus",
    "DronedarError",
    "EstimateResult",
    "EstimateStream",
    "HealthStatus",
    "Intrinsics",
    "ModelInfo",
    "RangeResult",
    "Retry",
    "TLS",
    "Timings",
    "TruthAck",
    "build_request",
]
