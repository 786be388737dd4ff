"""`tools/ehss record`: record the lab's topics to a rosbag2/MCAP bag (runs the installed recorder
node until Ctrl-C or --duration), show a bag's contents, or recover a bag left by a killed recorder."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

HELP = 'record topics to a rosbag2/MCAP bag (Ctrl-C stops), or --info / --recover an existing bag'
ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('-o', '--output', type=Path, default=None,
                        help='bag folder to create (default runs/rec_<UTC time>)')
    parser.add_argument('--topics', nargs='+', default=None,
                        help='topics (relative ones resolve in --namespace; default: all lab topics)')
    parser.add_argument('--all', action='store_true', help='also record every other message topic')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (0: Ctrl-C)')
    parser.add_argument('--namespace', default='/ehss', help='namespace of the rig (default /ehss)')
    parser.add_argument('--compression', choices=['zstd', 'lz4', 'none'], default='zstd',
                        help='MCAP chunk compression (default zstd)')
    parser.add_argument('--chunk-interval', type=float, default=0.5,
                        help='close a chunk after this many seconds: the most a SIGKILL can lose [s]')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag folder')
    parser.add_argument('--expect', nargs='*', default=None, metavar='TOPIC',
                        help='topics of the run: "ready" is printed once each is matched (default: the five '
                        'topics plant and controller publish; none: ready at once)')
    parser.add_argument('--nice', type=int, default=0, choices=range(0, 20), metavar='N',
                        help='lower the recorder\'s scheduling priority by N (0-19): plant, controller win')
    parser.add_argument('--info', type=Path, metavar='BAG',
                        help='print the topics and counts of BAG (checked chunk by chunk) and exit; '
                        'exit 3 if it is damaged or cut')
    parser.add_argument('--recover', type=Path, metavar='BAG',
                        help='finalise BAG left by a killed recorder, cut or damaged: keeps every intact '
                        'chunk, says what was lost, and exit')


DAMAGED = 3  #: exit code of a reader that finished on a damaged or cut bag (docs/recording.md)


def info(bag: Path) -> int:
    """Print what a bag's MCAP file really holds (like `ros2 bag info`), checked chunk by chunk;
    metadata.yaml's totals only where they agree with the file."""
    from ehss_record.bag import BagError, BagReader

    try:
        reader = BagReader(bag)
        topics = reader.topics()
    except BagError as exc:
        print(f'tools/ehss record --info: {exc}', file=sys.stderr)
        return 1
    rep = reader.report
    print(f'bag {bag}: {rep.messages} messages in {sum(f.chunks for f in rep.files)} intact chunks, '
          f'files {[f.name for f in reader.files]}')
    if rep.metadata_messages is not None and rep.metadata_messages < rep.messages:
        print(f'  (metadata.yaml lists {rep.metadata_messages}: written before the recorder stopped)')
    print(f"{'topic':<28} {'type':<32} {'messages':>9}  qos")
    for t in sorted(topics.values(), key=lambda t: t.name):
        q = t.qos[0] if t.qos else None
        qs = f'{q.reliability}/{q.durability}' if q else '-'
        print(f'{t.name:<28} {t.type:<32} {t.count:>9}  {qs}')
    for note in rep.notes():
        print(f'note: {note}')
    custom = (reader._meta or {}).get('custom_data') or {}
    if custom:
        print('custom data: ' + ', '.join(sorted(custom)))
    if rep.damaged:
        print(f'WARNING: {rep.warning()}\n  tools/ehss record --recover BAG keeps every intact chunk',
              file=sys.stderr)
        return DAMAGED
    return 0


def recover_bag(bag: Path) -> int:
    """`--recover`: finalise a killed, cut or damaged bag; say what the old file lost."""
    from ehss_record.bag import BagError, recover

    try:
        meta, rep = recover(bag)
    except (BagError, OSError) as exc:
        print(f'tools/ehss record --recover: {exc}', file=sys.stderr)
        return 1
    print(f"recovered {bag}: {meta['message_count']} messages, "
          f"{meta['duration']['nanoseconds'] * 1e-9:.3f} s")
    if rep.damaged:
        print(f'the old file was damaged; what it lost is not in the recovered bag:\n{rep.warning()}')
    for note in rep.notes():
        print(f'note: {note}')
    return 0


def run(args: argparse.Namespace) -> int:
    if args.info:
        return info(args.info)
    if args.recover:
        return recover_bag(args.recover)
    out = args.output or ROOT / 'runs' / time.strftime('rec_%Y%m%d_%H%M%S', time.gmtime())
    exe = ROOT / 'ros2_ws' / 'install' / 'ehss_record' / 'lib' / 'ehss_record' / 'recorder'
    ros = ['--ros-args', '-r', f'__ns:={args.namespace}', '-p', f'output:={out}',
           '-p', f'compression:={args.compression}', '-p', f'chunk_interval:={args.chunk_interval}',
           '-p', f'duration:={float(args.duration)}', '-p', f'overwrite:={str(args.overwrite).lower()}',
           '-p', f'all_topics:={str(args.all).lower()}']
    if args.topics:
        ros += ['-p', 'topics:=[' + ','.join(args.topics) + ']']
    if args.expect is not None:
        ros += ['-p', 'expect:=[' + ','.join(args.expect or ["''"]) + ']']
    if args.nice:
        ros += ['-p', f'nice:={args.nice}']
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOCALHOST_ONLY='1')
    from ehss_common import containment
    proc = containment.popen([str(exe), *ros], env=env)
    try:
        return containment.exit_code(proc.wait())
    except KeyboardInterrupt:  # the terminal's Ctrl-C reached the recorder too; let it finalise
        proc.send_signal(signal.SIGINT)
        return containment.exit_code(proc.wait())
