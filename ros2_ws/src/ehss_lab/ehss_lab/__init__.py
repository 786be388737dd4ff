"""The runtime of the ehss-hil tools and tests.

- ``runtime``: the contained ROS environment, ROS_DOMAIN_ID reservation, managed processes, installed
  executables, the machine description (standard library only: import it before rclpy).
- ``bench``: helpers the benchmarks share (figure rows, tables, result files).
- ``orchestration``: one HIL run of plant, controller and recorder processes (the demo's machinery).
- ``reproduce``: the pipeline that reruns the paper's study and writes its report.
"""
