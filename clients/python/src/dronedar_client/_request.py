"""Builds ``EstimateRequest`` messages from NumPy frames, bytes and boxes."""

from __future__ import annotations

import os
from datetime import datetime, timezone
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from ._types import Intrinsics
from .v1 import ranging_pb2 as pb

ImageLike = Union[np.ndarray, bytes, bytearray, memoryview, "os.PathLike[str]"]
IntrinsicsLike = Union[Intrinsics, Mapping[str, float], Sequence[float]]

_BOX_FORMATS = ("xywh", "xyxy")
_CHANNELS = ("rgb", "bgr")


def _to_numpy(a: Any) -> np.ndarray:
    """NumPy view of an array-like; torch tensors (ultralytics Boxes.xyxy) included."""
    if hasattr(a, "detach") and hasattr(a, "cpu"):  # torch.Tensor, without importing torch
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def boxes_to_array(boxes: Any, box_format: str) -> np.ndarray:
    """An (N, 4) float64 array of x_min, y_min, width, height."""
    if box_format not in _BOX_FORMATS:
        raise ValueError(f"box_format must be one of {_BOX_FORMATS}, got {box_format!r}")
    if boxes is None:
        return np.zeros((0, 4), dtype=np.float64)
    arr = _to_numpy(boxes)
    if arr.size == 0:
        return np.zeros((0, 4), dtype=np.float64)
    arr = arr.astype(np.float64, copy=False)
    if arr.ndim == 1 and arr.shape[0] == 4:
        arr = arr.reshape(1, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"boxes must have shape (N, 4), got {arr.shape}")
    if box_format == "xyxy":
        arr = np.stack([arr[:, 0], arr[:, 1], arr[:, 2] - arr[:, 0], arr[:, 3] - arr[:, 1]],
                       axis=1)
    return arr


def image_message(image: ImageLike, channels: str) -> Tuple[str, Any, Tuple[int, int]]:
    """("raw" | "encoded", message, (width, height) or (0, 0) when unknown)."""
    if channels not in _CHANNELS:
        raise ValueError(f"channels must be one of {_CHANNELS}, got {channels!r}")
    if isinstance(image, (bytes, bytearray, memoryview)):
        return "encoded", pb.EncodedImage(data=bytes(image)), (0, 0)
    if isinstance(image, (str, os.PathLike)):
        with open(image, "rb") as f:
            return "encoded", pb.EncodedImage(data=f.read()), (0, 0)
    arr = _to_numpy(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"image arrays must be uint8, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 2:
        fmt = pb.PIXEL_FORMAT_GRAY8
    elif arr.ndim == 3 and arr.shape[2] == 3:
        fmt = pb.PIXEL_FORMAT_RGB8 if channels == "rgb" else pb.PIXEL_FORMAT_BGR8
    else:
        raise ValueError(f"image arrays must be H×W×3 (or H×W grey), got shape {arr.shape}")
    height, width = arr.shape[:2]
    if width == 0 or height == 0:
        raise ValueError(f"image array is empty: shape {arr.shape}")
    raw = pb.RawImage(width=width, height=height, format=fmt,
                      data=np.ascontiguousarray(arr).tobytes())
    return "raw", raw, (width, height)


def intrinsics_message(intrinsics: IntrinsicsLike) -> pb.CameraIntrinsics:
    if isinstance(intrinsics, Intrinsics):
        fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    elif isinstance(intrinsics, Mapping):
        fx, fy, cx, cy = (intrinsics[k] for k in ("fx", "fy", "cx", "cy"))
    else:
        fx, fy, cx, cy = intrinsics
    return pb.CameraIntrinsics(fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy))


def _per_box(name: str, values: Optional[Sequence[Any]], n: int) -> Sequence[Any]:
    if values is None:
        return [None] * n
    values = list(_to_numpy(values).tolist() if not isinstance(values, (list, tuple))
                  else values)
    if len(values) != n:
        raise ValueError(f"{name} has {len(values)} entries for {n} boxes")
    return values


