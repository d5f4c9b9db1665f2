"""Executor choice for the nodes and ``crank_sim run``.

rclpy's ``EventsExecutor`` (``rclpy.experimental``, C++ event queue) costs
about half the CPU of the ``SingleThreadedExecutor`` per timer tick on these
machines (a 100 Hz no-op timer: ~5 % against ~10 % of a core), which matters
for a node meant to run beside bench software. It is the default where the
installed rclpy has it; ``CRANK_SIM_EXECUTOR=single`` selects the classic one.
The recorder (raw, serialized subscriptions) uses the classic executor: the
Kilted EventsExecutor fails on raw subscriptions ("SystemError: null argument
to internal routine").
"""

from __future__ import annotations

import os
import time

import rclpy
from rclpy.executors import Executor, SingleThreadedExecutor

EXECUTOR_ENV = "CRANK_SIM_EXECUTOR"


def make_executor(context=None, kind: str | None = None) -> Executor:
    """An ``events`` (default) or ``single`` executor on ``context``."""
    kind = kind or os.environ.get(EXECUTOR_ENV, "events")
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor(context=context)
        except ImportError:  # an older rclpy
            pass
    return SingleThreadedExecutor(context=context)


def spin_until_shutdown(executor: Executor, context=None, duration: float | None = None,
                        on_idle=None) -> None:
    """Spin until the context shuts down (SIGINT/SIGTERM) or ``duration`` s pass.

    A ``spin_once`` loop rather than ``spin()``: it notices a shutdown from a
    signal handler with every executor. ``on_idle()`` runs between callbacks.
    """
    end = None if duration is None else time.monotonic() + duration
    while rclpy.ok(context=context):
        if end is not None and time.monotonic() >= end:
            return
        executor.spin_once(timeout_sec=0.05)
        if on_idle is not None:
            on_idle()


def node_main(name: str, make_node, args: list[str] | None = None, kind: str | None = None,
              user_errors: tuple[type[BaseException], ...] = ()) -> int:
    """The console-script ``main`` of a node: init, spin until SIGINT/SIGTERM, clean up.

    A params file rcl cannot parse, or an error in ``user_errors`` raised while
    building the node, is one line ``<name>: error: ...`` and exit code 2. The
    node's ``close()`` (if any) runs in ``finally``, after the context is down,
    so it must not publish.
    """
    import sys

    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.init(args=args)
    except Exception as exc:  # rclpy's RCLError: e.g. a params file with broken YAML
        print(f"{name}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    node = None
    try:
        node = make_node()
        executor = make_executor(kind=kind)
        executor.add_node(node)
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except user_errors as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
