"""ehss_common: what every ehss-hil node shares (docs/common.md).

- ``params`` (pure): ``Spec`` rows and ``ParamTable`` (validation, YAML, docs table).
- ``parameters`` (rclpy): ``descriptor``, ``declare`` (start-up values, ``StartupError``), ``watch``
  (run-time validation, all-or-nothing).
- ``qos``: ``lab_qos`` for the per-tick topics, ``QOS_SPECS``, ``latched_qos``.
- ``node_main``: ``run_node`` -- the one ``main()`` of every node (exit codes 0 / 1 / 2).
- ``rcl``: the wait-set / raw-take / raw-publish wrapper (the only use of rclpy internals).
- ``cdr`` (pure), ``wire``: fixed-layout CDR pack/unpack of the lab's per-tick messages.
- ``realtime``, ``stats``: loop helpers (real-time settings, deadline sleep, heap freeze, JIT ledger,
  sample rings).
"""
