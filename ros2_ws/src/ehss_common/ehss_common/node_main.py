"""One ``main()`` for every node of the lab: init, construct, spin, stop on SIGINT/SIGTERM, summary, exit.

::

    def main(argv=None) -> int:
        return run_node('ehss_plant', PlantNode, spin=lambda node, ex: node.run(ex),
                        summary=lambda node: node.summary())

Exit codes: 0 after a clean stop (SIGINT, SIGTERM, the node's own end), 2 for bad start-up input (a
parameter out of range, of the wrong type, refused by the node, a params file that does not parse, a
file the node cannot open) with one line ``<name>: <reason>`` on stderr and no traceback (any other
exception while the node is built: also 2, ``<name>: cannot start: <type>: <reason>`` and then its
traceback), 1 for an
unexpected error (with its traceback: that is a bug), or the code the spin function returns (e.g. 3: a
reader that finished on damaged input). rclpy turns SIGINT into ``KeyboardInterrupt`` and
SIGTERM into a context shutdown; both end the spin function (hand-written loops must check
``context.ok()``). The summary hook runs on every stop after construction: its dict is printed as
``<name> summary: {json}`` (non-finite floats as null) and, when the node has a non-empty
``summary_path`` attribute, written to that file too.

Overrides that do nothing are said, not dropped silently: once the node exists, a warning names every
override (``-p`` or params file) that is not a parameter of the node (with the closest names), and every
params file none of whose parameters reached the node (its sections match another node name: e.g.
``ehss_plant:`` means ``/ehss_plant``, not ``/ehss/ehss_plant``; ``/**/ehss_plant`` matches any namespace).
"""
from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

EXIT_OK, EXIT_ERROR, EXIT_BAD_INPUT = 0, 1, 2

Spin = Callable[[object, object], None]


def default_spin(node, executor) -> None:
    """Spin ``executor`` (holding ``node``) until the context shuts down."""
    while node.context.ok():
        executor.spin_once(timeout_sec=0.1)


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


def print_summary(name: str, summary: dict, path: str | None = None) -> None:
    """``<name> summary: {json}`` on stdout (one line, machine-readable); also to ``path`` if given."""
    s = _jsonable(summary)
    print(f'{name} summary: ' + json.dumps(s), flush=True)
    if path:
        Path(path).write_text(json.dumps(s, indent=1) + '\n')


def params_file_problem(argv: list[str], rcl_message: str = '') -> str:
    """Which ``--params-file`` of ``argv`` does not parse, and where (file:line: reason), or ''."""
    import yaml

    files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']
    for f in files:
        p = Path(f)
        if not p.is_file():
            return f'params file {f} does not exist'
        try:
            data = yaml.safe_load(p.read_text())
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            where = f'{f}:{mark.line + 1}:{mark.column + 1}' if mark else f
            return f'params file {where}: {exc.problem or exc}'
        except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
            return f'params file {f}: {exc}'
        reason = _params_structure(data)
        if reason:
            return f'params file {f}: {reason}'
    if files and rcl_message:
        return f'params file {" / ".join(files)} refused by rcl: {_rcl_reason(rcl_message)}'
    return ''


def _file_parameters(data) -> set[tuple[str, str]]:
    """(name, repr(value)) of every parameter under any ``ros__parameters`` of a parsed params file
    (nested names dotted)."""
    names: set[tuple[str, str]] = set()

    def flat(d: dict, prefix: str) -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                flat(v, f'{prefix}{k}.')
            else:
                names.add((f'{prefix}{k}', _norm(v)))

    def walk(d) -> None:
        if not isinstance(d, dict):
            return
        for k, v in d.items():
            if k == 'ros__parameters' and isinstance(v, dict):
                flat(v, '')
            else:
                walk(v)
    walk(data)
    return names


def _norm(v) -> str:
    """A value as rcl and YAML would both spell it (1 == 1.0, tuples as lists)."""
    if isinstance(v, list | tuple):
        return '[' + ','.join(_norm(x) for x in v) + ']'
    if isinstance(v, bool) or not isinstance(v, int | float):
        return repr(v)
    return repr(float(v))


def unknown_overrides(node) -> list[str]:
    """Overrides (``-p`` or a params file) that are not parameters of ``node``: one line each."""
    import difflib

    declared = list(node.get_parameters_by_prefix(''))
    out = []
    for name in sorted(getattr(node, '_parameter_overrides', {})):
        if not node.has_parameter(name) and not name.startswith('qos_overrides.'):
            close = difflib.get_close_matches(name, declared, n=3)
            hint = f'; did you mean {", ".join(close)}?' if close else ''
            out.append(f'parameter override {name!r} is not a parameter of '
                       f'{node.get_fully_qualified_name()}: ignored{hint}')
    return out


