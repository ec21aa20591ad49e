"""CDR messages to Python values with rosbags' maintained deserialisers (no ROS graph needed).

Types come from ros2msg definition texts: the schemas of the file being read, or the
installed .msg files (mkm_ros.logging.definitions) for what the logger decodes live. rosbags
returns dataclasses with numpy arrays for numeric sequences.
"""
import struct

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from mkm_ros.logging.definitions import message_definition

STRING = 'std_msgs/msg/String'
JOINT_STATE = 'sensor_msgs/msg/JointState'
CLOCK = 'rosgraph_msgs/msg/Clock'


class Decoder:
    """Deserialises CDR bytes of the types it was given the definitions of.

    ``Decoder({type_name: ros2msg text})``; a type without a definition is looked up in the
    installed packages when first used. ``decode`` raises ValueError for bytes that are not a
    message of that type, or for a type it cannot learn.

    Bytes after the last field are ignored, as Fast DDS's own deserialiser does: Fast CDR
    sizes a message with an empty float64 sequence 8 bytes longer than its fields (rclpy's
    serialize_message of a JointState with an empty velocity shows it), which rosbags'
    ``deserialize_cdr`` refuses as a size mismatch; so its per-type deserialiser is called
    directly, with the same encapsulation check and error mapping.
    """

    def __init__(self, definitions: dict[str, str] | None = None):
        self._store = get_typestore(Stores.EMPTY)
        self._known: dict[str, object] = {}  # type name -> rosbags MsgDef
        for type_name, text in (definitions or {}).items():
            self._learn(type_name, text)

    def _learn(self, type_name: str, text: str | None = None):
        try:
            types = get_types_from_msg(text if text is not None else
                                       message_definition(type_name), type_name)
            self._store.register({k: v for k, v in types.items()
                                  if k not in self._store.fielddefs})
            self._known[type_name] = self._store.get_msgdef(type_name)
        except (TypesysError, KeyError) as err:
            raise ValueError(f"message type '{type_name}': unusable definition ({err})") from err

    def decode(self, type_name: str, data: bytes):
        """Return the message of type ``type_name`` ('pkg/msg/Type') serialized in data."""
        if type_name not in self._known:
            self._learn(type_name)
        msgdef = self._known[type_name]
        raw = memoryview(bytes(data))
        if len(raw) < 4 or bytes(raw[:2]) not in (b'\x00\x00', b'\x00\x01'):
            raise ValueError(f'not a valid {type_name} (not a CDR encapsulation)')
        read = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
        try:
            message, _ = read(raw[4:], 0, msgdef.cls, self._store)
        except (struct.error, ValueError, IndexError, TypeError, OverflowError,
                MemoryError) as err:
            raise ValueError(f'not a valid {type_name} ({type(err).__name__}: {err})') from err
        return message


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def message_stamp_ns(decoder: Decoder, type_name: str, data: bytes) -> int | None:
    """Return the sim time [ns] a JointState (header.stamp) or Clock carries, else None."""
    if type_name == JOINT_STATE:
        return stamp_ns(decoder.decode(type_name, data).header.stamp)
    if type_name == CLOCK:
        return stamp_ns(decoder.decode(type_name, data).clock)
    return None
