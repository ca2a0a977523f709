from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Hand(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HAND_UNSPECIFIED: _ClassVar[Hand]
    HAND_RIGHT: _ClassVar[Hand]
    HAND_LEFT: _ClassVar[Hand]

class ImuStatusBit(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    IMU_STATUS_OK: _ClassVar[ImuStatusBit]
    IMU_STATUS_STALE: _ClassVar[ImuStatusBit]
    IMU_STATUS_MISSING: _ClassVar[ImuStatusBit]
    IMU_STATUS_INTERPOLATED: _ClassVar[ImuStatusBit]
HAND_UNSPECIFIED: Hand
HAND_RIGHT: Hand
HAND_LEFT: Hand
IMU_STATUS_OK: ImuStatusBit
IMU_STATUS_STALE: ImuStatusBit
IMU_STATUS_MISSING: ImuStatusBit
IMU_STATUS_INTERPOLATED: ImuStatusBit

class Quaternion(_message.Message):
    __slots__ = ("w", "x", "y", "z")
    W_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    w: float
    x: float
    y: float
    z: float
    def __init__(self, w: _Optional[float] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Vector3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class ImuState(_message.Message):
    __slots__ = ("imu", "status", "fresh", "age_ns", "device_time_ns", "host_time_ns", "seq", "quat", "acc", "gyro", "mag")
    IMU_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    FRESH_FIELD_NUMBER: _ClassVar[int]
    AGE_NS_FIELD_NUMBER: _ClassVar[int]
    DEVICE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    HOST_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    QUAT_FIELD_NUMBER: _ClassVar[int]
    ACC_FIELD_NUMBER: _ClassVar[int]
    GYRO_FIELD_NUMBER: _ClassVar[int]
    MAG_FIELD_NUMBER: _ClassVar[int]
    imu: int
    status: int
    fresh: bool
    age_ns: int
    device_time_ns: int
    host_time_ns: int
    seq: int
    quat: Quaternion
    acc: Vector3
    gyro: Vector3
    mag: Vector3
    def __init__(self, imu: _Optional[int] = ..., status: _Optional[int] = ..., fresh: _Optional[bool] = ..., age_ns: _Optional[int] = ..., device_time_ns: _Optional[int] = ..., host_time_ns: _Optional[int] = ..., seq: _Optional[int] = ..., quat: _Optional[_Union[Quaternion, _Mapping]] = ..., acc: _Optional[_Union[Vector3, _Mapping]] = ..., gyro: _Optional[_Union[Vector3, _Mapping]] = ..., mag: _Optional[_Union[Vector3, _Mapping]] = ...) -> None: ...

class PackedImus(_message.Message):
    __slots__ = ("imu", "status", "fresh", "age_ns", "device_time_ns", "host_time_ns", "seq", "quat", "acc", "gyro", "mag")
    IMU_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    FRESH_FIELD_NUMBER: _ClassVar[int]
    AGE_NS_FIELD_NUMBER: _ClassVar[int]
    DEVICE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    HOST_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    QUAT_FIELD_NUMBER: _ClassVar[int]
    ACC_FIELD_NUMBER: _ClassVar[int]
    GYRO_FIELD_NUMBER: _ClassVar[int]
    MAG_FIELD_NUMBER: _ClassVar[int]
    imu: _containers.RepeatedScalarFieldContainer[int]
    status: _containers.RepeatedScalarFieldContainer[int]
    fresh: _containers.RepeatedScalarFieldContainer[bool]
    age_ns: _containers.RepeatedScalarFieldContainer[int]
    device_time_ns: _containers.RepeatedScalarFieldContainer[int]
    host_time_ns: _containers.RepeatedScalarFieldContainer[int]
    seq: _containers.RepeatedScalarFieldContainer[int]
    quat: _containers.RepeatedScalarFieldContainer[float]
    acc: _containers.RepeatedScalarFieldContainer[float]
    gyro: _containers.RepeatedScalarFieldContainer[float]
    mag: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, imu: _Optional[_Iterable[int]] = ..., status: _Optional[_Iterable[int]] = ..., fresh: _Optional[_Iterable[bool]] = ..., age_ns: _Optional[_Iterable[int]] = ..., device_time_ns: _Optional[_Iterable[int]] = ..., host_time_ns: _Optional[_Iterable[int]] = ..., seq: _Optional[_Iterable[int]] = ..., quat: _Optional[_Iterable[float]] = ..., acc: _Optional[_Iterable[float]] = ..., gyro: _Optional[_Iterable[float]] = ..., mag: _Optional[_Iterable[float]] = ...) -> None: ...

class GloveFrame(_message.Message):
    __slots__ = ("seq", "frame_time_ns", "clock_offset_ns", "imus", "packed")
    SEQ_FIELD_NUMBER: _ClassVar[int]
    FRAME_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    CLOCK_OFFSET_NS_FIELD_NUMBER: _ClassVar[int]
    IMUS_FIELD_NUMBER: _ClassVar[int]
    PACKED_FIELD_NUMBER: _ClassVar[int]
    seq: int
    frame_time_ns: int
    clock_offset_ns: int
    imus: _containers.RepeatedCompositeFieldContainer[ImuState]
    packed: PackedImus
    def __init__(self, seq: _Optional[int] = ..., frame_time_ns: _Optional[int] = ..., clock_offset_ns: _Optional[int] = ..., imus: _Optional[_Iterable[_Union[ImuState, _Mapping]]] = ..., packed: _Optional[_Union[PackedImus, _Mapping]] = ...) -> None: ...

class StreamRequest(_message.Message):
    __slots__ = ("max_batch", "packed")
    MAX_BATCH_FIELD_NUMBER: _ClassVar[int]
    PACKED_FIELD_NUMBER: _ClassVar[int]
    max_batch: int
    packed: bool
    def __init__(self, max_batch: _Optional[int] = ..., packed: _Optional[bool] = ...) -> None: ...

class StreamCredit(_message.Message):
    __slots__ = ("frames", "max_batch", "packed")
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_FIELD_NUMBER: _ClassVar[int]
    PACKED_FIELD_NUMBER: _ClassVar[int]
    frames: int
    max_batch: int
    packed: bool
    def __init__(self, frames: _Optional[int] = ..., max_batch: _Optional[int] = ..., packed: _Optional[bool] = ...) -> None: ...

class FrameBatch(_message.Message):
    __slots__ = ("frames", "session_id", "dropped_frames", "send_time_ns", "glove_id", "hand")
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FRAMES_FIELD_NUMBER: _ClassVar[int]
    SEND_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    GLOVE_ID_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    frames: _containers.RepeatedCompositeFieldContainer[GloveFrame]
    session_id: int
    dropped_frames: int
    send_time_ns: int
    glove_id: str
    hand: Hand
    def __init__(self, frames: _Optional[_Iterable[_Union[GloveFrame, _Mapping]]] = ..., session_id: _Optional[int] = ..., dropped_frames: _Optional[int] = ..., send_time_ns: _Optional[int] = ..., glove_id: _Optional[str] = ..., hand: _Optional[_Union[Hand, str]] = ...) -> None: ...

class InfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ImuPort(_message.Message):
    __slots__ = ("imu", "port", "baud")
    IMU_FIELD_NUMBER: _ClassVar[int]
    PORT_FIELD_NUMBER: _ClassVar[int]
    BAUD_FIELD_NUMBER: _ClassVar[int]
    imu: int
    port: str
    baud: int
    def __init__(self, imu: _Optional[int] = ..., port: _Optional[str] = ..., baud: _Optional[int] = ...) -> None: ...

class InfoResponse(_message.Message):
    __slots__ = ("glove_id", "hand", "rate_hz", "mode", "imu_map", "setup_state", "session_id", "streaming", "server_version", "source", "clients")
    GLOVE_ID_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    IMU_MAP_FIELD_NUMBER: _ClassVar[int]
    SETUP_STATE_FIELD_NUMBER: _ClassVar[int]
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    STREAMING_FIELD_NUMBER: _ClassVar[int]
    SERVER_VERSION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    CLIENTS_FIELD_NUMBER: _ClassVar[int]
    glove_id: str
    hand: Hand
    rate_hz: int
    mode: str
    imu_map: _containers.RepeatedCompositeFieldContainer[ImuPort]
    setup_state: str
    session_id: int
    streaming: bool
    server_version: str
    source: str
    clients: int
    def __init__(self, glove_id: _Optional[str] = ..., hand: _Optional[_Union[Hand, str]] = ..., rate_hz: _Optional[int] = ..., mode: _Optional[str] = ..., imu_map: _Optional[_Iterable[_Union[ImuPort, _Mapping]]] = ..., setup_state: _Optional[str] = ..., session_id: _Optional[int] = ..., streaming: _Optional[bool] = ..., server_version: _Optional[str] = ..., source: _Optional[str] = ..., clients: _Optional[int] = ...) -> None: ...

class HealthRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ImuHealth(_message.Message):
    __slots__ = ("imu", "port", "rate_hz", "frames", "crc_errors", "bytes_skipped", "gaps", "last_seen_ns", "connected", "reconnects", "last_error")
    IMU_FIELD_NUMBER: _ClassVar[int]
    PORT_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    CRC_ERRORS_FIELD_NUMBER: _ClassVar[int]
    BYTES_SKIPPED_FIELD_NUMBER: _ClassVar[int]
    GAPS_FIELD_NUMBER: _ClassVar[int]
    LAST_SEEN_NS_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    RECONNECTS_FIELD_NUMBER: _ClassVar[int]
    LAST_ERROR_FIELD_NUMBER: _ClassVar[int]
    imu: int
    port: str
    rate_hz: float
    frames: int
    crc_errors: int
    bytes_skipped: int
    gaps: int
    last_seen_ns: int
    connected: bool
    reconnects: int
    last_error: str
    def __init__(self, imu: _Optional[int] = ..., port: _Optional[str] = ..., rate_hz: _Optional[float] = ..., frames: _Optional[int] = ..., crc_errors: _Optional[int] = ..., bytes_skipped: _Optional[int] = ..., gaps: _Optional[int] = ..., last_seen_ns: _Optional[int] = ..., connected: _Optional[bool] = ..., reconnects: _Optional[int] = ..., last_error: _Optional[str] = ...) -> None: ...

class HealthResponse(_message.Message):
    __slots__ = ("imus", "server_time_ns", "frames_published")
    IMUS_FIELD_NUMBER: _ClassVar[int]
    SERVER_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    FRAMES_PUBLISHED_FIELD_NUMBER: _ClassVar[int]
    imus: _containers.RepeatedCompositeFieldContainer[ImuHealth]
    server_time_ns: int
    frames_published: int
    def __init__(self, imus: _Optional[_Iterable[_Union[ImuHealth, _Mapping]]] = ..., server_time_ns: _Optional[int] = ..., frames_published: _Optional[int] = ...) -> None: ...

class StartRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class StopRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class StreamingState(_message.Message):
    __slots__ = ("streaming",)
    STREAMING_FIELD_NUMBER: _ClassVar[int]
    streaming: bool
    def __init__(self, streaming: _Optional[bool] = ...) -> None: ...

class ImuSetupRequest(_message.Message):
    __slots__ = ("imus", "rate_hz", "baud", "mode")
    IMUS_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    BAUD_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    imus: _containers.RepeatedScalarFieldContainer[int]
    rate_hz: int
    baud: int
    mode: str
    def __init__(self, imus: _Optional[_Iterable[int]] = ..., rate_hz: _Optional[int] = ..., baud: _Optional[int] = ..., mode: _Optional[str] = ...) -> None: ...

class AtExchange(_message.Message):
    __slots__ = ("command", "replies")
    COMMAND_FIELD_NUMBER: _ClassVar[int]
    REPLIES_FIELD_NUMBER: _ClassVar[int]
    command: str
    replies: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, command: _Optional[str] = ..., replies: _Optional[_Iterable[str]] = ...) -> None: ...

class ImuSetupResult(_message.Message):
    __slots__ = ("imu", "port", "ok", "message", "exchanges", "baud")
    IMU_FIELD_NUMBER: _ClassVar[int]
    PORT_FIELD_NUMBER: _ClassVar[int]
    OK_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    EXCHANGES_FIELD_NUMBER: _ClassVar[int]
    BAUD_FIELD_NUMBER: _ClassVar[int]
    imu: int
    port: str
    ok: bool
    message: str
    exchanges: _containers.RepeatedCompositeFieldContainer[AtExchange]
    baud: int
    def __init__(self, imu: _Optional[int] = ..., port: _Optional[str] = ..., ok: _Optional[bool] = ..., message: _Optional[str] = ..., exchanges: _Optional[_Iterable[_Union[AtExchange, _Mapping]]] = ..., baud: _Optional[int] = ...) -> None: ...

class ImuSetupResponse(_message.Message):
    __slots__ = ("results", "rate_hz", "mode", "paused_ns")
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    PAUSED_NS_FIELD_NUMBER: _ClassVar[int]
    results: _containers.RepeatedCompositeFieldContainer[ImuSetupResult]
    rate_hz: int
    mode: str
    paused_ns: int
    def __init__(self, results: _Optional[_Iterable[_Union[ImuSetupResult, _Mapping]]] = ..., rate_hz: _Optional[int] = ..., mode: _Optional[str] = ..., paused_ns: _Optional[int] = ...) -> None: ...

class ClockRequest(_message.Message):
    __slots__ = ("client_send_ns",)
    CLIENT_SEND_NS_FIELD_NUMBER: _ClassVar[int]
    client_send_ns: int
    def __init__(self, client_send_ns: _Optional[int] = ...) -> None: ...

class ClockResponse(_message.Message):
    __slots__ = ("client_send_ns", "server_receive_ns", "server_transmit_ns")
    CLIENT_SEND_NS_FIELD_NUMBER: _ClassVar[int]
    SERVER_RECEIVE_NS_FIELD_NUMBER: _ClassVar[int]
    SERVER_TRANSMIT_NS_FIELD_NUMBER: _ClassVar[int]
    client_send_ns: int
    server_receive_ns: int
    server_transmit_ns: int
    def __init__(self, client_send_ns: _Optional[int] = ..., server_receive_ns: _Optional[int] = ..., server_transmit_ns: _Optional[int] = ...) -> None: ...
