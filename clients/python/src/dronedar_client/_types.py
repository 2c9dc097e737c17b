"""Result and error types of the DroneDAR client (plain dataclasses)."""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Iterator, Optional, Sequence, Tuple

import grpc

from .v1 import ranging_pb2 as pb


class DetectionStatus(enum.IntEnum):
    """Why a detection was or was not ranged (``dronedar.v1.DetectionStatus``)."""

    UNSPECIFIED = pb.DETECTION_STATUS_UNSPECIFIED
    OK = pb.DETECTION_STATUS_OK
    INVALID_BOX = pb.DETECTION_STATUS_INVALID_BOX
    DEGENERATE_BOX = pb.DETECTION_STATUS_DEGENERATE_BOX
    BOX_OUTSIDE_FRAME = pb.DETECTION_STATUS_BOX_OUTSIDE_FRAME
    INVALID_CROP = pb.DETECTION_STATUS_INVALID_CROP
    INVALID_ID = pb.DETECTION_STATUS_INVALID_ID
    IMPLAUSIBLE_RANGE = pb.DETECTION_STATUS_IMPLAUSIBLE_RANGE
    INVALID_SPAN = pb.DETECTION_STATUS_INVALID_SPAN

    @classmethod
    def from_proto(cls, value: int) -> "DetectionStatus":
        try:
            return cls(value)
        except ValueError:  # a newer server's status: keep the number
            return cls.UNSPECIFIED


class HealthStatus(enum.IntEnum):
    """``grpc.health.v1.HealthCheckResponse.ServingStatus``."""

    UNKNOWN = 0
    SERVING = 1
    NOT_SERVING = 2
    SERVICE_UNKNOWN = 3


_CODES_BY_NUMBER = {code.value[0]: code for code in grpc.StatusCode}


