"""Record serialized ROS 2 messages into one rosbag2-compatible MCAP file, crash safe.

Layout (what rosbag2's MCAP storage plugin writes, so ``ros2 bag info/play``, Foxglove and
rosbags read our files): header profile ``ros2``; chunked, zstd (or lz4) compressed, with
message and chunk indexes and a summary; one schema per type (``pkg/msg/Type``, ``ros2msg``,
mkm_ros.logging.definitions); one channel per topic (``cdr``, metadata
``offered_qos_profiles`` and ``topic_type_hash``); messages are the CDR bytes as received, log
time = receive time, publish time = the publisher's source time [ns since the Unix epoch]; at
close a ``rosbag2`` metadata record (mkm_ros.logging.rosbag2).

The format is mcap's own ``Writer``; what is added is crash safety, on a DurableFile:
  - SIGKILL: a chunk is ended (compressed and handed to the OS) as soon as its oldest message
    is ``max_delay_s`` old, so a killed recorder loses at most that much; what reached the OS
    is read back by ``mkm recover`` (mkm_ros.logging.recover).
  - Full disk: the recorder keeps enough disk space reserved to write everything it holds plus
    the summary. When the disk fills, it finalises the file at once with what fits (readable
    by every MCAP reader) and raises OSError ENOSPC saying so; only if even that fails does the
    error name the recovery command.
"""
import json
import os
import re
import time
from contextlib import contextmanager, suppress
from dataclasses import dataclass

from mcap.writer import CompressionType, Writer

from mkm_ros import __version__
from mkm_ros.errors import InputError
from mkm_ros.logging.definitions import message_definition, split_type, type_hash
from mkm_ros.logging.durable import NO_SPACE, DurableFile
from mkm_ros.logging.rosbag2 import (MESSAGE_ENCODING, ROSBAG2_METADATA, bag_metadata_yaml,
                                     qos_yaml)

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
DEFAULT_CHUNK_SIZE = 768 * 1024  # bytes of uncompressed records per chunk, as rosbag2/libmcap
RESERVE_MARGIN = 16 * 1024       # bytes beyond the estimate of what finalising writes
_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}


def recover_hint(path: str) -> str:
    """Return the command that rescues an unfinalised recording (OUT: a disk with room)."""
    return f'recover it with: mkm recover {path} OUT.mcap'


@contextmanager
def _named_os_errors(path: str):
    """Give an OSError from writing the file name, so one log line can say which file."""
    try:
        yield
    except OSError as err:
        if err.filename is None:
            raise OSError(err.errno, err.strerror, path) from err
        raise


def _strings(data: dict) -> dict[str, str]:
    """Metadata values must be strings: others are stored as JSON."""
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}


@dataclass
class _Topic:
    type_name: str
    qos: str                       # offered_qos_profiles YAML
    type_hash: str = ''
    schema: bytes | None = None    # schema data; None = build from the .msg files
    channel_id: int | None = None  # set once written to the file
    count: int = 0


