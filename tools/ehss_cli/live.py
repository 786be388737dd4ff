"""`tools/ehss live`: watch and steer a running rig from Foxglove and from a browser page.

Starts the installed bridge (``ros2_ws/install/ehss_live/lib/ehss_live/bridge``) at a lower priority:
a Foxglove WebSocket server on ws://127.0.0.1:8765 (open it in Foxglove or Lichtblick: "Open
connection" -> Foxglove WebSocket; layout docs/foxglove/ehss-lab.json) and the dashboard page on
http://127.0.0.1:8766/. Runs until Ctrl-C. See docs/live.md.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

HELP = 'Foxglove WebSocket bridge and live dashboard for a running rig (Ctrl-C stops)'
ROOT = Path(__file__).resolve().parents[2]
EXE = ROOT / 'ros2_ws' / 'install' / 'ehss_live' / 'lib' / 'ehss_live' / 'bridge'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--port', type=int, default=8765,
                        help='Foxglove WebSocket port (default 8765; 0 = any)')
    parser.add_argument('--http-port', type=int, default=8766,
                        help='dashboard port (default 8766; 0 = any; -1 = no dashboard)')
    parser.add_argument('--host', default='127.0.0.1',
                        help='bind address (default 127.0.0.1; anything but loopback needs --allow-remote)')
    parser.add_argument('--allow-remote', action='store_true',
                        help='allow a non-loopback --host: anyone who reaches it can watch AND steer the rig')
    parser.add_argument('--namespace', default='/ehss', help='rig namespace (default /ehss)')
    parser.add_argument('--rate', type=float, default=50.0,
                        help='samples a second forwarded per channel [Hz] (default 50: every 20th of 1 kHz)')
    parser.add_argument('--rate-for', action='append', default=[], metavar='TOPIC=HZ',
                        help='rate of one channel, e.g. --rate-for plant_state=200 (repeatable)')
    parser.add_argument('--topics', nargs='+', default=None,
                        help='topics to forward (relative ones resolve in --namespace; default: lab topics)')
    parser.add_argument('--nice', type=int, default=10, help='niceness added to the bridge (default 10)')
    parser.add_argument('--sched-idle', action='store_true',
                        help='run the bridge with SCHED_IDLE (only on CPU time nothing else wants)')


def command(args: argparse.Namespace) -> list[str]:
    """The bridge's command line for these options."""
    ros = ['--ros-args', '-r', f'__ns:={args.namespace}', '-p', f'host:={args.host}',
           '-p', f'port:={args.port}', '-p', f'http_port:={args.http_port}',
           '-p', f'allow_remote:={str(args.allow_remote).lower()}', '-p', f'rate:={float(args.rate)}']
    if args.rate_for:
        ros += ['-p', 'rates:=' + ','.join(args.rate_for)]
    if args.topics:
        ros += ['-p', 'topics:=[' + ','.join(args.topics) + ']']
    opts = ['--nice', str(args.nice)] + (['--sched-idle'] if args.sched_idle else [])
    return [str(EXE), *opts, *ros]


def run(args: argparse.Namespace) -> int:
    if not os.access(EXE, os.X_OK):
        print(f'tools/ehss live: {EXE} is not installed (run tools/setup.sh)', file=sys.stderr)
        return 1
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOCALHOST_ONLY='1')
    from ehss_common import containment
    proc = containment.popen(command(args), env=env)
    try:
        return containment.exit_code(proc.wait())
    except KeyboardInterrupt:  # the terminal's Ctrl-C reached the bridge too
        proc.send_signal(signal.SIGINT)
        return containment.exit_code(proc.wait())
