"""Run many independent fits on Dask distributed.

On a LocalCluster sized to the machine, or an existing cluster given by its scheduler address.

Tasks are small picklable inputs (e.g. ``study.FitTask``); the function runs on a worker and
returns a small dict. Results stream back as they finish (``distributed.as_completed``) to a
progress callback the front supplies. A task that raises is reported and resubmitted once; an
``InputError`` (bad input, the same on every try) is reported without a retry. Either way the
rest of the campaign completes and the failure is kept in that task's ``TaskOutcome``.

Workers of an external cluster must be able to import ``mkm_ros`` and read the task's files.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import dask
from distributed import Client, LocalCluster, as_completed

from mkm_ros.errors import InputError


@dataclass
class TaskOutcome:
    """What became of one task: its result, or the message of its last failure."""

    index: int  # position in the submitted sequence
    task: Any
    result: Any = None
    error: str | None = None  # 'ExceptionType: message' of the last failure, None on success
    attempts: int = 0

    @property
    def ok(self) -> bool:
        return self.error is None


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ''
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__


class Engine:
    """A Dask client, and the cluster it started if no scheduler address was given.

    scheduler: 'tcp://host:port' of a running scheduler; None starts a LocalCluster with
    n_workers worker processes (default os.cpu_count()), one thread each, no dashboard.
    Use as a context manager, or call close().
    """

    def __init__(self, scheduler: str | None = None, n_workers: int | None = None):
        self.cluster = None
        if scheduler:
            if n_workers is not None:
                raise InputError('--workers: cannot size an existing cluster (given --scheduler)')
            try:
                self.client = Client(scheduler, timeout='10s')
            except (OSError, TimeoutError, ValueError, TypeError) as exc:  # unreachable, or
                # not an address ('garbage', 'http://x:y', 'tcp://[::1')
                raise InputError(f'--scheduler: cannot reach {scheduler} ({exc})') from None
            return
        n = n_workers if n_workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise InputError(f'--workers: must be >= 1 (got {n})')
        # one single-threaded process per core: the fits are numpy-bound and hold the GIL.
        # Loopback only; the scheduler's plain HTTP (health) server on a free port, not 8787.
        # distributed's MALLOC_TRIM_THRESHOLD_ for workers makes glibc unmap every large
        # temporary array: the batch simulations then run ~1.5x slower, so leave it unset.
        with dask.config.set({'distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_': None}):
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        host='127.0.0.1', dashboard_address=None,
                                        scheduler_kwargs={'dashboard': False,
                                                          'dashboard_address': '127.0.0.1:0'},
                                        silence_logs=logging.CRITICAL)
        self.client = Client(self.cluster)

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info()['workers'])

    @property
    def scheduler_address(self) -> str:
        return self.client.scheduler.address

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self) -> 'Engine':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def map(self, func: Callable[[Any], Any], tasks: Sequence[Any], *, label: str = 'fits',
            progress: Callable[[int, int, int], None] | None = None, retries: int = 1,
            report: Callable[[str], None] | None = None,
            on_result: Callable[[TaskOutcome], None] | None = None) -> list[TaskOutcome]:
        """Run func(task) for every task on the cluster; outcomes in task order.

        progress(done, total, failed) is called as tasks finish. retries: resubmissions of a
        task that raised something other than InputError. report(line) is told of every
        failure (named by label and task); on_result(outcome) of every finished task.
        """
        tasks = list(tasks)
        outcomes = [TaskOutcome(i, t) for i, t in enumerate(tasks)]
        report = report or (lambda line: None)
        futures = {}  # key -> task index
        submitted = []
        for i, task in enumerate(tasks):
            fut = self.client.submit(func, task, pure=False)  # pure=False: never share a key
            futures[fut.key] = i
            submitted.append(fut)
        pending = as_completed(submitted)
        del submitted  # as_completed holds them; each is released once it is read
        done = failed = 0
        for fut in pending:
            i = futures.pop(fut.key)
            out = outcomes[i]
            out.attempts += 1
            if fut.status == 'finished':
                out.result, out.error = fut.result(), None
            else:  # 'error', or 'cancelled' when the cluster lost the task
                exc = (fut.exception() if fut.status == 'error'
                       else RuntimeError(f'task {fut.status} by the cluster'))
                out.error = _describe(exc)
                again = out.attempts <= retries and not isinstance(exc, InputError)
                report(f'{label} task {i} ({_name(out.task)}) failed on try {out.attempts}: '
                       f'{out.error}' + ('; retrying' if again else ''))
                if again:
                    retry = self.client.submit(func, out.task, pure=False)
                    futures[retry.key] = i
                    pending.add(retry)
                    fut.release()
                    continue
                failed += 1
            fut.release()
            done += 1
            if progress is not None:
                progress(done, len(tasks), failed)
            if on_result is not None:
                on_result(out)
        return outcomes


def _name(task: Any) -> str:
    return getattr(task, 'name', None) or repr(task)[:60]