class McapRecorder:
    """Writes serialized ROS 2 messages to a new rosbag2-compatible MCAP file.

    ``McapRecorder(path, metadata={name: {key: value}}, chunk_size=bytes, compression=
    'zstd'|'lz4'|'none', max_delay_s=None)`` creates the file (InputError if it exists or
    cannot be created). Topics are declared with ``add_topic`` (type and offered QoS) or
    implicitly by ``write``. ``max_delay_s``: end a chunk once its oldest message is this old
    [s] (checked on each write and by ``flush_if_due``); None = only when full or on
    ``flush``. Write errors raise OSError naming the file (see the module docstring for a
    full disk); after one the recorder is closed. ``close()`` writes the summary and is
    idempotent; the recorder is also a context manager.
    """

    def __init__(self, path, *, metadata: dict[str, dict[str, str]] | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = 'zstd',
                 max_delay_s: float | None = None):
        self.path = os.fspath(path)
        if compression not in _COMPRESSION:
            raise InputError(f"compression '{compression}': expected one of "
                             f"{sorted(_COMPRESSION)}")
        try:
            self._file = DurableFile(self.path)
        except OSError as err:
            raise InputError(f'{self.path}: cannot create MCAP file ({err.strerror})') from err
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._t_min, self._t_max = 2 ** 63, 0
        self._closed = False
        self.max_delay_s = max_delay_s
        self._pending = [0, 0, None, 0]  # bytes, messages, monotonic time of the oldest, chunks
        self._fixed = 4096  # summary bytes that do not grow with chunks (schemas, channels..)
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression])
        try:
            with _named_os_errors(self.path):
                self._writer.start(profile=PROFILE, library=f'mkm_ros {__version__}')
                self._file.reserve(self._need(0))
            for name, data in (metadata or {}).items():
                self.add_metadata(name, data)
        except BaseException:
            self._closed = True
            self._file.close()
            with suppress(OSError):  # ours (O_EXCL) and holding nothing worth keeping
                os.unlink(self.path)
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def closed(self) -> bool:
        return self._closed

    def has_topic(self, topic: str) -> bool:
        return topic in self._topics

    def add_topic(self, topic: str, type_name: str, offered_qos=None):
        """Declare a topic's type and the QoS profiles its publishers offer.

        offered_qos: rclpy QoSProfile objects or dicts; the channel is written with the
        topic's first message.
        """
        split_type(type_name)
        known = self._topics.get(topic)
        if known is not None and known.channel_id is not None:
            return
        self._topics[topic] = _Topic(type_name, qos_yaml(offered_qos), type_hash(type_name))

    def copy_topic(self, topic: str, type_name: str, schema: bytes, channel_metadata: dict):
        """Declare a topic with schema data and channel metadata copied from another file."""
        self._topics[topic] = _Topic(type_name, channel_metadata.get('offered_qos_profiles', ''),
                                     channel_metadata.get('topic_type_hash', ''), schema)

    # -- reserve bookkeeping -------------------------------------------------------------------

    def _need(self, extra: int) -> int:
        """Return the reserve [bytes] needed before accepting a record of ``extra`` bytes.

        That is what writing the data held, that record and the summary can take.
        """
        nbytes, nmsgs = self._pending[0] + extra, self._pending[1] + 1
        channels = len(self._topics)
        chunk = nbytes + nbytes // 128 + 1024 + 16 * nmsgs + 16 * channels  # zstd/lz4 bound
        summary = self._fixed + (self._file.chunks + 1) * (100 + 10 * channels)
        return chunk + summary + RESERVE_MARGIN

    def _ensure_reserve(self, extra: int) -> bool:
        """Grow the reserve for a record of ``extra`` bytes; False if the disk is full."""
        need = self._need(extra)
        if need <= self._file.reserved:
            return True
        try:
            self._file.reserve(need + max(64 * 1024, need // 4))
        except OSError as err:
            if err.errno in NO_SPACE:
                self._file.disk_full = err
                return False
            raise
        return True

    def _account(self, nbytes: int):
        """Track the bytes held in the current chunk.

        A record of nbytes was added to it, or (a chunk was written since) it is empty.
        """
        if self._file.chunks != self._pending[3]:
            self._pending = [0, 0, None, self._file.chunks]
        elif nbytes:
            self._pending[0] += nbytes
            self._pending[1] += 1
            if self._pending[2] is None:
                self._pending[2] = time.monotonic()

    def _channel(self, topic: str, type_name: str) -> int:
        info = self._topics.get(topic)
        if info is None:
            self.add_topic(topic, type_name)
            info = self._topics[topic]
        if info.channel_id is not None:
            return info.channel_id
        if info.type_name not in self._schemas:
            data = info.schema if info.schema is not None else \
                message_definition(info.type_name).encode()
            self._schemas[info.type_name] = self._writer.register_schema(
                info.type_name, SCHEMA_ENCODING, data)
            self._fixed += 2 * (len(data) + len(info.type_name)) + 128  # chunk copy + summary
        info.channel_id = self._writer.register_channel(
            topic, MESSAGE_ENCODING, self._schemas[info.type_name],
            {'offered_qos_profiles': info.qos, 'topic_type_hash': info.type_hash})
        # channel record (chunk and summary), its rosbag2 YAML entry, statistics
        self._fixed += 4 * (len(topic) + len(info.qos) + len(info.type_name)) + 1024
        return info.channel_id

    # -- writing ---------------------------------------------------------------------------------

    def _step(self, action, *args):
        """One Writer call; a failure closes the recorder and says what became of the file."""
        try:
            with _named_os_errors(self.path):
                return action(*args)
        except OSError as err:
            self._closed = True
            self._file.close()  # the file ends on a record boundary: recover reads it all
            raise OSError(err.errno, f'{err.strerror}; {self.path} is not finalised, '
                          f'{recover_hint(self.path)}', self.path) from err

    def _finish_full_disk(self):
        """Finalise now with what is held (the disk is full), then raise ENOSPC."""
        err = self._file.disk_full
        self.close()
        raise OSError(err.errno, f'{err.strerror}; finalised {self.path} with the '
                      f'{self.message_count} messages that fit (readable)', self.path)

    def write(self, topic: str, type_name: str, data: bytes, log_time_ns: int,
              publish_time_ns: int, sequence: int = 0):
        """Append one serialized (CDR) message; times in ns since the Unix epoch."""
        if self._closed:
            raise ValueError(f'{self.path}: recorder is closed')
        data = bytes(data)
        channel_id = self._step(self._channel, topic, type_name)
        if not self._ensure_reserve(31 + len(data)):
            self._finish_full_disk()
        self._account(0)
        self._step(self._writer.add_message, channel_id, int(log_time_ns), data,
                   int(publish_time_ns), int(sequence) & 0xFFFFFFFF)
        self._topics[topic].count += 1
        self._t_min, self._t_max = min(self._t_min, log_time_ns), max(self._t_max, log_time_ns)
        self._account(31 + len(data))
        if self._file.disk_full:
            self._finish_full_disk()
        self.flush_if_due()

    def add_metadata(self, name: str, data: dict):
        """Write a metadata record now, after the messages before it.

        Values that are not strings are stored as JSON.
        """
        if self._closed:
            raise ValueError(f'{self.path}: recorder is closed')
        record = _strings(data)
        size = 64 + len(name) + sum(8 + len(k) + len(v) for k, v in record.items())
        self.flush()  # the chunk first: nothing held back while the record is written
        if not self._ensure_reserve(size):
            self._finish_full_disk()
        self._step(self._writer.add_metadata, name, record)
        self._fixed += 64 + 2 * len(name)  # its metadata index in the summary
        if self._file.disk_full:
            self._finish_full_disk()

    def flush(self):
        """End the current chunk and hand it to the OS, so a crash cannot lose it."""
        if not self._closed and self._pending[1]:
            self._step(self._writer.flush)
            self._pending = [0, 0, None, self._file.chunks]
            if self._file.disk_full:
                self._finish_full_disk()

    def flush_if_due(self):
        """flush() if the oldest message held is max_delay_s old or more."""
        oldest = self._pending[2]
        if (self.max_delay_s is not None and oldest is not None
                and time.monotonic() - oldest >= self.max_delay_s):
            self.flush()

    def close(self):
        """Write the rosbag2 record, summary and footer; safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        topics = [{'name': name, 'type': t.type_name, 'qos': t.qos, 'type_hash': t.type_hash,
                   'count': t.count} for name, t in self._topics.items() if t.count]
        bag = bag_metadata_yaml(os.path.basename(self.path), topics, self._t_min, self._t_max)
        self._file.release_reserve()  # the summary goes where the reserve was
        try:
            self._step(self._writer.add_metadata, ROSBAG2_METADATA, {'serialized_metadata': bag})
            self._step(self._writer.finish)
        finally:
            self._file.close()


def timestamp_name(prefix: str, suffix: str = '', directory: str = '.') -> str:
    """Return a new name ``<prefix><YYYYmmdd_HHMMSS>[_suffix][_k].mcap`` in directory."""
    safe = re.sub(r'[^A-Za-z0-9_.-]', '_', suffix)
    base = prefix + time.strftime('%Y%m%d_%H%M%S') + (f'_{safe}' if safe else '')
    name, k = base + '.mcap', 1
    while os.path.exists(os.path.join(directory, name)):
        name, k = f'{base}_{k}.mcap', k + 1
    return os.path.join(directory, name)
