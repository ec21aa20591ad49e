"""rosbag2-compatible MCAP recordings: write, read, rebuild runs, rescue.

recorder (McapRecorder, crash safe on durable), reader (topics, raw messages, metadata),
runs (simulator runs rebuilt with timeline), decode (rosbags deserialisers), recover, and
what rosbag2 stores beside the messages (definitions, rosbag2).
"""
