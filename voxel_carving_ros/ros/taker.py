"""Camera messages taken on a thread of their own, from a wait set over the camera subscriptions alone.

rclpy's executor builds its wait set from every entity of the node at each wake (subscriptions, their
QoS event handlers, timers, the parameter services, guard conditions) and wraps each message in a
task: on this 2-core machine 0.57 ms of the executor thread per raw 640x480 image, against 0.30 ms
for a wait set over the 8 image subscriptions taking what is ready (README, Node benchmark). The
subscriptions belong to a callback group the executor never runs (`Taken`), so exactly one thread
takes from them. Their QoS event handlers (message_lost, the incompatible-QoS log) are served here
too: a reader's events and its data share one DDS status condition, and an executor waiting on the
events alone would wake for every image the taker has yet to take (measured: 2,000 empty wakes a
second). This is rclpy's own wait-set binding, the one its executors use.
"""
from __future__ import annotations

import threading
import time
import traceback
from contextlib import ExitStack

from rclpy._rclpy_pybind11 import RCLError
from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

WAIT_NS = 200_000_000  # a wake at least this often: a stop or a changed subscription is also signalled


class Taken(CallbackGroup):
    """A callback group the executor leaves alone: its entities are served by a Taker."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class Taker:
    """Waits on the subscriptions given to it and their QoS events, and calls each one's callback with
    every message ready (raw subscriptions: the serialized bytes), on thread `name` once started.
    `add`/`remove` from any thread."""

    def __init__(self, node, name: str = "vc_taker"):
        self.node = node
        self.group = Taken()
        self._subs: list = []
        self._lock = threading.Lock()
        self._stop = False
        self._wake = node.create_guard_condition(lambda: None, callback_group=self.group)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def add(self, sub) -> None:
        """Serve `sub` (made with callback_group=self.group) and its event handlers."""
        with self._lock:
            self._subs.append(sub)
        self._wake.trigger()

    def remove(self, sub) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
        self._wake.trigger()

    def stop(self, timeout: float = 5.0) -> None:
        with self._lock:
            self._stop = True
        try:
            self._wake.trigger()
        except InvalidHandle:  # the context is gone already; the thread ends at its next wake
            pass
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        from .spin import name_os_thread

        name_os_thread(self._thread.name)
        context = self.node.context
        while True:
            with self._lock:
                if self._stop:
                    return
                subs = list(self._subs)
            if not context.ok():
                return
            try:
                self._wait_and_take(subs, context)
            except InvalidHandle:
                if self._stop or not context.ok():
                    return
                time.sleep(0.01)  # a subscription destroyed under us: look again, without spinning
            except RCLError:
                if not context.ok():  # shut down (Ctrl-C, SIGTERM) between the check and the wait
                    return
                self.node.get_logger().error(f"camera messages: {traceback.format_exc()}")
                time.sleep(0.01)
            except Exception:  # a bug: its traceback, and the node keeps taking
                self.node.get_logger().error(f"camera messages: {traceback.format_exc()}")
                time.sleep(0.01)

    def _enter(self, held: ExitStack, subs: list) -> list:
        """The subscriptions whose handles (and their event handlers') are held for this pass, as the
        executor holds them: a handle in use is not destroyed under the wait. Destroyed ones are dropped."""
        live = []
        for sub in subs:
            try:
                with ExitStack() as one:
                    one.enter_context(sub.handle)
                    for handler in sub.event_handlers:
                        one.enter_context(handler)
                    held.enter_context(one.pop_all())
                live.append(sub)
            except InvalidHandle:
                self.remove(sub)
        return live

    def _wait_and_take(self, subs: list, context) -> None:
        with ExitStack() as held:
            live = self._enter(held, subs)
            try:
                held.enter_context(self._wake.handle)
            except InvalidHandle:  # the node is being destroyed
                with self._lock:
                    self._stop = True
                return
            held.enter_context(context.handle)
            events = [handler for sub in live for handler in sub.event_handlers]
            ws = _rclpy.WaitSet(len(live), 1, 0, 0, 0, len(events), context.handle)
            ws.clear_entities()
            for sub in live:
                ws.add_subscription(sub.handle)
            for handler in events:
                handler.add_to_wait_set(ws)
            ws.add_guard_condition(self._wake.handle)
            ws.wait(WAIT_NS)
            for handler in events:
                if handler.is_ready(ws):
                    self._call(handler, _run_event, handler, handler.take_data())
            ready = ws.get_ready_entities("subscription")
            for sub in live:
                if sub.handle.pointer not in ready:
                    continue
                while True:  # all that is queued: the synchroniser matches bursts
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    if taken is None:
                        break
                    self._call(sub, sub.callback, taken[0])

    def _call(self, entity, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # a bug in a callback: its traceback, and the node keeps taking
            name = getattr(entity, "topic_name", None) or repr(entity)
            self.node.get_logger().error(f"{name}: callback failed:\n{traceback.format_exc()}")


def _run_event(handler, data) -> None:
    """An event handler's callback (a coroutine that awaits nothing for a plain callback), run to its end."""
    coro = handler.execute(data)
    try:
        coro.send(None)
    except StopIteration:
        return
    coro.close()
    raise RuntimeError(f"{handler!r}: an event callback that awaits is not supported here")
