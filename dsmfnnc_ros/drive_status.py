"""
The controller's view of the drive's status topic before its first value: matched but silent is 'not yet on'.

The bridge publishes ``~/drive_enabled`` latched from its start, so its value comes right after the match; but the
joint states, another topic of the same node, can reach the controller first.  Until the drive is first on, the
plant may be held (a drive waiting for its first command; the HIL stand-in holds x0 until then), and the model filter
run on those states predicts a free plant: issue 19's 0.6-0.9 N pulses at rest after the release.  So a drive-status
publisher that is matched and has not spoken yet counts as 'not yet on' (``ControlLoop.set_actuator_pending``) until
it speaks, for at most ``DRIVE_STATUS_WAIT_S``.  No control arithmetic here; rclpy-free (the subscription duck-typed).
"""
from __future__ import annotations

DRIVE_STATUS_WAIT_S = 2.0
"""How long a matched drive-status publisher may stay silent before the controller runs as if there were none (s)."""


class DriveStatusWatch:
    """
    Poll the drive-status subscription's matched publishers at each take of the states, until a status came.

    ``poll(now_ns)`` costs one ``get_publisher_count`` (0.7 us here) while nothing came, nothing after.  A publisher
    that stays silent for ``wait_s`` (one that publishes on changes only; a latched one would have delivered its value
    at the match) is ignored, with one WARN, until it speaks: the loop runs as without a drive status.
    """

    def __init__(self, subscription, loop, logger, topic: str, wait_s: float = DRIVE_STATUS_WAIT_S):
        self._sub = subscription
        self._loop = loop
        self._logger = logger
        self._topic = topic
        self._wait_ns = int(wait_s * 1e9)
        self._since_ns: int | None = None      # when the silent publisher was first seen matched
        self._gave_up = False

    def follow(self, loop) -> None:
        """Mark ``loop``'s drive status from now on (the loop a live switch handed over to)."""
        self._loop = loop

    def poll(self, now_ns: int) -> None:
        """Mark the loop's drive status pending while a publisher is matched and silent (steady or ROS clock, ns)."""
        loop = self._loop
        if self._gave_up or loop.actuator_enabled is not None:
            return
        if self._since_ns is None:
            if self._sub.get_publisher_count() > 0 and loop.set_actuator_pending(True):
                self._since_ns = now_ns
                self._logger.info(f'the drive status on {self._topic} has a publisher and has not come yet: the drive '
                                  'is taken as not enabled (yet) until it does')
            return
        if now_ns - self._since_ns > self._wait_ns:
            self._gave_up = True
            loop.set_actuator_pending(False)
            self._logger.warning(f'the drive status on {self._topic} has a publisher that said nothing in '
                                 f'{self._wait_ns * 1e-9:g} s: running as without a drive status until it speaks')
