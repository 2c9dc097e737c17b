"""Blocking client: ``Client`` and its ``EstimateStream``."""

from __future__ import annotations

import itertools
import queue
import threading
import time
from typing import Any, Iterator, Optional, Sequence

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from . import _channel
from ._request import build_request, build_truth_report
from ._types import (CameraCalibration, DronedarError, EstimateResult, HealthStatus, ModelInfo,
                     TruthAck)
from .v1 import ranging_pb2 as pb
from .v1 import ranging_pb2_grpc as pb_grpc

_SENTINEL = object()


def _auth(token: Optional[str]) -> Optional[tuple]:
    return (("authorization", f"Bearer {token}"),) if token else None


class Client:
    """A DroneDAR server at ``address`` (``host:port``).

    ``tls``: None (plaintext), True (system roots), a ``TLS`` of PEM paths or
    ``grpc.ChannelCredentials``. ``timeout``: the default deadline of every
    call in seconds (None: no deadline); each method takes ``timeout=`` too.
    Use as a context manager, or call ``close()``.
    """

    def __init__(self, address: str, *, tls: _channel.TLSLike = None,
                 timeout: Optional[float] = None,
                 options: Sequence[tuple] = _channel.DEFAULT_OPTIONS,
                 retry: Optional[_channel.Retry] = _channel.Retry()):
        creds = _channel.credentials(tls)
        opts = _channel.channel_options(options, retry)
        self.address = address
        self.timeout = timeout
        self._channel = (grpc.secure_channel(address, creds, options=opts)
                         if creds is not None
                         else grpc.insecure_channel(address, options=opts))
        self._stub = pb_grpc.RangingStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def _timeout(self, timeout: Optional[float]) -> Optional[float]:
        return self.timeout if timeout is None else timeout

    def estimate(self, frame: Any, boxes: Any, *, camera_id: str,
                 frame_id: Optional[int] = None, capture_time: Any = None,
                 intrinsics: Any = None, box_format: str = "xywh", channels: str = "rgb",
                 crops: Optional[Sequence[Any]] = None, frame_size: Optional[tuple] = None,
                 detection_ids: Optional[Sequence[str]] = None,
                 track_ids: Optional[Sequence[str]] = None,
                 class_ids: Optional[Sequence[Optional[int]]] = None,
                 confidences: Optional[Sequence[float]] = None,
                 spans_m: Optional[Sequence[Optional[float]]] = None,
                 timeout: Optional[float] = None) -> EstimateResult:
        """Ranges every box of one frame.

        ``frame``: an H×W×3 uint8 array (``channels="rgb"``, or ``"bgr"`` as
        OpenCV gives it; sent uncompressed as a RawImage), JPEG/PNG bytes, a
        path to such a file, or None when every box has a crop (then
        ``frame_size=(width, height)`` is needed). ``boxes``: (N, 4) array or
        list in full-frame pixels, ``box_format="xywh"`` (x_min, y_min, width,
        height; OpenCV rectangles) or ``"xyxy"`` (ultralytics
        ``Boxes.xyxy``). ``crops``: per box, an array or encoded bytes of
        exactly that box, or None. Detection ids default to the box index.
        ``class_ids``: per box, the detector's class (0 is a class; None is
        none), looked up in the server's class table for the target's span.
        ``spans_m``: per box, the target's known span in metres, or None;
        it wins over the class table (``RangeResult.span_source`` says
        which was used).
        Raises DronedarError when the call fails; a bad box is not a failure
        but that box's ``status``.
        """
        req = build_request(frame, boxes, camera_id=camera_id, frame_id=frame_id,
                            capture_time=capture_time, intrinsics=intrinsics,
                            box_format=box_format, channels=channels, crops=crops,
                            frame_size=frame_size, detection_ids=detection_ids,
                            track_ids=track_ids, class_ids=class_ids, confidences=confidences,
                            spans_m=spans_m)
        try:
            resp = self._stub.Estimate(req, timeout=self._timeout(timeout))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return EstimateResult.from_proto(resp)

    def stream(self, camera_id: str, *, timeout: Optional[float] = None) -> "EstimateStream":
        """An ``EstimateStream`` for one camera's feed (per-track filtering)."""
        return EstimateStream(self._stub, camera_id, self._timeout(timeout))

    def model_info(self, *, timeout: Optional[float] = None) -> ModelInfo:
        try:
            resp = self._stub.GetModelInfo(pb.GetModelInfoRequest(),
                                           timeout=self._timeout(timeout))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return ModelInfo.from_proto(resp)

    def report_truth(self, camera_id: str, frame_id: int, detection_id: str, range_m: float,
                     range_sigma_m: float, *, source: str = "", track_id: str = "",
                     capture_time: Any = None, token: Optional[str] = None,
                     timeout: Optional[float] = None) -> TruthAck:
        """Tells the server the true range of a detection it answered
        (``camera_id``, ``frame_id``, ``detection_id`` of that request), so
        that the camera's later answers are calibrated. ``token``: a bearer
        token of the server's ``calibration.report_tokens`` (without any,
        the server takes reports from loopback callers only). A report that
        cannot be used is not an exception but the ack's ``status``; sending
        one again is safe (``DUPLICATE``). With ``detection_id=""`` the
        answer is named by ``track_id`` and the request's ``capture_time``
        (a radar track knows when, not which frame)."""
        req = build_truth_report(camera_id, frame_id, detection_id, range_m, range_sigma_m,
                                 source=source, track_id=track_id, capture_time=capture_time)
        try:
            resp = self._stub.ReportTruth(req, timeout=self._timeout(timeout),
                                          metadata=_auth(token))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return TruthAck.from_proto(resp)

    def reset_calibration(self, camera_id: str, *, token: Optional[str] = None,
                          timeout: Optional[float] = None) -> CameraCalibration:
        """Forgets one camera's calibration (same permission as report_truth)."""
        try:
            resp = self._stub.ResetCalibration(pb.ResetCalibrationRequest(camera_id=camera_id),
                                               timeout=self._timeout(timeout),
                                               metadata=_auth(token))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return CameraCalibration.from_proto(resp)

    def health(self, service: str = "", *, timeout: Optional[float] = None) -> HealthStatus:
        """``grpc.health.v1`` status of ``service`` ("" or "dronedar.v1.Ranging")."""
        try:
            resp = self._health.Check(health_pb2.HealthCheckRequest(service=service),
                                      timeout=self._timeout(timeout))
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return HealthStatus(resp.status)

    def wait_until_serving(self, timeout: float = 30.0, interval: float = 0.1) -> None:
        """Blocks until health is SERVING; DronedarError(DEADLINE_EXCEEDED) after timeout."""
        deadline = time.monotonic() + timeout
        last = "no answer"
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DronedarError(grpc.StatusCode.DEADLINE_EXCEEDED,
                                    f"{self.address} not SERVING after {timeout} s ({last})")
            try:
                status = self.health(timeout=min(left, 2.0))
                if status == HealthStatus.SERVING:
                    return
                last = status.name
            except DronedarError as e:
                last = str(e)
            time.sleep(min(interval, max(deadline - time.monotonic(), 0)))

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class EstimateStream:
    """One ``EstimateStream`` call: ``send`` frames, iterate results in send order.

    ::

        with client.stream("north-mast") as s:
            for frame, boxes, ids in frames:
                s.send(frame, boxes, track_ids=ids, capture_time=t)
                print(next(s))          # or: iterate after sending all

    ``send`` takes ``estimate``'s arguments (camera_id is the stream's) and
    returns the frame id sent (1, 2, ... when none is given). Leaving the
    ``with`` block (or ``close()``) ends the sending side; the results still
    due can be read after it. A request that fails alone yields a result with
    ``error`` set; a failure of the call raises DronedarError. ``timeout``
    is the deadline of the whole stream. Iterating waits for the next result:
    a ``for`` loop over the stream ends only once it is closed and every
    result has come back, so inside the ``with`` block read with ``next(s)``.
    """

    def __init__(self, stub: pb_grpc.RangingStub, camera_id: str, timeout: Optional[float]):
        self.camera_id = camera_id
        self._requests: "queue.Queue[Any]" = queue.Queue()
        self._frame_ids = itertools.count(1)
        self._closed = False
        self._lock = threading.Lock()
        self._call = stub.EstimateStream(self._request_iter(), timeout=timeout)

    def _request_iter(self) -> Iterator[pb.EstimateRequest]:
        while True:
            item = self._requests.get()
            if item is _SENTINEL:
                return
            yield item

    def send(self, frame: Any, boxes: Any, *, frame_id: Optional[int] = None,
             **kwargs: Any) -> int:
        with self._lock:
            if self._closed:
                raise RuntimeError("send() on a closed stream")
            if frame_id is None:
                frame_id = next(self._frame_ids)
            self._requests.put(build_request(frame, boxes, camera_id=self.camera_id,
                                             frame_id=frame_id, **kwargs))
        return frame_id

    def close(self) -> None:
        """Ends the sending side (half-close); results still due stay readable."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._requests.put(_SENTINEL)

    def cancel(self) -> None:
        self.close()
        self._call.cancel()

    def __iter__(self) -> "EstimateStream":
        return self

    def __next__(self) -> EstimateResult:
        try:
            resp = next(self._call)
        except StopIteration:
            raise
        except grpc.RpcError as e:
            raise DronedarError.from_rpc_error(e) from None
        return EstimateResult.from_proto(resp)

    def __enter__(self) -> "EstimateStream":
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is not None:
            self.cancel()
        else:
            self.close()
