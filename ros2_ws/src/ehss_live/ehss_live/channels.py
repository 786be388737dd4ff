"""What the live bridge forwards, and how often (pure: no rclpy).

Each forwarded ROS topic becomes one Foxglove channel with the topic's name, schema encoding
``ros2msg`` (the full .msg text with its dependencies, as rosbag2 writes it) and message encoding
``cdr`` (the bytes a raw subscription receives, trimmed to their exact CDR length). The lab's 1 kHz
topics are **decimated per channel**: the bridge keeps a one-sample reader cache per topic and takes
the newest sample at the channel's rate, so samples it does not forward never reach Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: topics forwarded by default (relative names resolve in the rig's namespace, default /ehss)
LAB_TOPICS = ['plant_state', 'joint_states', 'valve_command', 'reference', 'controller_state',
              '/diagnostics', '/clock']
#: types of the lab's topics (the graph's type wins when a publisher tells it)
LAB_TYPES = {
    'plant_state': 'ehss_msgs/msg/PlantState',
    'joint_states': 'sensor_msgs/msg/JointState',
    'valve_command': 'ehss_msgs/msg/ValveCommand',
    'reference': 'ehss_msgs/msg/Reference',
    'controller_state': 'ehss_msgs/msg/ControllerState',
    'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    'clock': 'rosgraph_msgs/msg/Clock',
}
DEFAULT_RATE_HZ = 50.0   #: samples per second forwarded per channel (each 1 kHz topic: every 20th)
MAX_RATE_HZ = 1000.0     #: the lab's tick rate: a higher channel rate forwards nothing more
LOOP_CHANNEL = 'live/loop'  #: relative name of the derived loop-counter channel (JSON)


def resolve(name: str, namespace: str) -> str:
    """Absolute topic name of ``name`` in ``namespace`` (``/ehss`` + ``plant_state``)."""
    if name.startswith('/'):
        return name
    ns = namespace.rstrip('/')
    return f'{ns}/{name}' if ns else f'/{name}'


def parse_rate(text: str) -> float:
    """A channel rate [Hz] from text; ``ValueError`` with a reason when it is not in (0, 1000]."""
    try:
        hz = float(text)
    except ValueError:
        raise ValueError(f'rate {text!r} is not a number of Hz') from None
    if not math.isfinite(hz) or hz <= 0.0 or hz > MAX_RATE_HZ:
        raise ValueError(f'rate {text!r} must be in (0, {MAX_RATE_HZ:g}] Hz')
    return hz


def parse_rates(items: list[str], namespace: str) -> dict[str, float]:
    """Per-topic rates from ``TOPIC=HZ`` items (``plant_state=200``); topics resolved in ``namespace``."""
    out: dict[str, float] = {}
    for item in items:
        topic, sep, hz = item.partition('=')
        if not sep or not topic.strip():
            raise ValueError(f'per-topic rate {item!r} is not of the form TOPIC=HZ')
        out[resolve(topic.strip(), namespace)] = parse_rate(hz.strip())
    return out


def default_type(topic: str) -> str | None:
    """The lab's type of a topic by its last name component (None for other topics)."""
    return LAB_TYPES.get(topic.rstrip('/').rsplit('/', 1)[-1])


@dataclass
class Decimator:
    """Due times of one channel at ``rate_hz`` on a monotonic clock [ns].

    ``due(now)`` is true at most once per period; a late poll does not make the next one early
    (the grid restarts from the late poll), so a stalled bridge never bursts to catch up.
    """

    rate_hz: float
    next_ns: int = 0
    period_ns: int = field(init=False)

    def __post_init__(self) -> None:
        self.period_ns = int(round(1e9 / self.rate_hz))

    def due(self, now_ns: int) -> bool:
        if now_ns < self.next_ns:
            return False
        nxt = self.next_ns + self.period_ns
        self.next_ns = nxt if nxt > now_ns else now_ns + self.period_ns
        return True

    def wait_ns(self, now_ns: int) -> int:
        """Nanoseconds until the next due time (0 when due)."""
        return max(0, self.next_ns - now_ns)
