"""
A lean spin loop for one node whose hot subscriptions arrive at 1 kHz.

rclpy's executors rebuild their whole wait set in Python on every wake-up
(every subscription, service, timer and event handler of the node is
gathered, entered, counted and added, then a Task is made per callback):
about 0.2 ms per message on the benchmark machine, more than fk_node's
solve. This loop builds the list of entities once and, per wake-up, only
re-adds them to one reused wait set (rcl requires that), waits, and takes
the messages of the *hot* subscriptions itself, draining each queue. When
anything else is ready (a timer, a service request such as ``ros2 param``,
a QoS event, another subscription) it runs that entity's callback the way
rclpy's executors do (take, call, respond).

It uses rclpy's wait-set binding (``rclpy.impl.implementation_singleton``),
the one rclpy's own executors use; ``fk_node`` falls back to ``rclpy.spin``
with parameter ``executor:=rclpy``. A node that creates or destroys entities
while it spins (fk_node's lifecycle transitions) increments its attribute
``entities_revision``; the loop then rebuilds its entity list and wait set
before it waits again.
"""
from __future__ import annotations

from contextlib import ExitStack
import time


def _run(coroutine_or_value) -> None:
    """Run an rclpy ``async`` callback that never awaits a future (Waitable.execute)."""
    if hasattr(coroutine_or_value, 'send'):
        try:
            coroutine_or_value.send(None)
        except StopIteration:
            pass
        else:
            coroutine_or_value.close()
            raise RuntimeError('lean_spin: a callback awaited a future; use executor:=rclpy')


def spin(node, hot, wake_period: float = 0.1, max_drain: int = 100,
         should_stop=None) -> None:
    """
    Spin ``node`` until its context shuts down (SIGINT included) or ``should_stop()``.

    Parameters
    ----------
    node : rclpy.node.Node
        Its subscriptions, timers, services, guard conditions and waitables
        (QoS event handlers) are served; when ``node.entities_revision``
        changes, the current ones are taken again.
    hot : dict or callable
        ``{subscription: handler}`` (or a callable returning it, asked again
        on every rebuild); ``handler(msg)`` is called for every message taken
        from that subscription (at most ``max_drain`` per subscription per
        wake-up, so one flood cannot starve the rest). Other subscriptions
        get their own callback, one message per wake-up.
    wake_period : float
        Longest wait, s, between checks of the context.
    max_drain : int
        Most messages taken from one ``hot`` subscription per wake-up.
    should_stop : callable, optional
        Checked after every wake-up; True ends the loop.

    Clients and callbacks that await futures are not supported (fk_node has
    none); rclpy's executors remain the general tool.

    """
    from rclpy.signals import SignalHandlerGuardCondition

    context = node.context
    sigint = SignalHandlerGuardCondition(context)
    sigint_seen = False
    try:
        while context.ok() and not sigint_seen:
            revision = getattr(node, 'entities_revision', 0)
            hot_now = hot() if callable(hot) else hot
            sigint_seen = _spin_entities(node, hot_now, sigint, int(wake_period * 1e9),
                                         max_drain, revision, should_stop)
            if should_stop is not None and should_stop():
                break
    except KeyboardInterrupt:       # rclpy's handler also raises it in the main thread
        sigint_seen = True
        raise
    finally:
        # rclpy shuts the context down on SIGINT from its own signal-handling
        # thread; the guard condition can wake this loop before that is done.
        # Destroying the node's entities while the context is being torn down
        # crashed Fast DDS (SIGSEGV in destroy_node, about 1 exit in 4), so
        # wait for the shutdown to finish, as rclpy.spin effectively does.
        deadline = time.monotonic() + 2.0
        while sigint_seen and context.ok() and time.monotonic() < deadline:
            time.sleep(0.001)
        try:
            sigint.destroy()
        except Exception:   # already gone with the context
            pass


def _spin_entities(node, hot: dict, sigint, timeout_ns: int, max_drain: int, revision: int,
                   should_stop) -> bool:
    """
    Serve the node's current entities until they change; True when SIGINT was seen.

    Returns False when ``node.entities_revision`` moved on (the caller
    rebuilds), the context is shut down or ``should_stop()``.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    context = node.context
    subscriptions = list(node.subscriptions)
    timers = list(node.timers)
    services = list(node.services)
    guards = list(node.guards)
    waitables = list(node.waitables)
    counts = [len(subscriptions), 1 + len(guards), len(timers), 0, len(services), 0]
    for w in waitables:
        n = w.get_num_entities()
        for i, c in enumerate((n.num_subscriptions, n.num_guard_conditions, n.num_timers,
                               n.num_clients, n.num_services, n.num_events)):
            counts[i] += c
    handlers = {}       # subscription pointer -> (handle, message type, handler, drain count)
    for sub in subscriptions:
        if sub in hot:
            handlers[sub.handle.pointer] = (sub.handle, sub.msg_type, hot[sub], max_drain)
        else:
            handlers[sub.handle.pointer] = (sub.handle, sub.msg_type, sub.callback, 1)
    with ExitStack() as stack:
        # entities stay "in use" until the entity list changes: none is destroyed
        # under the wait set (a destroyed one goes when the stack is left)
        for entity in subscriptions + timers + services + guards + [sigint]:
            stack.enter_context(entity.handle)
        for waitable in waitables:
            stack.enter_context(waitable)
        stack.enter_context(context.handle)
        wait_set = _rclpy.WaitSet(*counts, context.handle)
        stack.callback(wait_set.destroy_when_not_in_use)
        add_subscription = wait_set.add_subscription
        sub_handles = [s.handle for s in subscriptions]
        timer_handles = [t.handle for t in timers]
        service_handles = [s.handle for s in services]
        guard_handles = [g.handle for g in guards]
        sigint_handle = sigint.handle
        while context.ok():
            wait_set.clear_entities()
            for handle in sub_handles:
                add_subscription(handle)
            for handle in timer_handles:
                wait_set.add_timer(handle)
            for handle in service_handles:
                wait_set.add_service(handle)
            for handle in guard_handles:
                wait_set.add_guard_condition(handle)
            sigint_index = wait_set.add_guard_condition(sigint_handle)
            for waitable in waitables:
                waitable.add_to_wait_set(wait_set)
            wait_set.wait(timeout_ns)
            if not context.ok() or wait_set.is_ready('guard_condition', sigint_index):
                return True
            for pointer in wait_set.get_ready_entities('subscription'):
                handle, msg_type, handler, drain = handlers[pointer]
                for _ in range(drain):
                    taken = handle.take_message(msg_type, False)
                    if taken is None:
                        break
                    handler(taken[0])
            if timers:
                ready = wait_set.get_ready_entities('timer')
                for timer in timers:
                    if timer.handle.pointer in ready and timer.handle.is_timer_ready():
                        timer.handle.call_timer()
                        timer.callback()
            if services:
                ready = wait_set.get_ready_entities('service')
                for service in services:
                    if service.handle.pointer in ready:
                        request, header = service.handle.service_take_request(
                            service.srv_type.Request)
                        if header is not None:
                            response = service.callback(request, service.srv_type.Response())
                            service.send_response(response, header)
            if guards:
                ready = wait_set.get_ready_entities('guard_condition')
                for guard in guards:
                    if guard.handle.pointer in ready and guard.callback is not None:
                        guard.callback()
            for waitable in waitables:
                if waitable.is_ready(wait_set):
                    _run(waitable.execute(waitable.take_data()))
            if getattr(node, 'entities_revision', 0) != revision or (
                    should_stop is not None and should_stop()):
                return False
    return False
