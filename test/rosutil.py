"""Helpers for tests that run ROS 2 nodes as real processes on a private, local-only domain."""
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


# 1..10: one domain per pytest process, apart from test_nodes' 11..42 and the bench's 50..99.
# All within 0..101: on Linux a higher domain's DDS ports fall in the ephemeral port range
# (32768-60999), where another socket can hold a participant's port (ROS 2, "About Domain ID").
ROS_VARS = {'ROS_DOMAIN_ID': str(os.getpid() % 10 + 1),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
STALE_VARS = ('ROS_LOCALHOST_ONLY',)  # deprecated since Jazzy, conflicts with the RANGE


def ros_env() -> dict:
    """Environment for child processes: our private local-only domain, the repo importable."""
    env = {k: v for k, v in os.environ.items() if k not in STALE_VARS}
    env.update(ROS_VARS, PYTHONUNBUFFERED='1')
    paths = [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), *paths])
    return env


@contextmanager
def private_domain():
    """Put this process on the same domain for the block (a context reads it at rclpy.init)."""
    saved = {k: os.environ.get(k) for k in (*ROS_VARS, *STALE_VARS)}
    os.environ.update(ROS_VARS)
    for k in STALE_VARS:
        os.environ.pop(k, None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def start_python(args: list[str], env: dict, log_path: Path) -> subprocess.Popen:
    """Start ``python ARGS`` in its own process group, output to log_path.

    The venv bootstrap re-executes Python: signalling the group reaches the real interpreter
    whatever it is.
    """
    log = open(log_path, 'wb')
    try:
        return subprocess.Popen([sys.executable, *args], env=env, cwd=REPO, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
    finally:
        log.close()


def start_node(module: str, ros_args: list[str], env: dict, log_path: Path,
               args: list[str] = ()) -> subprocess.Popen:
    """``python -m MODULE ARGS --ros-args ROS_ARGS``."""
    return start_python(['-m', module, *args, '--ros-args', *ros_args], env, log_path)


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 15.0) -> int:
    """Send sig to the process group and wait; kill it if it does not exit in time."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise


def spin_until(executor, predicate, timeout: float) -> bool:
    """Spin until predicate() is true or timeout [s] passes; returns predicate()."""
    end = time.monotonic() + timeout
    while not predicate() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout: float) -> bool:
    """Wait until text appears in the log file (False if the process exits or time runs out)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in path.read_text(errors='replace'):
            return True
        if proc.poll() is not None:
            return text in path.read_text(errors='replace')
        time.sleep(0.05)
    return False


def start_command(cmd: list[str], env: dict, log_path: Path) -> subprocess.Popen:
    """Start a command (e.g. ``ros2 run ...``) in its own process group, output to log_path."""
    log = open(log_path, 'wb')
    try:
        return subprocess.Popen(cmd, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    finally:
        log.close()
