"""ehss_record's package tests (pure, no ROS graph; run by `colcon test` and by `tools/ehss test`): a bag
written by BagWriter reads back with every message, in order, decoded to what was written."""

from pathlib import Path

from ehss_msgs.msg import ValveCommand
from ehss_record.bag import BagReader, BagWriter, read_metadata


def test_bag_round_trip(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag, {'/ehss/valve_command': ('ehss_msgs/msg/ValveCommand', None)}) as w:
        for k in range(50):
            w.write('/ehss/valve_command', ValveCommand(step=k, current=1e-4 * k), k * 1_000_000)
    assert read_metadata(bag)['message_count'] == 50
    got = [(raw.log_time, msg.step, msg.current) for raw, msg in BagReader(bag).decoded()]
    assert got == [(k * 1_000_000, k, 1e-4 * k) for k in range(50)]
