"""asyncio client on ``grpc.aio``: ``AsyncClient`` and its ``AsyncEstimateStream``."""

from __future__ import annotations

import asyncio
import itertools
import time
from typing import Any, Optional, Sequence

import grpc
import grpc.aio
from grpc_health.v1 import health_pb2, health_pb2_grpc

from . import _channel
from ._request import build_request, build_truth_report
from ._types import (CameraCalibration, DronedarError, EstimateResult, HealthStatus, ModelInfo,
                     TruthAck)
from .client import _auth
from .v1 import ranging_pb2 as pb
from .v1 import ranging_pb2_grpc as pb_grpc


class AsyncClient:
    """``Client``'s API for asyncio: every call is awaited.

    ::

        async with AsyncClient("localhost:50051") as client:
            result = await client.estimate(frame, boxes, camera_id="cam0")
            async with client.stream("cam0") as s:
                await s.send(frame, boxes)
                async for result in s: ...
    """

    def __init__(self, address: str, *, tls: _channel.TLSLike = None,
                 timeout: Optional[float] = None,
                 options: Sequence[tuple] = _channel.DEFAULT_OPTIONS,
                 retry: Optional[_channel.Retry] = _channel.Retry()):
        creds = _channel.credentials(tls)
        opts = _channel.channel_options(options, retry)
        self.address = address
        self.timeout = timeout
        self._channel = (grpc.aio.secure_channel(address, creds, options=opts)
                         if creds is not None
                         else grpc.aio.insecure_channel(address, options=opts))
        self._stub = pb_grpc.RangingStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def _timeout(self, timeout: Optional[float]) -> Optional[float]:
        return self.timeout if timeout is None else timeout

    async def estimate(self, frame: Any, boxes: Any, *, camera_id: str,
                       timeout: Optional[float] = None, **kwargs: Any) -> EstimateResult:
        """As ``Client.estimate`` (same keyword arguments)."""
        req = build_request(frame, boxes, camera_id=camera_id, **kwargs)
        try:
            resp = await self._stub.Estimate(req, timeout=self._timeout(timeout))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return EstimateResult.from_proto(resp)

    def stream(self, camera_id: str, *,
               timeout: Optional[float] = None) -> "AsyncEstimateStream":
        return AsyncEstimateStream(self._stub, camera_id, self._timeout(timeout))

    async def model_info(self, *, timeout: Optional[float] = None) -> ModelInfo:
        try:
            resp = await self._stub.GetModelInfo(pb.GetModelInfoRequest(),
                                                 timeout=self._timeout(timeout))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return ModelInfo.from_proto(resp)

    async def report_truth(self, camera_id: str, frame_id: int, detection_id: str,
                           range_m: float, range_sigma_m: float, *, source: str = "",
                           track_id: str = "", capture_time: Any = None,
                           token: Optional[str] = None,
                           timeout: Optional[float] = None) -> TruthAck:
        """As ``Client.report_truth``."""
        req = build_truth_report(camera_id, frame_id, detection_id, range_m, range_sigma_m,
                                 source=source, track_id=track_id, capture_time=capture_time)
        try:
            resp = await self._stub.ReportTruth(req, timeout=self._timeout(timeout),
                                                metadata=_auth(token))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return TruthAck.from_proto(resp)

    async def reset_calibration(self, camera_id: str, *, token: Optional[str] = None,
                                timeout: Optional[float] = None) -> CameraCalibration:
        """As ``Client.reset_calibration``."""
        try:
            resp = await self._stub.ResetCalibration(
                pb.ResetCalibrationRequest(camera_id=camera_id),
                timeout=self._timeout(timeout), metadata=_auth(token))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return CameraCalibration.from_proto(resp)

    async def health(self, service: str = "", *,
                     timeout: Optional[float] = None) -> HealthStatus:
        try:
            resp = await self._health.Check(health_pb2.HealthCheckRequest(service=service),
                                            timeout=self._timeout(timeout))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return HealthStatus(resp.status)

    async def wait_until_serving(self, timeout: float = 30.0, interval: float = 0.1) -> None:
        deadline = time.monotonic() + timeout
        last = "no answer"
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DronedarError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                    f"{self.address} not SERVING after {timeout} s ({last})")
            try:
                status = await self.health(timeout=min(left, 2.0))
                if status == HealthStatus.SERVING:
                    return
                last = status.name
            except DronedarError as e:
                last = str(e)
            await asyncio.sleep(min(interval, max(deadline - time.monotonic(), 0)))

    async def close(self) -> None:
        await self._channel.close()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()


class AsyncEstimateStream:
    """``EstimateStream`` for asyncio: ``await send(...)``, ``async for`` results."""

    def __init__(self, stub: pb_grpc.RangingStub, camera_id: str, timeout: Optional[float]):
        self.camera_id = camera_id
        self._frame_ids = itertools.count(1)
        self._closed = False
        self._call = stub.EstimateStream(timeout=timeout)

    async def send(self, frame: Any, boxes: Any, *, frame_id: Optional[int] = None,
                   **kwargs: Any) -> int:
        if self._closed:
            raise RuntimeError("send() on a closed stream")
        if frame_id is None:
            frame_id = next(self._frame_ids)
        req = build_request(frame, boxes, camera_id=self.camera_id, frame_id=frame_id, **kwargs)
        try:
            await self._call.write(req)
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return frame_id

    async def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                await self._call.done_writing()
            except grpc.RpcError as e:
                raise DronedarError.from_rpc_error(e) from None

    def cancel(self) -> None:
        self._closed = True
        self._call.cancel()

    async def receive(self) -> Optional[EstimateResult]:
        """The next result, or None when the stream has ended."""
        try:
            resp = await self._call.read()
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        if resp is grpc.aio.EOF:
            return None
        return EstimateResult.from_proto(resp)

    def __aiter__(self) -> "AsyncEstimateStream":
        return self

    async def __anext__(self) -> EstimateResult:
        result = await self.receive()
        if result is None:
            raise StopAsyncIteration
        return result

    async def __aenter__(self) -> "AsyncEstimateStream":
        return self

    async def __aexit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is not None:
            self.cancel()
        else:
            await self.close()
