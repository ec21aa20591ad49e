"""Message definitions as rosbag2 stores them: the MCAP schema text and the RIHS01 type hash.

The schema of a type is its installed .msg text, then for each nested type (depth first,
sorted, each once) a line of 80 '=', ``MSG: pkg/Type`` and that type's .msg text: rosbag2's
MCAP plugin writes exactly this, so ``ros2 bag`` and Foxglove read our files, and rosbags
(mkm_ros.logging.decode) builds its deserialisers from the same text.
"""
import json
import os
import re
import sys

from mkm_ros.errors import InputError

DELIMITER = '=' * 80
PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                        'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
_TYPE_RE = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)$')
_FIELD_RE = re.compile(r'^\s*([A-Za-z0-9_/]+)(?:\[[^\]]*\])?\s+')


def split_type(type_name: str) -> tuple[str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> ('pkg', 'Type'); InputError otherwise."""
    match = _TYPE_RE.match(type_name)
    if not match:
        raise InputError(f"message type '{type_name}': expected 'pkg/msg/Type'")
    return match.group(1), match.group(2)


def share_directory(package: str) -> str:
    """The package's share directory from the ament index, else ``sys.prefix/share/package``.

    The PyPI ROS wheels install share/ into the venv without setting AMENT_PREFIX_PATH.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except (ImportError, LookupError, OSError):
        path = os.path.join(sys.prefix, 'share', package)
        if os.path.isdir(path):
            return path
    raise InputError(f"package '{package}': not found in AMENT_PREFIX_PATH nor in "
                     f"{sys.prefix}/share, cannot read its message definitions")


def _msg_file(package: str, name: str, ext: str) -> str:
    return os.path.join(share_directory(package), 'msg', name + ext)


def _msg_text(package: str, name: str) -> str:
    path = _msg_file(package, name, '.msg')
    try:
        with open(path, encoding='utf-8') as f:
            return f.read()
    except OSError as err:
        raise InputError(f'{path}: cannot read message definition ({err.strerror})') from err


def msg_dependencies(text: str, package: str) -> list[str]:
    """Nested types used by the fields of a .msg text, as sorted 'pkg/Type' names."""
    deps = set()
    for line in text.splitlines():
        match = _FIELD_RE.match(line.split('#', 1)[0])
        if not match or match.group(1) in PRIMITIVES:
            continue
        field_type = match.group(1)
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """The full ros2msg text of a type as rosbag2 stores it as the MCAP schema data."""
    seen = set()

    def with_dependencies(package, name):
        text = _msg_text(package, name)
        for dep in msg_dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                text += f'\n{DELIMITER}\nMSG: {dep}\n' + with_dependencies(*split_type(dep))
        return text

    return with_dependencies(*split_type(type_name))


def type_hash(type_name: str) -> str:
    """RIHS01 type description hash of a type, from its generated .json ('' if absent)."""
    package, name = split_type(type_name)
    full_name = f'{package}/msg/{name}'
    try:
        with open(_msg_file(package, name, '.json'), encoding='utf-8') as f:
            hashes = json.load(f).get('type_hashes', [])
    except (OSError, ValueError):
        return ''
    return next((h['hash_string'] for h in hashes if h.get('type_name') == full_name), '')
