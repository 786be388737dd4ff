"""`tools/ehss replay BAG`: republish a bag with its original timing (runs the installed replay node)."""

from __future__ import annotations

import argparse
import os
import signal
from pathlib import Path

HELP = 'replay a bag on its topics with the recorded timing (rate, loop, topic filter, /clock)'
ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', type=Path, help='rosbag2 folder or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1.0)')
    parser.add_argument('--loop', action='store_true', help='start again at the end until Ctrl-C')
    parser.add_argument('--topics', nargs='+', default=None, help='replay only these topics')
    parser.add_argument('--clock', type=float, default=0.0, metavar='HZ',
                        help='publish /clock from the bag time at HZ (for use_sim_time nodes; 0: off)')
    parser.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                        help='wait (up to 10 s) until every topic has N subscribers before starting')


def run(args: argparse.Namespace) -> int:
    exe = ROOT / 'ros2_ws' / 'install' / 'ehss_record' / 'lib' / 'ehss_record' / 'replay'
    ros = ['--ros-args', '-p', f'bag:={args.bag.resolve()}', '-p', f'rate:={float(args.rate)}',
           '-p', f'loop:={str(args.loop).lower()}', '-p', f'clock_rate:={float(args.clock)}',
           '-p', f'wait_for_subscribers:={args.wait_subscribers}']
    if args.topics:
        ros += ['-p', 'topics:=[' + ','.join(args.topics) + ']']
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOCALHOST_ONLY='1')
    from ehss_common import containment
    proc = containment.popen([str(exe), *ros], env=env)
    try:
        return containment.exit_code(proc.wait())
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGINT)
        return containment.exit_code(proc.wait())
