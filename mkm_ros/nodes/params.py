"""Typed ROS 2 parameters of the nodes: declared from mkm_ros.config.SCHEMA with ROS's own checks.

Every parameter has a fixed type (no dynamic typing): the type of its default, arrays included
(an empty default is declared as a typed empty array, so `ros2 param dump` writes ``[]`` and
`--params-file` reads it back). ROS refuses a value of another type with its usual message
("Wrong parameter type, expected 'Type.DOUBLE' got 'Type.STRING'"), read-only parameters with
"Trying to set a read-only parameter", ranges with "Parameter k1 out of range".

Two conversions are made before ROS checks the type, because a user who types them means a
number (the policy of this package, documented in the README):
- an integer given to a double parameter is stored as a double (``-p k1:=30000``,
  ``ros2 param set /simulator k1 500000`` -> 30000.0, 500000.0; integer arrays likewise);
- a string in scientific notation given to a double parameter is stored as that double
  (``ros2 param set /simulator k1 1e5``: ros2cli reads ``1e5`` as a string, as YAML 1.1 does).
"""
from __future__ import annotations

import math
import sys

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

from mkm_ros.nodes.interface import RCLError, UnknownROSArgsError

T = Parameter.Type


def ros_type(default) -> Parameter.Type:
    """Return the ROS type of a default value; a list is a double array unless of strings."""
    if isinstance(default, bool):
        return T.BOOL
    if isinstance(default, int):
        return T.INTEGER
    if isinstance(default, float):
        return T.DOUBLE
    if isinstance(default, str):
        return T.STRING
    if isinstance(default, (list, tuple)):
        if default and all(isinstance(v, str) for v in default):
            return T.STRING_ARRAY
        return T.DOUBLE_ARRAY
    raise TypeError(f'no ROS parameter type for {default!r}')


def descriptor(description: str, ptype: Parameter.Type, *, read_only: bool = False,
               low=None, high=None, constraints: str = '') -> ParameterDescriptor:
    """Return a statically typed descriptor; low/high become ROS's range (double, int)."""
    d = ParameterDescriptor(description=description, type=ptype.value, read_only=read_only,
                            additional_constraints=constraints)
    if ptype == T.DOUBLE and low is not None:
        top = float(high) if high is not None else math.inf
        d.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=top)]
    elif ptype == T.INTEGER and low is not None and high is not None:
        d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
    return d


def schema_descriptor(name: str, spec, read_only: bool = False) -> ParameterDescriptor:
    """Return the descriptor of a config.Param: description with units, type, range.

    Read-only when the spec or ``read_only`` says so.
    """
    ptype = ros_type(spec.default)
    units = f' [{spec.units}]' if spec.units else ''
    constraints = ''
    if spec.choices:
        constraints = 'one of: ' + ', '.join(spec.choices)
    elif ptype == T.DOUBLE_ARRAY and spec.low is not None:
        constraints = f'each value >= {spec.low:g}'
    return descriptor(spec.description + units, ptype,
                      read_only=spec.read_only or read_only,
                      low=spec.low if ptype in (T.DOUBLE, T.INTEGER) else None,
                      high=spec.high, constraints=constraints)


def declare(node, name: str, default, desc: ParameterDescriptor):
    """Declare a statically typed parameter; returns its value (arrays as lists).

    The override (``-p``, ``--params-file``) is converted as set() converts (an integer for a
    double); an empty array (unset in a params file: ROS cannot type ``[]``) becomes a typed [].
    """
    ptype = T(desc.type)
    overrides = getattr(node, '_parameter_overrides', {})  # rclpy keeps no public accessor
    if name in overrides:
        overrides[name] = coerce(overrides[name], ptype)
    param = node.declare_parameter(name, ptype, desc)
    if param.type_ == T.NOT_SET:
        # what declare_parameter does with a default, but with the declared type: rclpy infers
        # a type from the value, and [] would become a byte array
        typed = Parameter(name, ptype, list(default) if isinstance(default, (list, tuple))
                          else default)
        result = node._set_parameters_atomically_common([typed], {name: desc})
        if not result.successful:
            raise ValueError(f'{name}: default {default!r} refused ({result.reason})')
        param = node.get_parameter(name)
    return plain(param.value)


