"""The one module of the lab that touches rclpy's implementation objects (not its public API).

Why: a 1 kHz loop in Python cannot afford an executor round per message (a ``SingleThreadedExecutor``
``spin_once`` costs ~100 us here: it rebuilds a wait set over every entity of the node, including ~10
parameter services, and runs the callback through a task). The hand-written loops of the plant, the
controller and the composed rig therefore wait on their own small rcl wait set and take messages
themselves. rclpy exposes no public wait-set class (its executors and ``wait_for_message`` use
``rclpy.impl.implementation_singleton.rclpy_implementation.WaitSet``, the pybind11 object wrapping
``rcl_wait_set_t``), so this module wraps it, and only this one:

- ``WaitSet(context, subscriptions=..., services=..., guards=...)``: a fixed list of entities;
  ``wait(timeout_ns)`` returns which subscriptions / services / guard conditions are ready. Use it as a
  context manager: it holds every entity's handle (and the context's) for its lifetime, as the rclpy
  executors do while they wait, so nothing is destroyed under it.
- ``take(subscription)``: the next message (or raw CDR ``bytes`` for a ``raw=True`` subscription) or
  None, straight from the rcl handle (``Subscription.handle.take_message``).
- ``RawPublisher(publisher)``: ``publish(cdr_bytes)`` straight on the rcl handle (``publish_raw``):
  ``rclpy.Publisher.publish`` does the same after an ``isinstance`` test and a handle lock per call.

Entities must stay alive while a ``WaitSet`` holds them; the loops create it after all their entities
and leave it before destroying the node. Written against rclpy 9.x (Kilted); the calls used here are the
ones rclpy's own executors make.
"""
from __future__ import annotations

import contextlib
from collections.abc import Sequence

from rclpy.impl.implementation_singleton import rclpy_implementation as _impl

__all__ = ['WaitSet', 'RawPublisher', 'take', 'take_all']


class WaitSet:
    """An rcl wait set over fixed subscriptions, services and guard conditions (see module docstring)."""

    def __init__(self, context, subscriptions: Sequence = (), services: Sequence = (),
                 guards: Sequence = ()) -> None:
        self._context = context
        self.subscriptions = list(subscriptions)
        self.services = list(services)
        self.guards = list(guards)
        self._stack: contextlib.ExitStack | None = None
        self._ws = None

    def __enter__(self) -> WaitSet:
        stack = contextlib.ExitStack()
        try:
            self._sub_h = [_held(stack, s.handle) for s in self.subscriptions]
            self._srv_h = [_held(stack, s.handle) for s in self.services]
            self._grd_h = [_held(stack, g.handle) for g in self.guards]
            _held(stack, self._context.handle)
            self._ws = _impl.WaitSet(len(self._sub_h), len(self._grd_h), 0, 0, len(self._srv_h), 0,
                                     self._context.handle)
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        self._sub_ptr = [h.pointer for h in self._sub_h]
        self._srv_ptr = [h.pointer for h in self._srv_h]
        self._grd_ptr = [h.pointer for h in self._grd_h]
        return self

    def __exit__(self, *exc) -> None:
        if self._ws is not None:
            self._ws.destroy_when_not_in_use()
            self._ws = None
        if self._stack is not None:
            self._stack.close()
            self._stack = None

    def wait(self, timeout_ns: int) -> tuple[list[int], list[int], list[int]]:
        """Block until an entity is ready or ``timeout_ns`` passes (-1: forever, 0: poll).

        Returns the indices (into ``subscriptions``, ``services``, ``guards``) of the ready entities."""
        ws = self._ws
        ws.clear_entities()
        for h in self._sub_h:
            ws.add_subscription(h)
        for h in self._srv_h:
            ws.add_service(h)
        for h in self._grd_h:
            ws.add_guard_condition(h)
        ws.wait(int(timeout_ns))
        subs = _indices(ws.get_ready_entities('subscription'), self._sub_ptr) if self._sub_h else []
        srvs = _indices(ws.get_ready_entities('service'), self._srv_ptr) if self._srv_h else []
        grds = _indices(ws.get_ready_entities('guard_condition'), self._grd_ptr) if self._grd_h else []
        return subs, srvs, grds


def _held(stack: contextlib.ExitStack, handle):
    """Enter ``handle`` (keeps the rcl object alive) for the stack's lifetime; return the handle itself."""
    stack.enter_context(handle)
    return handle


def _indices(ready: list[int], pointers: list[int]) -> list[int]:
    if not ready:
        return []
    return [i for i, p in enumerate(pointers) if p in ready]


def take(subscription):
    """The next message of ``subscription`` (``bytes`` when it was created with ``raw=True``) or None."""
    r = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    return None if r is None else r[0]


def take_all(subscription, limit: int = 1 << 30) -> list:
    """Every message waiting on ``subscription`` (at most ``limit``), oldest first."""
    h, t, raw = subscription.handle, subscription.msg_type, subscription.raw
    out = []
    while len(out) < limit:
        r = h.take_message(t, raw)
        if r is None:
            break
        out.append(r[0])
    return out


class RawPublisher:
    """Publish pre-serialized CDR ``bytes`` on a ``rclpy`` publisher with one call into rcl.

    The publisher's handle is held for the lifetime of this object's ``with`` block (or until
    ``close()``), so a single-threaded loop need not lock it per message."""

    def __init__(self, publisher) -> None:
        self.publisher = publisher
        self._h = publisher.handle
        self._h.__enter__()  # held (not destroyed under us) until close()
        self._cm = self._h
        self.publish = self._h.publish_raw

    def subscription_count(self) -> int:
        return self._h.get_subscription_count()

    def close(self) -> None:
        if self._cm is not None:
            self._cm.__exit__(None, None, None)
            self._cm = None

    def __enter__(self) -> RawPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
