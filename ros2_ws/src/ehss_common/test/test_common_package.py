"""ehss_common's package tests (pure, no ROS graph; run by `colcon test` and by `tools/ehss test`): the
fixed CDR layout of ValveCommand packs bytes that rclpy deserialises to the same message."""

from rclpy.serialization import deserialize_message

from ehss_common import wire
from ehss_msgs.msg import ValveCommand


def test_valve_command_layout_round_trips_through_rclpy() -> None:
    for k, current, r, sat in ((0, 0.0, 0.0, False), (7, 1.5e-3, 0.2, True), (2**40, -0.01, -1e-3, False)):
        msg = ValveCommand(step=k, current=current, reference=r, saturated=sat)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 250_000_000
        back = deserialize_message(wire.VALVE_COMMAND.pack_msg(msg), ValveCommand)
        assert back == msg, (k, back)


def test_only_dds_receive_threads_are_raised_above_the_loop() -> None:
    """``apply_settings(fifo=True)`` raises Fast DDS's receive threads and no other thread: an event,
    Python or numba thread above a loop pinned to its CPU could starve it (a --rt plant once hung)."""
    import ctypes
    import threading

    from ehss_common import realtime

    libc = ctypes.CDLL(None)
    ready, stop, tids = threading.Barrier(5), threading.Event(), {}

    def named(name: str) -> None:
        libc.prctl(15, name.encode(), 0, 0, 0)   # PR_SET_NAME: the thread's comm, as Fast DDS names its own
        tids[name] = threading.get_native_id()
        ready.wait()
        stop.wait(10)

    names = ['dds.shm.7411', 'dds.udp.7410', 'dds.ev.0', 'dds.shm.wdog']
    threads = [threading.Thread(target=named, args=(n,)) for n in names]
    for t in threads:
        t.start()
    try:
        ready.wait()
        picked = set(realtime.receive_threads())
    finally:
        stop.set()
        for t in threads:
            t.join()
    assert {tids['dds.shm.7411'], tids['dds.udp.7410']} <= picked
    assert not picked & {tids['dds.ev.0'], tids['dds.shm.wdog'], threading.get_native_id()}
