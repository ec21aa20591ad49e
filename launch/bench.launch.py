"""The bench as a ROS 2 launch file: logger, simulator(s) and optimizer on one params file.

    ros2 launch mkm_ros bench.launch.py [config:=FILE.yaml] [acd:=FILE] [simulators:=2]
        [output_dir:=results] [real_time_factor:=1.0] [result_json:=results/result.json]
        [namespace:=NS] [bench_id:=ID] [mode:=swarm|particle] [diagnose:=true]

The graph is mkm_ros.nodes.graph.bench_graph, the one `bench` starts as processes. The optimizer
waits for the logger, fits, streams the final run of the best parameters on the first
simulator (the one that publishes /clock and the logger records), writes result_json and exits;
the launch then shuts everything down (SIGINT), so the logger finalises its MCAP.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from mkm_ros.nodes.graph import PACKAGE, bench_graph, new_bench_id

ARGUMENTS = [  # name, default, description
    ('config', None, 'ROS 2 parameter YAML for simulators and optimizer'),
    ('acd', '', "crash data file; '' = the config's (bundled NHTSA)"),
    ('simulators', '1', 'number of simulator nodes sharing the evaluations'),
    ('output_dir', 'results', 'folder of the MCAP recording'),
    ('result_json', os.path.join('results', 'result.json'), "result JSON of the fit ('' = none)"),
    ('real_time_factor', '1.0', 'pace of the final run (1.0 = live 1 kHz, 0 = flat out)'),
    ('namespace', '', "namespace of every node of the bench ('' = none)"),
    ('bench_id', '', "id shared by the bench's nodes ('' = a fresh bench_<time>_<hex>)"),
    ('mode', 'swarm', 'swarm: one batch call per iteration; particle: one call per candidate'),
    ('diagnose', 'false', 'after the fit, diagnose the missing effect and stream baseline and '
                          'extended runs'),
]


def _nodes(context):
    def arg(name):
        return LaunchConfiguration(name).perform(context)
    namespace = arg('namespace').strip('/')
    specs = bench_graph(bench_id=arg('bench_id') or new_bench_id(),
                        simulators=int(arg('simulators')), namespace=namespace,
                        output_dir=arg('output_dir'), result_json=arg('result_json'),
                        final_real_time_factor=float(arg('real_time_factor')), mode=arg('mode'),
                        diagnose=arg('diagnose').lower() in ('true', '1', 'yes'))
    shared = [arg('config')] + ([{'acd': arg('acd')}] if arg('acd') else [])
    nodes = [Node(package=PACKAGE, executable=s.executable, name=s.name, namespace=namespace,
                  output='screen', parameters=(shared if s.shared else []) + [s.params])
             for s in specs]
    done = RegisterEventHandler(OnProcessExit(
        target_action=nodes[-1], on_exit=[EmitEvent(event=Shutdown(reason='optimizer finished'))]))
    return [*nodes, done]


def generate_launch_description():
    config = os.path.join(get_package_share_directory(PACKAGE), 'config', 'barrier_nhtsa.yaml')
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=config if default is None else default,
                                description=text) for name, default, text in ARGUMENTS),
        OpaqueFunction(function=_nodes),
    ])
