import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class PixelFormat(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    PIXEL_FORMAT_UNSPECIFIED: _ClassVar[PixelFormat]
    PIXEL_FORMAT_RGB8: _ClassVar[PixelFormat]
    PIXEL_FORMAT_BGR8: _ClassVar[PixelFormat]
    PIXEL_FORMAT_GRAY8: _ClassVar[PixelFormat]

class DetectionStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DETECTION_STATUS_UNSPECIFIED: _ClassVar[DetectionStatus]
    DETECTION_STATUS_OK: _ClassVar[DetectionStatus]
    DETECTION_STATUS_INVALID_BOX: _ClassVar[DetectionStatus]
    DETECTION_STATUS_DEGENERATE_BOX: _ClassVar[DetectionStatus]
    DETECTION_STATUS_BOX_OUTSIDE_FRAME: _ClassVar[DetectionStatus]
    DETECTION_STATUS_INVALID_CROP: _ClassVar[DetectionStatus]
    DETECTION_STATUS_INVALID_ID: _ClassVar[DetectionStatus]
    DETECTION_STATUS_IMPLAUSIBLE_RANGE: _ClassVar[DetectionStatus]
    DETECTION_STATUS_INVALID_SPAN: _ClassVar[DetectionStatus]

class SpanSource(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SPAN_SOURCE_UNSPECIFIED: _ClassVar[SpanSource]
    SPAN_SOURCE_REQUEST: _ClassVar[SpanSource]
    SPAN_SOURCE_CLASS: _ClassVar[SpanSource]
    SPAN_SOURCE_MODEL: _ClassVar[SpanSource]
    SPAN_SOURCE_NONE: _ClassVar[SpanSource]

class TrackUpdate(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TRACK_UPDATE_UNSPECIFIED: _ClassVar[TrackUpdate]
    TRACK_UPDATE_STARTED: _ClassVar[TrackUpdate]
    TRACK_UPDATE_UPDATED: _ClassVar[TrackUpdate]
    TRACK_UPDATE_RESTARTED: _ClassVar[TrackUpdate]
    TRACK_UPDATE_NOT_FILTERED: _ClassVar[TrackUpdate]

class TruthStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TRUTH_STATUS_UNSPECIFIED: _ClassVar[TruthStatus]
    TRUTH_STATUS_ACCEPTED: _ClassVar[TruthStatus]
    TRUTH_STATUS_NO_MATCH: _ClassVar[TruthStatus]
    TRUTH_STATUS_INVALID: _ClassVar[TruthStatus]
    TRUTH_STATUS_DUPLICATE: _ClassVar[TruthStatus]
    TRUTH_STATUS_CAMERA_LIMIT: _ClassVar[TruthStatus]
    TRUTH_STATUS_DISABLED: _ClassVar[TruthStatus]
    TRUTH_STATUS_REFUSED: _ClassVar[TruthStatus]
PIXEL_FORMAT_UNSPECIFIED: PixelFormat
PIXEL_FORMAT_RGB8: PixelFormat
PIXEL_FORMAT_BGR8: PixelFormat
PIXEL_FORMAT_GRAY8: PixelFormat
DETECTION_STATUS_UNSPECIFIED: DetectionStatus
DETECTION_STATUS_OK: DetectionStatus
DETECTION_STATUS_INVALID_BOX: DetectionStatus
DETECTION_STATUS_DEGENERATE_BOX: DetectionStatus
DETECTION_STATUS_BOX_OUTSIDE_FRAME: DetectionStatus
DETECTION_STATUS_INVALID_CROP: DetectionStatus
DETECTION_STATUS_INVALID_ID: DetectionStatus
DETECTION_STATUS_IMPLAUSIBLE_RANGE: DetectionStatus
DETECTION_STATUS_INVALID_SPAN: DetectionStatus
SPAN_SOURCE_UNSPECIFIED: SpanSource
SPAN_SOURCE_REQUEST: SpanSource
SPAN_SOURCE_CLASS: SpanSource
SPAN_SOURCE_MODEL: SpanSource
SPAN_SOURCE_NONE: SpanSource
TRACK_UPDATE_UNSPECIFIED: TrackUpdate
TRACK_UPDATE_STARTED: TrackUpdate
TRACK_UPDATE_UPDATED: TrackUpdate
TRACK_UPDATE_RESTARTED: TrackUpdate
TRACK_UPDATE_NOT_FILTERED: TrackUpdate
TRUTH_STATUS_UNSPECIFIED: TruthStatus
TRUTH_STATUS_ACCEPTED: TruthStatus
TRUTH_STATUS_NO_MATCH: TruthStatus
TRUTH_STATUS_INVALID: TruthStatus
TRUTH_STATUS_DUPLICATE: TruthStatus
TRUTH_STATUS_CAMERA_LIMIT: TruthStatus
TRUTH_STATUS_DISABLED: TruthStatus
TRUTH_STATUS_REFUSED: TruthStatus

class EncodedImage(_message.Message):
    __slots__ = ("data",)
    DATA_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    def __init__(self, data: _Optional[bytes] = ...) -> None: ...

class RawImage(_message.Message):
    __slots__ = ("width", "height", "format", "row_stride", "data")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    ROW_STRIDE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    format: PixelFormat
    row_stride: int
    data: bytes
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., format: _Optional[_Union[PixelFormat, str]] = ..., row_stride: _Optional[int] = ..., data: _Optional[bytes] = ...) -> None: ...

class Image(_message.Message):
    __slots__ = ("encoded", "raw")
    ENCODED_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    encoded: EncodedImage
    raw: RawImage
    def __init__(self, encoded: _Optional[_Union[EncodedImage, _Mapping]] = ..., raw: _Optional[_Union[RawImage, _Mapping]] = ...) -> None: ...

class CameraIntrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ...) -> None: ...

class Detection(_message.Message):
    __slots__ = ("detection_id", "track_id", "x_min", "y_min", "width", "height", "class_id", "confidence", "crop", "span_m")
    DETECTION_ID_FIELD_NUMBER: _ClassVar[int]
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    X_MIN_FIELD_NUMBER: _ClassVar[int]
    Y_MIN_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    CLASS_ID_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    CROP_FIELD_NUMBER: _ClassVar[int]
    SPAN_M_FIELD_NUMBER: _ClassVar[int]
    detection_id: str
    track_id: str
    x_min: float
    y_min: float
    width: float
    height: float
    class_id: int
    confidence: float
    crop: Image
    span_m: float
    def __init__(self, detection_id: _Optional[str] = ..., track_id: _Optional[str] = ..., x_min: _Optional[float] = ..., y_min: _Optional[float] = ..., width: _Optional[float] = ..., height: _Optional[float] = ..., class_id: _Optional[int] = ..., confidence: _Optional[float] = ..., crop: _Optional[_Union[Image, _Mapping]] = ..., span_m: _Optional[float] = ...) -> None: ...

class EstimateRequest(_message.Message):
    __slots__ = ("camera_id", "frame_id", "capture_time", "encoded", "raw", "frame_width", "frame_height", "detections", "intrinsics", "truths")
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    CAPTURE_TIME_FIELD_NUMBER: _ClassVar[int]
    ENCODED_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    FRAME_WIDTH_FIELD_NUMBER: _ClassVar[int]
    FRAME_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    DETECTIONS_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    TRUTHS_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    frame_id: int
    capture_time: _timestamp_pb2.Timestamp
    encoded: EncodedImage
    raw: RawImage
    frame_width: int
    frame_height: int
    detections: _containers.RepeatedCompositeFieldContainer[Detection]
    intrinsics: CameraIntrinsics
    truths: _containers.RepeatedCompositeFieldContainer[TruthReport]
    def __init__(self, camera_id: _Optional[str] = ..., frame_id: _Optional[int] = ..., capture_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., encoded: _Optional[_Union[EncodedImage, _Mapping]] = ..., raw: _Optional[_Union[RawImage, _Mapping]] = ..., frame_width: _Optional[int] = ..., frame_height: _Optional[int] = ..., detections: _Optional[_Iterable[_Union[Detection, _Mapping]]] = ..., intrinsics: _Optional[_Union[CameraIntrinsics, _Mapping]] = ..., truths: _Optional[_Iterable[_Union[TruthReport, _Mapping]]] = ...) -> None: ...

class RangeEstimate(_message.Message):
    __slots__ = ("detection_id", "track_id", "status", "status_message", "range_m", "range_ft", "range_variance_m2", "filtered_range_m", "filtered_range_variance_m2", "filtered_range_rate_mps", "track_update", "track_message", "span_m_used", "span_source", "span_message", "span_spread_used", "class_ratio_used", "calibration_factor")
    DETECTION_ID_FIELD_NUMBER: _ClassVar[int]
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    STATUS_MESSAGE_FIELD_NUMBER: _ClassVar[int]
    RANGE_M_FIELD_NUMBER: _ClassVar[int]
    RANGE_FT_FIELD_NUMBER: _ClassVar[int]
    RANGE_VARIANCE_M2_FIELD_NUMBER: _ClassVar[int]
    FILTERED_RANGE_M_FIELD_NUMBER: _ClassVar[int]
    FILTERED_RANGE_VARIANCE_M2_FIELD_NUMBER: _ClassVar[int]
    FILTERED_RANGE_RATE_MPS_FIELD_NUMBER: _ClassVar[int]
    TRACK_UPDATE_FIELD_NUMBER: _ClassVar[int]
    TRACK_MESSAGE_FIELD_NUMBER: _ClassVar[int]
    SPAN_M_USED_FIELD_NUMBER: _ClassVar[int]
    SPAN_SOURCE_FIELD_NUMBER: _ClassVar[int]
    SPAN_MESSAGE_FIELD_NUMBER: _ClassVar[int]
    SPAN_SPREAD_USED_FIELD_NUMBER: _ClassVar[int]
    CLASS_RATIO_USED_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_FACTOR_FIELD_NUMBER: _ClassVar[int]
    detection_id: str
    track_id: str
    status: DetectionStatus
    status_message: str
    range_m: float
    range_ft: float
    range_variance_m2: float
    filtered_range_m: float
    filtered_range_variance_m2: float
    filtered_range_rate_mps: float
    track_update: TrackUpdate
    track_message: str
    span_m_used: float
    span_source: SpanSource
    span_message: str
    span_spread_used: float
    class_ratio_used: float
    calibration_factor: float
    def __init__(self, detection_id: _Optional[str] = ..., track_id: _Optional[str] = ..., status: _Optional[_Union[DetectionStatus, str]] = ..., status_message: _Optional[str] = ..., range_m: _Optional[float] = ..., range_ft: _Optional[float] = ..., range_variance_m2: _Optional[float] = ..., filtered_range_m: _Optional[float] = ..., filtered_range_variance_m2: _Optional[float] = ..., filtered_range_rate_mps: _Optional[float] = ..., track_update: _Optional[_Union[TrackUpdate, str]] = ..., track_message: _Optional[str] = ..., span_m_used: _Optional[float] = ..., span_source: _Optional[_Union[SpanSource, str]] = ..., span_message: _Optional[str] = ..., span_spread_used: _Optional[float] = ..., class_ratio_used: _Optional[float] = ..., calibration_factor: _Optional[float] = ...) -> None: ...

class Timings(_message.Message):
    __slots__ = ("decode_us", "preprocess_us", "queue_us", "inference_us", "total_us")
    DECODE_US_FIELD_NUMBER: _ClassVar[int]
    PREPROCESS_US_FIELD_NUMBER: _ClassVar[int]
    QUEUE_US_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_US_FIELD_NUMBER: _ClassVar[int]
    TOTAL_US_FIELD_NUMBER: _ClassVar[int]
    decode_us: int
    preprocess_us: int
    queue_us: int
    inference_us: int
    total_us: int
    def __init__(self, decode_us: _Optional[int] = ..., preprocess_us: _Optional[int] = ..., queue_us: _Optional[int] = ..., inference_us: _Optional[int] = ..., total_us: _Optional[int] = ...) -> None: ...

class RequestError(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class EstimateResponse(_message.Message):
    __slots__ = ("camera_id", "frame_id", "capture_time", "estimates", "model_name", "model_version", "timings", "error", "truth_acks")
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    CAPTURE_TIME_FIELD_NUMBER: _ClassVar[int]
    ESTIMATES_FIELD_NUMBER: _ClassVar[int]
    MODEL_NAME_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    TRUTH_ACKS_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    frame_id: int
    capture_time: _timestamp_pb2.Timestamp
    estimates: _containers.RepeatedCompositeFieldContainer[RangeEstimate]
    model_name: str
    model_version: str
    timings: Timings
    error: RequestError
    truth_acks: _containers.RepeatedCompositeFieldContainer[TruthAck]
    def __init__(self, camera_id: _Optional[str] = ..., frame_id: _Optional[int] = ..., capture_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., estimates: _Optional[_Iterable[_Union[RangeEstimate, _Mapping]]] = ..., model_name: _Optional[str] = ..., model_version: _Optional[str] = ..., timings: _Optional[_Union[Timings, _Mapping]] = ..., error: _Optional[_Union[RequestError, _Mapping]] = ..., truth_acks: _Optional[_Iterable[_Union[TruthAck, _Mapping]]] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "architecture", "input_size", "box_features", "box_feature_dim", "output_unit", "has_uncertainty", "execution_provider", "max_batch_size", "training_summary", "needs_focal_length", "camera_ids", "accepts_span", "model_prior_span_m", "prior_span_m", "classes", "prior_span_spread", "calibrations")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    ARCHITECTURE_FIELD_NUMBER: _ClassVar[int]
    INPUT_SIZE_FIELD_NUMBER: _ClassVar[int]
    BOX_FEATURES_FIELD_NUMBER: _ClassVar[int]
    BOX_FEATURE_DIM_FIELD_NUMBER: _ClassVar[int]
    OUTPUT_UNIT_FIELD_NUMBER: _ClassVar[int]
    HAS_UNCERTAINTY_FIELD_NUMBER: _ClassVar[int]
    EXECUTION_PROVIDER_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    TRAINING_SUMMARY_FIELD_NUMBER: _ClassVar[int]
    NEEDS_FOCAL_LENGTH_FIELD_NUMBER: _ClassVar[int]
    CAMERA_IDS_FIELD_NUMBER: _ClassVar[int]
    ACCEPTS_SPAN_FIELD_NUMBER: _ClassVar[int]
    MODEL_PRIOR_SPAN_M_FIELD_NUMBER: _ClassVar[int]
    PRIOR_SPAN_M_FIELD_NUMBER: _ClassVar[int]
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    PRIOR_SPAN_SPREAD_FIELD_NUMBER: _ClassVar[int]
    CALIBRATIONS_FIELD_NUMBER: _ClassVar[int]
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
    camera_ids: _containers.RepeatedScalarFieldContainer[str]
    accepts_span: bool
    model_prior_span_m: float
    prior_span_m: float
    classes: _containers.RepeatedCompositeFieldContainer[ClassSpan]
    prior_span_spread: float
    calibrations: _containers.RepeatedCompositeFieldContainer[CameraCalibration]
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., architecture: _Optional[str] = ..., input_size: _Optional[int] = ..., box_features: _Optional[str] = ..., box_feature_dim: _Optional[int] = ..., output_unit: _Optional[str] = ..., has_uncertainty: _Optional[bool] = ..., execution_provider: _Optional[str] = ..., max_batch_size: _Optional[int] = ..., training_summary: _Optional[str] = ..., needs_focal_length: _Optional[bool] = ..., camera_ids: _Optional[_Iterable[str]] = ..., accepts_span: _Optional[bool] = ..., model_prior_span_m: _Optional[float] = ..., prior_span_m: _Optional[float] = ..., classes: _Optional[_Iterable[_Union[ClassSpan, _Mapping]]] = ..., prior_span_spread: _Optional[float] = ..., calibrations: _Optional[_Iterable[_Union[CameraCalibration, _Mapping]]] = ...) -> None: ...

class TruthReport(_message.Message):
    __slots__ = ("camera_id", "frame_id", "detection_id", "range_m", "range_sigma_m", "source", "track_id", "capture_time")
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    DETECTION_ID_FIELD_NUMBER: _ClassVar[int]
    RANGE_M_FIELD_NUMBER: _ClassVar[int]
    RANGE_SIGMA_M_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    TRACK_ID_FIELD_NUMBER: _ClassVar[int]
    CAPTURE_TIME_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    frame_id: int
    detection_id: str
    range_m: float
    range_sigma_m: float
    source: str
    track_id: str
    capture_time: _timestamp_pb2.Timestamp
    def __init__(self, camera_id: _Optional[str] = ..., frame_id: _Optional[int] = ..., detection_id: _Optional[str] = ..., range_m: _Optional[float] = ..., range_sigma_m: _Optional[float] = ..., source: _Optional[str] = ..., track_id: _Optional[str] = ..., capture_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ...) -> None: ...

class TruthAck(_message.Message):
    __slots__ = ("status", "message", "log_ratio", "calibration")
    STATUS_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    LOG_RATIO_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_FIELD_NUMBER: _ClassVar[int]
    status: TruthStatus
    message: str
    log_ratio: float
    calibration: CameraCalibration
    def __init__(self, status: _Optional[_Union[TruthStatus, str]] = ..., message: _Optional[str] = ..., log_ratio: _Optional[float] = ..., calibration: _Optional[_Union[CameraCalibration, _Mapping]] = ...) -> None: ...

class ResetCalibrationRequest(_message.Message):
    __slots__ = ("camera_id",)
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    def __init__(self, camera_id: _Optional[str] = ...) -> None: ...

class CameraCalibration(_message.Message):
    __slots__ = ("camera_id", "reports", "factor", "log_sigma", "applied")
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    REPORTS_FIELD_NUMBER: _ClassVar[int]
    FACTOR_FIELD_NUMBER: _ClassVar[int]
    LOG_SIGMA_FIELD_NUMBER: _ClassVar[int]
    APPLIED_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    reports: int
    factor: float
    log_sigma: float
    applied: bool
    def __init__(self, camera_id: _Optional[str] = ..., reports: _Optional[int] = ..., factor: _Optional[float] = ..., log_sigma: _Optional[float] = ..., applied: _Optional[bool] = ...) -> None: ...

class ClassSpan(_message.Message):
    __slots__ = ("class_id", "name", "span_m", "span_spread", "class_ratio")
    CLASS_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    SPAN_M_FIELD_NUMBER: _ClassVar[int]
    SPAN_SPREAD_FIELD_NUMBER: _ClassVar[int]
    CLASS_RATIO_FIELD_NUMBER: _ClassVar[int]
    class_id: int
    name: str
    span_m: float
    span_spread: float
    class_ratio: float
    def __init__(self, class_id: _Optional[int] = ..., name: _Optional[str] = ..., span_m: _Optional[float] = ..., span_spread: _Optional[float] = ..., class_ratio: _Optional[float] = ...) -> None: ...