def declare_schema(node, names, read_only=()) -> dict:
    """Declare SCHEMA parameters ``names`` on ``node``; return {name: value}.

    Those in ``read_only`` or read-only in the SCHEMA are read-only.
    """
    from mkm_ros.config import SCHEMA
    values = {}
    for name in names:
        spec = SCHEMA[name]
        values[name] = declare(node, name, spec.default,
                               schema_descriptor(name, spec, name in read_only))
    return values


def coerce(param: Parameter, ptype: Parameter.Type) -> Parameter:
    """Convert param to ptype where this package accepts it (see the module docstring)."""
    value = param.value
    if ptype == T.DOUBLE:
        if param.type_ == T.INTEGER:
            return Parameter(param.name, T.DOUBLE, float(value))
        if param.type_ == T.STRING:
            number = number_text(value)
            if number is not None:
                return Parameter(param.name, T.DOUBLE, number)
    if ptype == T.DOUBLE_ARRAY and param.type_ == T.INTEGER_ARRAY:
        return Parameter(param.name, T.DOUBLE_ARRAY, [float(v) for v in value])
    return param


def number_text(text: str) -> float | None:
    """Read a decimal or scientific number (``1e5``, ``-2.5E-3``) from text; else None."""
    s = text.strip()
    if not s or s.lower().lstrip('+-') in ('inf', 'infinity', 'nan'):
        return None
    try:
        return float(s)
    except ValueError:
        return None


def pre_set_coercion(node):
    """Return a pre-set parameters callback applying coerce() against the declared types."""
    def callback(params):
        out = []
        for p in params:
            if node.has_parameter(p.name):
                out.append(coerce(p, T(node.describe_parameter(p.name).type)))
            else:
                out.append(p)
        return out
    return callback


def plain(value):
    """Return a parameter value as config.py expects it: arrays as lists."""
    if value is not None and not isinstance(value, (str, bytes)) and hasattr(value, '__len__'):
        return list(value)
    return value


def early_exit(executable: str, doc: str, args=None, usage: str = '') -> int | None:
    """Return the exit status of a node that must not start, or None to start it.

    0 when -h or --help is among its non-ROS arguments: ``ros2 run mkm_ros <executable>
    --help`` prints a usage line and the node module's docstring (what it does, its
    parameters). 2 when rcl cannot parse its ROS arguments (``--ros-args -p`` without a rule,
    ``--params-file`` without a file, an unknown flag after --ros-args, ...): one error line on
    stderr, as for any bad input (``ros_init`` catches what rcl finds only at init).
    """
    usage = _usage(executable, usage)
    try:
        argv = remove_ros_args(args if args is not None else sys.argv)[1:]
    except (RCLError, UnknownROSArgsError) as exc:
        return _bad_ros_arguments(executable, exc, usage)
    if '-h' not in argv and '--help' not in argv:
        return None
    print(usage)
    print()
    print(doc.strip())
    return 0


def _usage(executable: str, usage: str = '') -> str:
    return usage or (f'usage: ros2 run mkm_ros {executable} [--ros-args [-p NAME:=VALUE] '
                     '[--params-file FILE] [-r FROM:=TO]]')


def _bad_ros_arguments(executable: str, exc: Exception, usage: str) -> int:
    """Print rcl's complaint on one line: its first line, without its C source locations.

    Only an argument rcl could not parse is called one (exit status 2); anything else
    rcl_init refuses (e.g. ROS_DOMAIN_ID=banana) is a ROS start-up error (1).
    """
    message = str(exc).strip().splitlines()[0].split(', at /')[0] if str(exc).strip() else \
        type(exc).__name__
    if isinstance(exc, UnknownROSArgsError):  # its text is the list of them
        message = f'unknown ROS arguments {message} (--help goes before --ros-args)'
    elif not message.startswith('Failed to parse ROS arguments'):
        print(f'{executable}: cannot start ROS: {message}', file=sys.stderr)
        return 1
    print(f'{executable}: invalid ROS arguments: {message} ({usage})', file=sys.stderr)
    return 2


def ros_init(executable: str, args=None, usage: str = '', **options):
    """Return ``rclpy.init(args=args, **options)``; what rcl refuses is one line and an exit.

    rcl parses some of them only here: an unknown flag under --ros-args (``--help`` after
    ``--ros-args`` is one), a --params-file it cannot parse.
    """
    import rclpy
    try:
        return rclpy.init(args=args, **options)
    except (RCLError, UnknownROSArgsError) as exc:
        raise SystemExit(_bad_ros_arguments(executable, exc, _usage(executable, usage))) from None
