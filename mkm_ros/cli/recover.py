"""Rescue an MCAP recording that a killed logger or a full disk left unfinalised.

Copies every record of IN.mcap that can still be read (schemas, channels with their QoS,
messages, metadata), up to the first cut or corrupt one, into OUT.mcap: a new, finalised
rosbag2-compatible file. IN.mcap is only read. Put OUT.mcap on a disk with free space.
"""
from __future__ import annotations

from mkm_ros.logging.recover import recover


def add_arguments(p) -> None:
    p.add_argument('mcap', metavar='IN.mcap', help='the unfinalised recording')
    p.add_argument('out', metavar='OUT.mcap', help='the recovered file to write')


def run(args) -> int:
    result = recover(args.mcap, args.out)
    print(f'{result.message}; wrote {args.out}')
    return 0
