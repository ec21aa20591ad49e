"""A ROS 2 service whose waiting requests are bounded, the excess answered "busy", never dropped.

rclpy's executor takes one request per wake-up and runs its callback; requests waiting behind it
sit in the DDS reader (default depth 10), where a burst silently loses all but the last few.
BoundedService gives its reader a deep queue (interface.SERVICE_QOS) and, each time it serves a
request, takes every other waiting request out of DDS at once: up to ``max_waiting`` are kept and
served in arrival order (one per executor wake-up, through a guard condition, so parameter
services and the rest of the node keep answering in between), and the rest get ``busy(response,
waiting)`` straight away. Callers therefore always get an answer: the result or "busy".
"""
from __future__ import annotations

from collections import deque


class BoundedService:
    """``node.create_service(srv_type, name, handler)`` with a bounded queue of waiting calls.

    handler(request, response) -> response computes an answer; busy(response, waiting) ->
    response fills the refusal of a request that finds ``max_waiting`` calls already waiting.
    """

    def __init__(self, node, srv_type, name: str, handler, busy, max_waiting: int, qos):
        self._type = srv_type
        self._handler, self._busy, self.max_waiting = handler, busy, max_waiting
        self._waiting: deque = deque()
        self.busy_replies = 0
        self._srv = node.create_service(srv_type, name, self._on_request, qos_profile=qos)
        self._gc = node.create_guard_condition(self._serve_waiting)

    def _drain(self) -> None:
        """Take every request waiting in DDS; keep up to max_waiting, answer the rest busy."""
        while True:
            with self._srv.handle:
                request, header = self._srv.handle.service_take_request(self._type.Request)
            if header is None:
                break
            if len(self._waiting) >= self.max_waiting:
                self.busy_replies += 1
                self._srv.send_response(self._busy(self._type.Response(), len(self._waiting)),
                                        header)
            else:
                self._waiting.append((request, header))
        if self._waiting:
            self._gc.trigger()

    def _on_request(self, request, response):
        self._drain()
        return self._handler(request, response)

    def _serve_waiting(self) -> None:
        self._drain()
        if self._waiting:
            request, header = self._waiting.popleft()
            self._srv.send_response(self._handler(request, self._type.Response()), header)
        if self._waiting:
            self._gc.trigger()
