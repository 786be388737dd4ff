"""Declared parameters of the recorder and the replay node: one ``Spec`` table each (pure, no rclpy;
``ehss_common.params``). docs/recording.md shows both tables as ``TABLE.markdown()`` prints them.

Every recorder parameter except ``drain_period`` is read-only: the recorder reads it once, at start-up
(``drain_period`` can be changed while recording, e.g. to trade CPU for latency). Every replay parameter
is read-only. Start-up values are validated per value and across values (``_recorder_cross``).
"""
from __future__ import annotations

from collections.abc import Mapping

from ehss_common.params import ParamTable, Spec

#: what the lab publishes (relative names resolve in the node's namespace, default /ehss; fmu_outputs only
#: with an FMU plant, docs/fmu.md)
LAB_TOPICS = ['joint_states', 'plant_state', 'valve_command', 'reference', 'controller_state', '/clock',
              'fmu_outputs']
#: the topics every run of the lab publishes (both plant modes; /clock only in lockstep): the recorder
#: says "ready" once each of them is matched (parameter ``expect``)
RUN_TOPICS = ['joint_states', 'plant_state', 'valve_command', 'reference', 'controller_state']
COMPRESSIONS = ('zstd', 'lz4', 'none')
#: how the recorder takes its messages (see recorder_node._Loop)
LOOPS = ('drain', 'events', 'single')
#: [Hz] the lab's fastest topic rate (one message per plant tick): what a drain period must be able to hold
LAB_RATE_HZ = 1000.0


def _recorder_cross(v: Mapping[str, object]) -> str:
    """Rules across the recorder's parameters ('' when they hold)."""
    if not [t for t in v['topics'] if t] and not v['all_topics']:
        return 'topics is empty and all_topics is false: nothing to record'
    held = v['drain_period'] * LAB_RATE_HZ
    if v['executor'] == 'drain' and v['queue_depth'] < held:
        return (f"queue_depth {v['queue_depth']} cannot hold the {held:g} messages a "
                f"{LAB_RATE_HZ:g} Hz topic sends in one drain_period of {v['drain_period']:g} s "
                f"(raise queue_depth or lower drain_period)")
    return ''


RECORDER = ParamTable([
    Spec('output', '', 'bag folder to create (empty: bags/rec_<UTC time>)', read_only=True),
    Spec('topics', list(LAB_TOPICS), "topics to record (relative names resolve in the node's namespace; "
         "[''] with all_topics: only what appears)", read_only=True),
    Spec('expect', list(RUN_TOPICS), 'topics that make up the run: "ready" is printed once each is matched '
         "(['']: at once)", read_only=True),
    Spec('all_topics', False, 'also record every other message topic that appears', read_only=True),
    Spec('compression', 'zstd', 'chunk compression', choices=COMPRESSIONS, read_only=True),
    Spec('chunk_interval', 0.5, 'close a chunk after this long (bounds what SIGKILL loses)', 's', 0.01, 60.0,
         read_only=True),
    Spec('chunk_size', 1 << 20, 'close a chunk at this many uncompressed bytes', 'bytes', 1024, 1 << 30,
         read_only=True),
    Spec('overwrite', False, 'replace an existing bag folder', read_only=True),
    Spec('duration', 0.0, 'stop after this long (0: until SIGINT/SIGTERM)', 's', 0.0, 1e7, read_only=True),
    Spec('queue_depth', 10000, 'subscription queue depth (keep-last): how many messages per topic may wait '
         'between two wake-ups or while the recorder is starved of CPU (10 s at 1 kHz)', 'messages', 1,
         1_000_000, read_only=True),
    Spec('reliability', 'match', "subscriptions' QoS reliability: match = the publishers' (best effort if "
         'any publisher is, else reliable: a reliable writer re-sends what a starved recorder missed, e.g. '
         'in a lockstep burst); best_effort = always (a reliable writer then keeps no acknowledgement state '
         'and arms no per-sample timer for the recorder: the realtime demo uses it; losses show as step '
         'gaps)',
         choices=('match', 'best_effort'), read_only=True),
    Spec('executor', 'drain', 'drain: wake every drain_period and take every queued message (least CPU); '
         'events: rclpy EventsExecutor, a wake-up per message; single: SingleThreadedExecutor',
         choices=LOOPS, read_only=True),
    Spec('drain_period', 0.02, 'executor drain: time between two wake-ups (queue_depth must hold what '
         'arrives meanwhile; may be changed while recording)', 's', 0.001, 1.0),
    Spec('nice', 0, "lower the recorder's scheduling priority by this much (os.nice; 0: unchanged), so that "
         'plant and controller win the CPU', '', 0, 19, read_only=True),
    Spec('plant_node', 'ehss_plant', 'plant node whose model parameters are stored in the bag for '
         're-simulation (empty: none)', read_only=True),
], cross=_recorder_cross)


def _bag_given(value: object) -> str | None:
    return None if value else 'bag is required (-p bag:=PATH)'


REPLAY = ParamTable([
    Spec('bag', '', 'bag folder (or .mcap file) to replay (required)', read_only=True, check=_bag_given),
    Spec('rate', 1.0, 'replay speed factor (2.0 = twice as fast)', '', 0.001, 1000.0, read_only=True),
    Spec('loop', False, 'start again at the end until stopped', read_only=True),
    Spec('topics', [''], "topics to replay (['']: all)", read_only=True),
    Spec('clock_rate', 0.0, 'publish /clock from the bag time at this rate (0: off)', 'Hz', 0.0, 10000.0,
         read_only=True),
    Spec('wait_for_subscribers', 0, 'before replaying, wait until each topic has this many subscribers',
         '', 0, 1000, read_only=True),
    Spec('wait_timeout', 10.0, 'give up waiting for subscribers after this long (then replay anyway)', 's',
         0.0, 3600.0, read_only=True),
])
