"""Rescue a recording left unfinalised (killed logger, failed disk): copy what is readable.

``mkm recover IN.mcap OUT.mcap`` is the command front of ``recover``.
"""
import os
import secrets
from contextlib import suppress
from dataclasses import dataclass
from typing import Iterator

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from mkm_ros.errors import InputError
from mkm_ros.logging.reader import one_line, open_regular
from mkm_ros.logging.recorder import McapRecorder
from mkm_ros.logging.rosbag2 import ROSBAG2_METADATA

MCAP_MAGIC = b'\x89MCAP0\r\n'  # the first 8 bytes of every MCAP file (MCAP specification)


@dataclass
class RecoverResult:
    """What recover() copied: messages and metadata records.

    complete: whether the input ended cleanly (True: it had a footer) or was cut (False).
    """

    messages: int
    metadata: int
    complete: bool
    message: str


def _readable_records(f, status: list) -> Iterator:
    """Yield the records of a possibly cut file up to the first unreadable one.

    status gets why it ended.
    """
    records = StreamReader(f, validate_crcs=True).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            status.append('complete')
            return
        except Exception as err:  # a cut or corrupt record of any kind ends the readable part
            status.append(f'stopped at unreadable data: {one_line(err)}')
            return
        yield record


def _check_output(path_in: str, path_out: str):
    """Check that the output is new or a regular file, and not the input itself."""
    try:
        st_out = os.stat(path_out)
    except FileNotFoundError:
        return
    except OSError as err:
        raise InputError(f'{path_out}: cannot write ({err.strerror})') from err
    if not os.path.isfile(path_out):
        raise InputError(f'{path_out}: not a regular file, not replaced')
    if os.path.samestat(st_out, os.stat(path_in)):
        raise InputError(f'{path_out}: is the input file; give a new output name')


def _copy(f, out: McapRecorder, status: list) -> tuple[int, int]:
    """Copy schemas, channels, messages and metadata records; (messages, metadata records)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    n_messages = n_metadata = 0
    for record in _readable_records(f, status):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message) and record.channel_id in channels:
            ch = channels[record.channel_id]
            schema = schemas.get(ch.schema_id)
            if schema is None:
                continue  # rosbag2 files always have schemas; a schemaless channel is foreign
            if not out.has_topic(ch.topic):
                out.copy_topic(ch.topic, schema.name, schema.data, ch.metadata)
            out.write(ch.topic, schema.name, record.data, record.log_time,
                      record.publish_time, record.sequence)
            n_messages += 1
        elif isinstance(record, Metadata) and record.name != ROSBAG2_METADATA:
            out.add_metadata(record.name, record.metadata)
            n_metadata += 1
    return n_messages, n_metadata


def recover(path_in, path_out, *, compression: str = 'zstd') -> RecoverResult:
    """Copy every readable record of a (possibly truncated) MCAP file into a valid one.

    Reads the data section linearly and stops at the first record that is cut or corrupt;
    schemas, channels (with their QoS metadata), messages and metadata records read before it
    are written to ``path_out`` (atomically: a temporary file renamed at the end). Use it on a
    file left by a killed logger. InputError for an unusable input or output.
    """
    path_in, f = open_regular(path_in)
    path_out = os.fspath(path_out)
    folder, name = os.path.split(os.path.abspath(path_out))
    temp = os.path.join(folder, f'.{name}.{secrets.token_hex(4)}.partial')
    status: list[str] = []
    with f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise InputError(f'{path_in}: not an MCAP file (it does not start with the MCAP '
                             'magic bytes): nothing to recover')
        f.seek(0)
        _check_output(path_in, path_out)
        try:
            out = McapRecorder(temp, compression=compression)
        except InputError as err:
            raise InputError(f'{path_out}: cannot write ({err.__cause__.strerror})') from err
        try:
            with out:
                n_messages, n_metadata = _copy(f, out, status)
            os.replace(temp, path_out)
        except OSError as err:
            raise InputError(f'{path_out}: cannot write ({err.strerror})') from err
        finally:
            with suppress(OSError):
                os.unlink(temp)
    return RecoverResult(n_messages, n_metadata, status == ['complete'],
                         f'{path_in}: recovered {n_messages} messages and {n_metadata} metadata '
                         f'records ({status[0] if status else "empty"})')
