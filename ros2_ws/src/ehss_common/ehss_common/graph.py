"""What the ROS graph says about a node's own topics: other publishers of them."""
from __future__ import annotations

from collections.abc import Sequence


class PublisherWatch:
    """Watches the topics a node alone should publish (a second plant or controller in the namespace, a
    replay into a live rig): :meth:`check` returns the other publishers per topic, logs an error (with
    ``what``, the likely cause and its consequence) whenever their set changes to a non-empty one and an
    info line when they are gone.  ``conflicts`` counts the error reports.  One graph query per topic."""

    def __init__(self, node, publishers: Sequence, what: str) -> None:
        self.node = node
        self.publishers = list(publishers)
        self.what = what
        self.conflicts = 0
        self.found: dict[str, int] = {}   # topic -> other publishers, at the last check

    def check(self) -> dict[str, int]:
        """Other publishers per topic (only topics that have any)."""
        found = {}
        for pub in self.publishers:
            n = self.node.count_publishers(pub.topic_name) - 1
            if n > 0:
                found[pub.topic_name] = n
        if found != self.found:
            if found:
                self.conflicts += 1
                self.node.get_logger().error(f'{self.describe(found)}: {self.what} (#{self.conflicts})')
            else:
                topics = ', '.join(p.topic_name for p in self.publishers)
                self.node.get_logger().info(f'no other publisher of {topics} any more')
            self.found = found
        return found

    @staticmethod
    def lines(found: dict[str, int]) -> list[str]:
        """``['1 other publisher(s) of /ehss/plant_state', ...]``."""
        return [f'{n} other publisher(s) of {topic}' for topic, n in found.items()]

    @classmethod
    def describe(cls, found: dict[str, int]) -> str:
        return '; '.join(cls.lines(found))
