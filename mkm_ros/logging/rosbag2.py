"""What rosbag2 keeps beside the messages: offered QoS profiles and the BagMetadata record.

Each channel carries ``offered_qos_profiles`` (rosbag2's version-9 YAML, policy names) and
``topic_type_hash``; at close a ``rosbag2`` metadata record holds ``serialized_metadata``
(BagMetadata YAML, version 9), so ``ros2 bag info`` and ``ros2 bag play`` treat the single
.mcap file as a bag.
"""
import os

import yaml

ROSBAG2_METADATA = 'rosbag2'  # metadata record rosbag2 reads back (BagMetadata YAML)
ROSBAG2_VERSION = 9           # BagMetadata version whose QoS YAML uses policy names
MESSAGE_ENCODING = 'cdr'


def _policy(value) -> str:
    return getattr(value, 'name', str(value)).lower()


def _duration(value) -> dict:
    ns = int(getattr(value, 'nanoseconds', value))
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_dict(qos) -> dict:
    """One rclpy QoSProfile (or an already converted dict) in rosbag2's version-9 form."""
    if isinstance(qos, dict):
        return qos
    return {'history': _policy(qos.history), 'depth': int(qos.depth),
            'reliability': _policy(qos.reliability), 'durability': _policy(qos.durability),
            'deadline': _duration(qos.deadline), 'lifespan': _duration(qos.lifespan),
            'liveliness': _policy(qos.liveliness),
            'liveliness_lease_duration': _duration(qos.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions)}


def qos_yaml(profiles) -> str:
    """Return the ``offered_qos_profiles`` channel metadata for a list of QoS profiles."""
    return yaml.safe_dump([qos_dict(q) for q in profiles or ()], sort_keys=False)


def parse_qos_yaml(text: str) -> list[dict]:
    """Inverse of qos_yaml; [] for an empty or unreadable string."""
    try:
        profiles = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return [p for p in profiles if isinstance(p, dict)] if isinstance(profiles, list) else []


def bag_metadata_yaml(file_name: str, topics: list[dict], t_min_ns: int, t_max_ns: int) -> str:
    """Return the BagMetadata YAML (version 9) of the 'rosbag2' record.

    topics: one dict a recorded topic with keys name, type, qos (offered_qos_profiles YAML),
    type_hash and count (messages); t_min_ns/t_max_ns: first and last log time [ns].
    """
    count = sum(t['count'] for t in topics)
    start = t_min_ns if count else 0
    span = max(0, t_max_ns - t_min_ns) if count else 0
    info = {
        'version': ROSBAG2_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': span},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t['name'], 'type': t['type'],
                                'serialization_format': MESSAGE_ENCODING,
                                'offered_qos_profiles': parse_qos_yaml(t['qos']),
                                'type_description_hash': t['type_hash']},
             'message_count': t['count']}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': span}, 'message_count': count}],
        'custom_data': {},
        'ros_distro': os.environ.get('ROS_DISTRO', ''),
    }
    return yaml.safe_dump(info, sort_keys=False)
