"""The lab's QoS profiles, in one place.

Every per-tick topic of the lab (``plant_state``, ``valve_command``, ``joint_states``, ``reference``,
``controller_state``, ``/clock``) uses ``lab_qos``: reliable (or best effort), keep-last ``depth``,
volatile. The depth is a trade: a reliable keep-last writer drops samples a subscriber has not
acknowledged once ``depth`` are queued (readers acknowledge from their DDS receive thread, so what counts
is how long a reader's whole process may be off the CPU): with depth 10 a HIL evaluator lost lockstep
states (11 of 501), with 64 a realtime recorder lost 48 samples in one of three 20 s runs. But a deep
writer history costs the writers on every send (perf: Fast DDS history searches and lock waits): at 10000 (the
demo's setting until 2026-12-22) the realtime plant's period error p99 was 0.4-0.8 ms and 0.7-1.1 % of
the answers late or missing, at 16-256 0.04-0.2 ms and 0.1-0.3 % (interleaved runs; docs/plant.md,
"Writer history depth"). ``DEFAULT_DEPTH`` = 256 (0.26 s at
1 kHz). ``QOS_SPECS`` are the start-up parameters the plant and controller nodes declare to set
it, and ``qos_subscription_reliability``: the reliability of their own subscriptions to those topics
(``lab_sub_qos_from``). Its default is reliable. Best effort was the default for a day (issue 25): a
best-effort reader matches a reliable or a best-effort writer, and a reliable writer with no reliable
reader sends no heartbeats, gets no acknowledgements and arms no per-reader timer (Fast DDS restarts a
NACK-suppression timer on its event thread for every sample and every reliable remote reader: one
wake-up per sample and reader, docs/plant.md "Fewer wake-ups per tick"), which saves 2-5 % of a core per
process; but in the interleaved realtime bench on a quiet 2-vCPU VM (2026-12-24) the best-effort loop
lost 16-54 answers per 20 s run against 7-14 with reliable readers (on time 99.20-99.58 % against
99.60-99.88 %): a best-effort sample that does not get through is gone, a reliable one is sent again.
The writers are reliable either way, so an external reliable subscriber (``ros2 topic echo``, a user's
controller) matches and is served reliably.
``latched_qos`` is for state that a late joiner must still get (the nodes' ``ready`` reports): reliable,
transient local, keep-last 1 per writer.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .params import Spec

DEFAULT_DEPTH = 256
RELIABILITIES = ('reliable', 'best_effort')

QOS_SPECS: tuple[Spec, ...] = (
    Spec('qos_reliability', 'reliable', 'QoS reliability of the per-tick lab topics', choices=RELIABILITIES,
         read_only=True),
    Spec('qos_subscription_reliability', 'reliable', "QoS reliability of this node's subscription to the "
         'per-tick lab topic it answers (reliable: a sample that does not arrive is sent again; best_effort '
         'spares the publisher per-sample acknowledgements and timer wake-ups, but lost 2-5x more answers in '
         'the realtime bench; a loss is counted: missing answers, lockstep republish)', choices=RELIABILITIES,
         read_only=True),
    Spec('qos_depth', DEFAULT_DEPTH, 'QoS history depth of the per-tick lab topics (256 = 0.26 s at 1 kHz: '
         'a reliable writer keeps that many samples a subscriber has not acknowledged; deeper costs the '
         'realtime loop time on every send)', lo=1, hi=10000, read_only=True),
)


def lab_qos(reliability: str = 'reliable', depth: int = DEFAULT_DEPTH) -> QoSProfile:
    """QoS of the per-tick lab topics: keep-last ``depth``, volatile, reliable or best effort."""
    if reliability not in RELIABILITIES:
        raise ValueError(f'qos reliability must be one of {RELIABILITIES}, got {reliability!r}')
    rel = ReliabilityPolicy.RELIABLE if reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=rel,
                      durability=DurabilityPolicy.VOLATILE)


def lab_qos_from(values: dict) -> QoSProfile:
    """``lab_qos`` from a node's declared ``qos_reliability`` / ``qos_depth`` values (its publishers)."""
    return lab_qos(str(values['qos_reliability']), int(values['qos_depth']))


def lab_sub_qos_from(values: dict) -> QoSProfile:
    """``lab_qos`` of a node's subscriptions to the per-tick topics: ``qos_subscription_reliability``,
    ``qos_depth``."""
    return lab_qos(str(values['qos_subscription_reliability']), int(values['qos_depth']))


#: reader depth for a latched topic several nodes write (``<ns>/ready``): keep-last applies across writers
#: (one instance), so a depth-1 reader keeps only the newest writer's sample of those arriving between two
#: takes -- the composed rig publishes the plant's and the controller's report back to back
LATCHED_READER_DEPTH = 10


def latched_qos(depth: int = 1) -> QoSProfile:
    """Reliable, transient local, keep-last ``depth``: a subscriber that joins later still gets each writer's
    last sample.  Writers keep 1; readers of a topic with several writers use ``LATCHED_READER_DEPTH``."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
