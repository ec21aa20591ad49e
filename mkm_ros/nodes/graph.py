"""The bench's ROS 2 graph, described once.

`bench` starts it as processes, the launch file (launch/bench.launch.py) as launch_ros Node
actions.

A bench is a logger, N simulators and an optimizer that share one bench_id (and optionally a
namespace); the first simulator publishes /clock and streams the final run; the optimizer waits
for the logger before it publishes and uses only the bench's simulators.
"""
from __future__ import annotations

import time
import uuid
from dataclasses import dataclass, field

import yaml

from mkm_ros.nodes.interface import check_bench_id

PACKAGE = 'mkm_ros'


@dataclass
class NodeSpec:
    """One node of the graph: executable, node name, and its own parameters.

    The shared params files come first when ``shared`` is true.
    """

    executable: str
    name: str
    params: dict = field(default_factory=dict)
    shared: bool = True


def new_bench_id() -> str:
    """Return a fresh bench id: bench_<YYYYmmdd_HHMMSS>_<6 hex>."""
    return time.strftime('bench_%Y%m%d_%H%M%S_') + uuid.uuid4().hex[:6]


def simulator_names(count: int) -> list[str]:
    """Return the simulator names: simulator, simulator_2, ..., simulator_N."""
    if count < 1:
        raise ValueError(f'simulators: need at least 1 (got {count})')
    return ['simulator'] + [f'simulator_{i}' for i in range(2, count + 1)]


def fqn(namespace: str, name: str) -> str:
    """'/ns/name' ('/name' without a namespace)."""
    ns = namespace.strip('/')
    return f'/{ns}/{name}' if ns else f'/{name}'


def bench_graph(*, bench_id: str, simulators: int = 1, namespace: str = '',
                output_dir: str = 'results', file_prefix: str = 'bench_',
                result_json: str = '', final_real_time_factor: float = 1.0,
                stream_priority: int = 0, mode: str = 'swarm', max_wait_s: float = 60.0,
                diagnose: bool = False,
                diagnosis_json: str = '', diagnosis_report: str = '') -> list[NodeSpec]:
    """Return the nodes of one bench, the logger first and the optimizer last.

    max_wait_s: how long the optimizer waits for its simulators and the logger (start-up of a
    whole bench on a loaded machine takes longer than one node's).
    """
    check_bench_id(bench_id)
    names = simulator_names(simulators)
    logger = NodeSpec('logger', 'logger', {
        'bench_id': bench_id, 'output_dir': output_dir, 'file_prefix': file_prefix,
        'simulator_ns': fqn(namespace, names[0]), 'optimizer_ns': fqn(namespace, 'optimizer')},
        shared=False)
    sims = [NodeSpec('simulator', name, {'bench_id': bench_id, 'publish_clock': i == 0,
                                         'stream_priority': int(stream_priority)})
            for i, name in enumerate(names)]
    opt = {'bench_id': bench_id, 'simulators': names, 'logger': 'logger', 'mode': mode,
           'result_json': result_json, 'final_real_time_factor': float(final_real_time_factor),
           'max_wait_s': float(max_wait_s), 'diagnose': bool(diagnose)}
    if diagnose:
        opt.update(diagnosis_json=diagnosis_json, diagnosis_report=diagnosis_report)
    return [logger, *sims, NodeSpec('optimizer', 'optimizer', opt)]


def node_params_yaml(specs: list[NodeSpec], namespace: str = '') -> str:
    """One ROS 2 params file holding every node's own parameters, keyed by its full name."""
    return yaml.safe_dump({fqn(namespace, s.name): {'ros__parameters': s.params}
                           for s in specs}, sort_keys=False)