class DronedarError(Exception):
    """A failed call: the gRPC status code and the server's message.

    Raised by every client method whose call fails (INVALID_ARGUMENT for an
    unusable request, RESOURCE_EXHAUSTED when the server sheds load,
    UNAVAILABLE when it cannot be reached or is draining, DEADLINE_EXCEEDED
    ...). On streams, a request that fails alone does not raise: its result's
    ``error`` is a DronedarError and the stream goes on.
    """

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message

    @classmethod
    def from_rpc_error(cls, err: grpc.RpcError) -> "DronedarError":
        code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
        details = err.details() if hasattr(err, "details") else str(err)
        return cls(code or grpc.StatusCode.UNKNOWN, details or "")

    @classmethod
    def from_code_number(cls, number: int, message: str) -> "DronedarError":
        return cls(_CODES_BY_NUMBER.get(number, grpc.StatusCode.UNKNOWN), message)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the full frame, pixels (``CameraIntrinsics``)."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, hfov_deg: float, width: int, height: int,
                  vfov_deg: Optional[float] = None) -> "Intrinsics":
        """fx = (width / 2) / tan(hfov / 2); fy from vfov, else square pixels."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        fy = fx if vfov_deg is None else (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        return cls(fx=fx, fy=fy, cx=width / 2.0, cy=height / 2.0)


def _name(enum: Any, value: int, prefix: str) -> str:
    """An enum value's name without its prefix; a newer server's value
    that this client does not know reads UNSPECIFIED, as statuses do."""
    try:
        return enum.Name(value).removeprefix(prefix)
    except ValueError:
        return "UNSPECIFIED"


@dataclass(frozen=True)
class RangeResult:
    """The range of one detection (``RangeEstimate``).

    The range fields are None unless ``status`` is OK; the sigma fields
    only when the model has an uncertainty output; the filtered fields only
    on streams, for detections with a track id. ``track_update`` says what
    the server's track filter did (the ``TrackUpdate`` enum's name without
    its prefix: ``STARTED``, ``UPDATED``, ``RESTARTED``, ``NOT_FILTERED``,
    or ``UNSPECIFIED`` when untracked) and ``track_message`` why, for the
    last two. ``span_m_used`` is the target span the answer assumes and
    ``span_source`` where it came from (``REQUEST``, ``CLASS``, ``MODEL``,
    or ``NONE`` for a model that takes no span; ``UNSPECIFIED`` when not
    OK), ``span_message`` why it is not what was asked (an unknown class),
    ``span_spread_used`` the class entry's σ of ln span (0 unless
    ``CLASS``): ``(range_m · span_spread_used)²`` of ``sigma_m²`` is the
    target's unknown size, the same error on every frame of a track.
    ``class_ratio_used`` is the model's ratio for the detection's class
    (its airframe's geometry) that multiplied the answer, None when none
    applied. ``calibration_factor`` is the camera's field-calibration
    factor (truth reports, ``Client.report_truth``) that multiplied it,
    None while the camera has too few reports.
    """

    detection_id: str
    track_id: str
    status: DetectionStatus
    status_message: str
    range_m: Optional[float]
    range_ft: Optional[float]
    sigma_m: Optional[float]
    filtered_range_m: Optional[float]
    filtered_sigma_m: Optional[float]
    range_rate_mps: Optional[float]
    track_update: str = "UNSPECIFIED"
    track_message: str = ""
    span_m_used: Optional[float] = None
    span_source: str = "UNSPECIFIED"
    span_message: str = ""
    span_spread_used: Optional[float] = None
    class_ratio_used: Optional[float] = None
    calibration_factor: Optional[float] = None

    @property
    def ok(self) -> bool:
        return self.status == DetectionStatus.OK

    @classmethod
    def from_proto(cls, m: pb.RangeEstimate) -> "RangeResult":
        ok = m.status == pb.DETECTION_STATUS_OK

        def opt(name: str) -> Optional[float]:
            return getattr(m, name) if m.HasField(name) else None

        var = opt("range_variance_m2")
        fvar = opt("filtered_range_variance_m2")
        return cls(
            detection_id=m.detection_id,
            track_id=m.track_id,
            status=DetectionStatus.from_proto(m.status),
            status_message=m.status_message,
            range_m=m.range_m if ok else None,
            range_ft=m.range_ft if ok else None,
            sigma_m=math.sqrt(var) if var is not None and var >= 0 else None,
            filtered_range_m=opt("filtered_range_m"),
            filtered_sigma_m=math.sqrt(fvar) if fvar is not None and fvar >= 0 else None,
            range_rate_mps=opt("filtered_range_rate_mps"),
            track_update=_name(pb.TrackUpdate, m.track_update, "TRACK_UPDATE_"),
            track_message=m.track_message,
            span_m_used=opt("span_m_used"),
            span_source=_name(pb.SpanSource, m.span_source, "SPAN_SOURCE_"),
            span_message=m.span_message,
            span_spread_used=opt("span_spread_used"),
            class_ratio_used=opt("class_ratio_used"),
            calibration_factor=opt("calibration_factor"),
        )


@dataclass(frozen=True)
class Timings:
    """Server wall time of one request, microseconds."""

    decode_us: int
    preprocess_us: int
    queue_us: int
    inference_us: int
    total_us: int


@dataclass(frozen=True)
class EstimateResult:
    """The answer to one frame: one RangeResult per box, in box order.

    Iterating, ``len`` and indexing go over ``estimates``. ``error`` is set
    only on streams, when this request failed as a whole (then
    ``estimates`` is empty). ``truth_acks``: one per truth report the
    request carried, in order.
    """

    camera_id: str
    frame_id: int
    capture_time: Optional[datetime]
    estimates: Tuple[RangeResult, ...]
    model_name: str
    model_version: str
    timings: Optional[Timings]
    error: Optional[DronedarError] = field(default=None, compare=False)
    truth_acks: Tuple["TruthAck", ...] = ()

    def __iter__(self) -> Iterator[RangeResult]:
        return iter(self.estimates)

    def __len__(self) -> int:
        return len(self.estimates)

    def __getitem__(self, i: int) -> RangeResult:
        return self.estimates[i]

    def raise_for_error(self) -> "EstimateResult":
        if self.error is not None:
            raise self.error
        return self

    @classmethod
    def from_proto(cls, m: pb.EstimateResponse) -> "EstimateResult":
        t = m.timings if m.HasField("timings") else None
        return cls(
            camera_id=m.camera_id,
            frame_id=m.frame_id,
            capture_time=(m.capture_time.ToDatetime(tzinfo=timezone.utc)
                          if m.HasField("capture_time") else None),
            estimates=tuple(RangeResult.from_proto(e) for e in m.estimates),
            model_name=m.model_name,
            model_version=m.model_version,
            timings=Timings(t.decode_us, t.preprocess_us, t.queue_us, t.inference_us,
                            t.total_us) if t is not None else None,
            error=(DronedarError.from_code_number(m.error.code, m.error.message)
                   if m.HasField("error") else None),
            truth_acks=tuple(TruthAck.from_proto(a) for a in m.truth_acks),
        )


@dataclass(frozen=True)
class ModelInfo:
    """The loaded model and how it is served (``ModelInfo``)."""

    name: str
    version: str
    architecture: str
    input_size: int
    box_features: str
    box_feature_dim: int
    output_unit: str
    has_uncertainty: bool
    execution_provider: str
    max_batch_size: int
    training_summary: str
    needs_focal_length: bool
    camera_ids: Sequence[str]
    accepts_span: bool = False
    model_prior_span_m: Optional[float] = None
    prior_span_m: Optional[float] = None
    prior_span_spread: Optional[float] = None
    classes: Sequence["ClassSpan"] = ()
    calibrations: Sequence["CameraCalibration"] = ()

    @property
    def training_summary_json(self) -> Any:
        """``training_summary`` parsed (None when the model has none)."""
        return json.loads(self.training_summary) if self.training_summary else None

    @classmethod
    def from_proto(cls, m: pb.ModelInfo) -> "ModelInfo":
        return cls(
            name=m.name,
            version=m.version,
            architecture=m.architecture,
            input_size=m.input_size,
            box_features=m.box_features,
            box_feature_dim=m.box_feature_dim,
            output_unit=m.output_unit,
            has_uncertainty=m.has_uncertainty,
            execution_provider=m.execution_provider,
            max_batch_size=m.max_batch_size,
            training_summary=m.training_summary,
            needs_focal_length=m.needs_focal_length,
            camera_ids=tuple(m.camera_ids),
            accepts_span=m.accepts_span,
            model_prior_span_m=(m.model_prior_span_m
                                if m.HasField("model_prior_span_m") else None),
            prior_span_m=m.prior_span_m if m.HasField("prior_span_m") else None,
            prior_span_spread=(m.prior_span_spread
                               if m.HasField("prior_span_spread") else None),
            classes=tuple(ClassSpan(c.class_id, c.name, c.span_m, c.span_spread,
                                    c.class_ratio if c.HasField("class_ratio") else None)
                          for c in m.classes),
            calibrations=tuple(CameraCalibration.from_proto(c) for c in m.calibrations),
        )


@dataclass(frozen=True)
class ClassSpan:
    """One entry of the server's class table (``[classes.<id>]``), with
    the model's ratio for a class of its name (None when it has none)."""

    class_id: int
    name: str
    span_m: float
    span_spread: float
    class_ratio: Optional[float] = None


@dataclass(frozen=True)
class CameraCalibration:
    """One camera's field calibration (``CameraCalibration``): answers are
    multiplied by ``factor`` once ``applied`` (enough reports)."""

    camera_id: str
    reports: int
    factor: float
    log_sigma: float
    applied: bool

    @classmethod
    def from_proto(cls, m: pb.CameraCalibration) -> "CameraCalibration":
        return cls(m.camera_id, m.reports, m.factor, m.log_sigma, m.applied)


@dataclass(frozen=True)
class TruthAck:
    """What became of one truth report (``TruthAck``). ``status`` is the
    ``TruthStatus`` name without its prefix (``ACCEPTED``, ``NO_MATCH``,
    ``INVALID``, ``DUPLICATE``, ``CAMERA_LIMIT``, ``DISABLED``,
    ``REFUSED``), ``message`` why, ``log_ratio`` ln(truth ÷ answer) of an
    accepted report, ``calibration`` the camera's state after it."""

    status: str
    message: str
    log_ratio: Optional[float]
    calibration: Optional[CameraCalibration]

    @property
    def accepted(self) -> bool:
        return self.status == "ACCEPTED"

    @classmethod
    def from_proto(cls, m: pb.TruthAck) -> "TruthAck":
        return cls(
            status=_name(pb.TruthStatus, m.status, "TRUTH_STATUS_"),
            message=m.message,
            log_ratio=m.log_ratio if m.HasField("log_ratio") else None,
            calibration=(CameraCalibration.from_proto(m.calibration)
                         if m.HasField("calibration") else None),
        )
