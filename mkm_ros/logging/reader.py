"""Read finished MCAP recordings: topics, raw messages in log-time order, metadata, schemas.

Built on mcap's SeekingReader with chunk CRCs checked. Whatever is wrong with a file (not an
MCAP file, cut by a killed writer, corrupt chunk, bad compression) ends as one InputError line
naming the file; a cut file's line says how to recover it.
"""
import os
import stat
import struct
from typing import Iterator, NamedTuple

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader

from mkm_ros.errors import InputError
from mkm_ros.logging.recorder import recover_hint
from mkm_ros.logging.rosbag2 import parse_qos_yaml

# what mcap, zstandard and lz4 raise on bad bytes (lz4.frame: RuntimeError)
READ_ERRORS = (McapError, zstandard.ZstdError, EOFError, struct.error, ValueError, KeyError,
               IndexError, OverflowError, RuntimeError, MemoryError, OSError)


class RecordedMessage(NamedTuple):
    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class TopicInfo(NamedTuple):
    type_name: str
    message_count: int
    offered_qos_profiles: list[dict]


def one_line(err: BaseException) -> str:
    """Return an exception as one line: its type, then its message without line breaks."""
    text = ' '.join(str(err).split())
    return f'{type(err).__name__}: {text}' if text else type(err).__name__


def open_regular(path) -> 'tuple[str, object]':
    """Open an existing regular file: (path, binary file); InputError otherwise.

    A FIFO or device is refused before it is opened, so reading can never block.
    """
    path = os.fspath(path)
    try:
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):
            raise InputError(f'{path}: not a regular file')
        return path, open(path, 'rb')
    except OSError as err:
        raise InputError(f'{path}: cannot open ({err.strerror})') from err


def _open(path):
    """(path, file, SeekingReader, summary) of a finished MCAP file; InputError otherwise."""
    path, f = open_regular(path)
    try:
        reader = make_reader(f, validate_crcs=True)
        reader.get_header()
    except READ_ERRORS as err:
        f.close()
        raise InputError(f'{path}: not an MCAP file ({one_line(err)})') from err
    try:
        summary = reader.get_summary()
    except READ_ERRORS:
        summary = None
    if summary is None:
        f.close()
        raise InputError(f'{path}: MCAP file has no summary or footer (writer killed?); '
                         f'{recover_hint(path)}')
    return path, f, reader, summary


def read_topics(path) -> dict[str, TopicInfo]:
    """Topics of a finished file: {topic: TopicInfo(type_name, message_count, qos list)}."""
    _, f, _, summary = _open(path)
    f.close()
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    schemas = summary.schemas
    return {ch.topic: TopicInfo(schemas[ch.schema_id].name if ch.schema_id in schemas else '',
                                counts.get(cid, 0),
                                parse_qos_yaml(ch.metadata.get('offered_qos_profiles', '')))
            for cid, ch in summary.channels.items()}


def read_schemas(path) -> dict[str, str]:
    """{type name: ros2msg definition text} of the file's schemas."""
    path, f, _, summary = _open(path)
    f.close()
    try:
        return {s.name: s.data.decode('utf-8') for s in summary.schemas.values()
                if s.encoding == 'ros2msg'}
    except UnicodeDecodeError as err:
        raise InputError(f'{path}: corrupt MCAP schema ({one_line(err)})') from err


def iter_recorded(path, topics=None) -> Iterator[RecordedMessage]:
    """Messages of a finished file in log-time order, with both time stamps."""
    path, f, reader, _ = _open(path)
    with f:
        try:
            for schema, channel, message in reader.iter_messages(
                    topics=list(topics) if topics else None, log_time_order=True):
                yield RecordedMessage(channel.topic, schema.name if schema else '',
                                      message.log_time, message.publish_time, message.data)
        except READ_ERRORS as err:
            raise InputError(f'{path}: corrupt MCAP data ({one_line(err)}); '
                             f'{recover_hint(path)} (copies what is readable)') from err


def read_messages(path, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, type_name 'pkg/msg/Type', log_time_ns, CDR bytes) in log-time order."""
    for m in iter_recorded(path, topics):
        yield m.topic, m.type_name, m.log_time_ns, m.data


def read_metadata(path) -> dict[str, dict[str, str]]:
    """Metadata records {name: {key: value}}; records sharing a name are merged in order."""
    path, f, reader, _ = _open(path)
    out: dict[str, dict[str, str]] = {}
    with f:
        try:
            for record in reader.iter_metadata():
                out.setdefault(record.name, {}).update(record.metadata)
        except READ_ERRORS as err:
            raise InputError(f'{path}: corrupt MCAP metadata ({one_line(err)})') from err
    return out