def _set_time(msg: Any, capture_time: Union[datetime, float, None]) -> None:
    """Sets ``msg.capture_time`` from a datetime (naive: UTC) or Unix seconds."""
    if capture_time is None:
        return
    if isinstance(capture_time, datetime):
        if capture_time.tzinfo is None:  # naive: taken as UTC
            capture_time = capture_time.replace(tzinfo=timezone.utc)
    else:  # seconds since the Unix epoch, to the microsecond (a float's precision)
        capture_time = datetime.fromtimestamp(float(capture_time), tz=timezone.utc)
    msg.capture_time.FromDatetime(capture_time)


def build_truth_report(camera_id: str, frame_id: int, detection_id: str, range_m: float,
                       range_sigma_m: float, source: str = "", track_id: str = "",
                       capture_time: Union[datetime, float, None] = None) -> pb.TruthReport:
    """The TruthReport of ``Client.report_truth``: the answer named by
    ``frame_id`` + ``detection_id``, or (``detection_id=""``) by
    ``track_id`` + the request's ``capture_time``, exactly as sent."""
    msg = pb.TruthReport(camera_id=camera_id, frame_id=int(frame_id), detection_id=detection_id,
                         range_m=float(range_m), range_sigma_m=float(range_sigma_m),
                         source=source, track_id=track_id)
    _set_time(msg, capture_time)
    return msg


def build_request(
    frame: Optional[ImageLike],
    boxes: Any,
    *,
    camera_id: str,
    frame_id: Optional[int] = None,
    capture_time: Union[datetime, float, None] = None,
    intrinsics: Optional[IntrinsicsLike] = None,
    box_format: str = "xywh",
    channels: str = "rgb",
    crops: Optional[Sequence[Optional[ImageLike]]] = None,
    frame_size: Optional[Tuple[int, int]] = None,
    detection_ids: Optional[Sequence[str]] = None,
    track_ids: Optional[Sequence[str]] = None,
    class_ids: Optional[Sequence[Optional[int]]] = None,
    confidences: Optional[Sequence[float]] = None,
    spans_m: Optional[Sequence[Optional[float]]] = None,
) -> pb.EstimateRequest:
    """The EstimateRequest for one frame; see ``Client.estimate``."""
    box_arr = boxes_to_array(boxes, box_format)
    n = box_arr.shape[0]
    req = pb.EstimateRequest(camera_id=camera_id, frame_id=int(frame_id or 0))
    _set_time(req, capture_time)
    if frame is not None:
        kind, msg, size = image_message(frame, channels)
        getattr(req, kind).CopyFrom(msg)
        if frame_size is not None:
            req.frame_width, req.frame_height = (int(v) for v in frame_size)
        elif size != (0, 0):
            req.frame_width, req.frame_height = size
    else:
        if crops is None:
            raise ValueError("frame is None: pass crops (one per box) and frame_size")
        if frame_size is None:
            raise ValueError("frame is None: frame_size=(width, height) of the frame the "
                             "boxes refer to is required")
        req.frame_width, req.frame_height = (int(v) for v in frame_size)
    if intrinsics is not None:
        req.intrinsics.CopyFrom(intrinsics_message(intrinsics))

    crop_list = _per_box("crops", crops, n)
    det_ids = _per_box("detection_ids", detection_ids, n)
    trk_ids = _per_box("track_ids", track_ids, n)
    cls_ids = _per_box("class_ids", class_ids, n)
    confs = _per_box("confidences", confidences, n)
    spans = _per_box("spans_m", spans_m, n)
    for i in range(n):
        x, y, w, h = box_arr[i]
        det = req.detections.add(
            detection_id=str(det_ids[i]) if det_ids[i] is not None else str(i),
            track_id=str(trk_ids[i]) if trk_ids[i] is not None else "",
            x_min=x, y_min=y, width=w, height=h,
            confidence=float(confs[i]) if confs[i] is not None else 0.0,
        )
        # Presence matters: class 0 is a class (YOLO counts from 0), None
        # is no class; a span of None is "not known".
        if cls_ids[i] is not None:
            det.class_id = int(cls_ids[i])
        if spans[i] is not None:
            det.span_m = float(spans[i])
        if crop_list[i] is not None:
            kind, msg, _ = image_message(crop_list[i], channels)
            getattr(det.crop, kind).CopyFrom(msg)
    return req