def unused_params_files(nodes, argv: list[str]) -> list[str]:
    """The ``--params-file`` s of ``argv`` none of whose parameters reached any of ``nodes``."""
    import yaml

    reached: set[tuple[str, str]] = set()
    for n in nodes:
        reached |= {(k, _norm(p.value)) for k, p in getattr(n, '_parameter_overrides', {}).items()}
    out = []
    for f in [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']:
        try:
            data = yaml.safe_load(Path(f).read_text())
        except (OSError, yaml.YAMLError, UnicodeDecodeError):
            continue   # rcl parsed it; a file we cannot read again is not worth a second message
        names = _file_parameters(data)
        if not names:
            out.append(f'params file {f} sets no parameters (empty, or no "ros__parameters:" section)')
        elif not names & reached:
            sections = ', '.join(str(k) for k in data)
            who = ', '.join(n.get_fully_qualified_name() for n in nodes)
            out.append(f'params file {f}: none of its parameters applies to {who} (sections: {sections}); '
                       f'"/**/{nodes[0].get_name()}:" matches the node in any namespace')
    return out


def _params_structure(data) -> str:
    """rcl's layout rules: ``node: {ros__parameters: {...}}`` (node keys may be nested namespaces)."""
    if not isinstance(data, dict):
        return 'expected a mapping "<node>: {ros__parameters: {...}}" at the top level'

    def walk(d: dict, path: str) -> str:
        for k, v in d.items():
            if k == 'ros__parameters':
                if not isinstance(v, dict):
                    return f'{path}/ros__parameters must be a mapping of parameter names to values'
                continue
            if not isinstance(v, dict):
                return f'{path}/{k}: expected "ros__parameters:" under a node name, got a value {v!r}'
            reason = walk(v, f'{path}/{k}')
            if reason:
                return reason
        return ''
    return walk(data, '')


def _rcl_reason(msg: str) -> str:
    # rcl's messages end with ", at ./src/rcl/arguments.c:NNN": the user does not need rcl's source line
    return re.sub(r',? at \S+\.c:\d+', '', msg.strip()).strip()


def _init(name: str, argv: list[str], own_signals: bool = False) -> str:
    """rclpy.init; returns a reason when the command line (e.g. a params file) is refused."""
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO if own_signals else None)
    except RCLError as exc:
        return params_file_problem(argv, str(exc)) or _rcl_reason(str(exc))
    return ''


def _install_signals(get_node: Callable[[], object], on_signal: Callable[[object], None] | None) -> None:
    """SIGINT/SIGTERM/SIGHUP -> ``on_signal(node)``; without one, rclpy's SIGINT/SIGTERM handlers stay and
    SIGHUP (a closed terminal, a supervisor) is turned into SIGTERM, so every stop is a clean one."""
    import os
    import signal

    if on_signal is None:
        signal.signal(signal.SIGHUP, lambda _s, _f: os.kill(os.getpid(), signal.SIGTERM))
        return

    def handler(signum, _frame) -> None:
        node = get_node()
        if node is None:
            raise KeyboardInterrupt
        on_signal(node)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)


def _finish(name: str, node, summary) -> None:
    """Print (and save) the summary, destroy the node(s)."""
    if summary is not None:
        try:
            s = summary(node)
        except Exception as exc:  # noqa: BLE001 - the summary must not hide the real exit
            print(f'{name}: summary failed: {exc}', file=sys.stderr, flush=True)
            s = None
        if s is not None:
            print_summary(name, s, getattr(node, 'summary_path', '') or None)
    node.destroy_node()


def _construct(name: str, factory: Callable[[], object]) -> tuple[object | None, int]:
    """(node, 0), or (None, exit code) with the reason said: any exception while the node is built is
    bad start-up input (exit 2); a stop signal meanwhile is a clean stop (0)."""
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    try:
        return factory(), EXIT_OK
    except (ValueError, OSError, ParameterException) as exc:
        print(f'{name}: {exc}', file=sys.stderr, flush=True)
        return None, EXIT_BAD_INPUT
    except ExternalShutdownException:
        return None, EXIT_OK
    except Exception as exc:  # noqa: BLE001 - any construction error is bad start-up input, said
        import traceback
        if not rclpy.ok():   # SIGINT/SIGTERM during construction: a stop, not a failure
            return None, EXIT_OK
        print(f'{name}: cannot start: {type(exc).__name__}: {exc}', file=sys.stderr, flush=True)
        traceback.print_exc(file=sys.stderr)
        return None, EXIT_BAD_INPUT


def run_node(name: str, factory: Callable[[], object], spin: Spin | None = None,
             summary: Callable[[object], dict | None] | None = None, argv: list[str] | None = None,
             executor_factory: Callable[[], object] | None = None,
             on_signal: Callable[[object], None] | None = None) -> int:
    """Run one node from the command line; returns the process exit code (see the module docstring).

    ``factory()`` builds the node (or a composite with a ``nodes`` tuple) after ``rclpy.init`` (raise
    ``ValueError``/``OSError`` or an rclpy ``ParameterException`` for bad start-up input);
    ``spin(node, executor)`` runs it (default: spin the
    executor until shutdown) and may return the exit code (an int, e.g. 3 for a reader that finished on
    damaged input; None: 0); ``summary(node)`` gives the shutdown summary (a dict) or None.
    ``on_signal(node)``: SIGINT/SIGTERM call it instead of rclpy's handlers, so the context stays up while
    the spin function winds down (e.g. a node that must restore other nodes over ROS first); ``spin``
    must then return soon after. A signal before the node exists ends the run at once."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    argv = list(sys.argv if argv is None else argv)
    reason = _init(name, argv, own_signals=on_signal is not None)
    if reason:
        print(f'{name}: {reason}', file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT
    node = None
    rc = None
    _install_signals(lambda: node, on_signal)
    try:
        node, rc = _construct(name, factory)
        if node is None:
            return rc
        executor = (executor_factory or SingleThreadedExecutor)()
        nodes = tuple(getattr(node, 'nodes', (node,)))   # a composite (several nodes in one process)
        for n in nodes:
            executor.add_node(n)
            for warning in unknown_overrides(n):
                n.get_logger().warning(warning)
        for warning in unused_params_files(nodes, argv):
            nodes[0].get_logger().warning(warning)
        rc = (spin or default_spin)(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - a callback cut short by SIGINT/SIGTERM fails on a dead context
        if node is not None and node.context.ok():
            raise
    finally:
        if node is not None:
            _finish(name, node, summary)
        rclpy.try_shutdown()
    return rc if isinstance(rc, int) else EXIT_OK
