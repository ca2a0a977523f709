from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Empty(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class IMUSetFIFOStatusRequest(_message.Message):
    __slots__ = ("status",)
    STATUS_FIELD_NUMBER: _ClassVar[int]
    status: bool
    def __init__(self, status: _Optional[bool] = ...) -> None: ...

class IMUStatusResponse(_message.Message):
    __slots__ = ("status", "err")
    STATUS_FIELD_NUMBER: _ClassVar[int]
    ERR_FIELD_NUMBER: _ClassVar[int]
    status: bool
    err: str
    def __init__(self, status: _Optional[bool] = ..., err: _Optional[str] = ...) -> None: ...

class IMUPacketRequest(_message.Message):
    __slots__ = ("timestamp",)
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    timestamp: int
    def __init__(self, timestamp: _Optional[int] = ...) -> None: ...

class IMUPacketResponseRaw(_message.Message):
    __slots__ = ("id", "accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z", "mag_x", "mag_y", "mag_z", "quat_w", "quat_x", "quat_y", "quat_z", "roll", "pitch", "yaw", "pressure", "sys_ticks", "timestamp", "seq", "valid")
    ID_FIELD_NUMBER: _ClassVar[int]
    ACCEL_X_FIELD_NUMBER: _ClassVar[int]
    ACCEL_Y_FIELD_NUMBER: _ClassVar[int]
    ACCEL_Z_FIELD_NUMBER: _ClassVar[int]
    GYRO_X_FIELD_NUMBER: _ClassVar[int]
    GYRO_Y_FIELD_NUMBER: _ClassVar[int]
    GYRO_Z_FIELD_NUMBER: _ClassVar[int]
    MAG_X_FIELD_NUMBER: _ClassVar[int]
    MAG_Y_FIELD_NUMBER: _ClassVar[int]
    MAG_Z_FIELD_NUMBER: _ClassVar[int]
    QUAT_W_FIELD_NUMBER: _ClassVar[int]
    QUAT_X_FIELD_NUMBER: _ClassVar[int]
    QUAT_Y_FIELD_NUMBER: _ClassVar[int]
    QUAT_Z_FIELD_NUMBER: _ClassVar[int]
    ROLL_FIELD_NUMBER: _ClassVar[int]
    PITCH_FIELD_NUMBER: _ClassVar[int]
    YAW_FIELD_NUMBER: _ClassVar[int]
    PRESSURE_FIELD_NUMBER: _ClassVar[int]
    SYS_TICKS_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    VALID_FIELD_NUMBER: _ClassVar[int]
    id: str
    accel_x: float
    accel_y: float
    accel_z: float
    gyro_x: float
    gyro_y: float
    gyro_z: float
    mag_x: float
    mag_y: float
    mag_z: float
    quat_w: float
    quat_x: float
    quat_y: float
    quat_z: float
    roll: float
    pitch: float
    yaw: float
    pressure: float
    sys_ticks: int
    timestamp: int
    seq: int
    valid: bool
    def __init__(self, id: _Optional[str] = ..., accel_x: _Optional[float] = ..., accel_y: _Optional[float] = ..., accel_z: _Optional[float] = ..., gyro_x: _Optional[float] = ..., gyro_y: _Optional[float] = ..., gyro_z: _Optional[float] = ..., mag_x: _Optional[float] = ..., mag_y: _Optional[float] = ..., mag_z: _Optional[float] = ..., quat_w: _Optional[float] = ..., quat_x: _Optional[float] = ..., quat_y: _Optional[float] = ..., quat_z: _Optional[float] = ..., roll: _Optional[float] = ..., pitch: _Optional[float] = ..., yaw: _Optional[float] = ..., pressure: _Optional[float] = ..., sys_ticks: _Optional[int] = ..., timestamp: _Optional[int] = ..., seq: _Optional[int] = ..., valid: _Optional[bool] = ...) -> None: ...

class IMUPacketArrayResponse(_message.Message):
    __slots__ = ("packets", "sys_ticks", "valid")
    class PacketsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: IMUPacketResponseRaw
        def __init__(self, key: _Optional[str] = ..., value: _Optional[_Union[IMUPacketResponseRaw, _Mapping]] = ...) -> None: ...
    PACKETS_FIELD_NUMBER: _ClassVar[int]
    SYS_TICKS_FIELD_NUMBER: _ClassVar[int]
    VALID_FIELD_NUMBER: _ClassVar[int]
    packets: _containers.MessageMap[str, IMUPacketResponseRaw]
    sys_ticks: int
    valid: bool
    def __init__(self, packets: _Optional[_Mapping[str, IMUPacketResponseRaw]] = ..., sys_ticks: _Optional[int] = ..., valid: _Optional[bool] = ...) -> None: ...

class IMUPacketResponseSynced(_message.Message):
    __slots__ = ("packets", "sys_ticks")
    class PacketsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: IMUPacketResponseRaw
        def __init__(self, key: _Optional[str] = ..., value: _Optional[_Union[IMUPacketResponseRaw, _Mapping]] = ...) -> None: ...
    PACKETS_FIELD_NUMBER: _ClassVar[int]
    SYS_TICKS_FIELD_NUMBER: _ClassVar[int]
    packets: _containers.MessageMap[str, IMUPacketResponseRaw]
    sys_ticks: int
    def __init__(self, packets: _Optional[_Mapping[str, IMUPacketResponseRaw]] = ..., sys_ticks: _Optional[int] = ...) -> None: ...

class IMUPacketArrayStreamResponse(_message.Message):
    __slots__ = ("packets", "valid")
    PACKETS_FIELD_NUMBER: _ClassVar[int]
    VALID_FIELD_NUMBER: _ClassVar[int]
    packets: _containers.RepeatedCompositeFieldContainer[IMUPacketResponseSynced]
    valid: bool
    def __init__(self, packets: _Optional[_Iterable[_Union[IMUPacketResponseSynced, _Mapping]]] = ..., valid: _Optional[bool] = ...) -> None: ...

class IMUInfoResponse(_message.Message):
    __slots__ = ("ids",)
    IDS_FIELD_NUMBER: _ClassVar[int]
    ids: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, ids: _Optional[_Iterable[str]] = ...) -> None: ...
