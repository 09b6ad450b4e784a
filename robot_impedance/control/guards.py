"""Input guards shared by the node cores (pure: no rclpy, no message types).

:class:`Refusals` counts one kind of refused input and logs it throttled (the first
of a burst, then at most once per ``period`` seconds with the count since).

:class:`StampGuard` orders one stamped input stream. Each stamp is classified
against the last accepted stamp and the newest trusted time the caller gives:

* ``NEW``: newer than the last accepted one and not more than ``max_lead`` ahead of
  the trusted time; it becomes the last accepted stamp;
* ``DUPLICATE``: equal to the last accepted stamp (the first message is kept, the
  second counted);
* ``STALE``: older than the last accepted stamp (counted, dropped);
* ``FUTURE``: more than ``max_lead`` ahead of the trusted time (refused, counted;
  a future stamp never becomes the reference that later real stamps are compared
  with);
* ``RESYNC``: the ``resync_after``-th consecutive refused stamp (stale or future),
  each newer than the refused one before it: the stream has a new time line (a
  simulator restarted from t = 0, a stamp that slipped through as the very first
  one, a robot that resumed after a pause); it is accepted as the new reference
  instead of freezing the node for good.

The trusted time is the caller's: the node clock where it is the stream's time base,
else the newest accepted stamp of the stream the input belongs to (the simulator's
state stream in lockstep); a stream's own last accepted stamp bounds it too (a
state more than ``max_lead`` after the one before it is refused). ``None`` trusts
nothing yet (the first stamp is taken).

:func:`admit_state` is the joint_states prologue every node core shares (controller,
observer, supervisor): a state's stamp classified by its StampGuard, a re-sent
answered state told apart from one to drop, a future one refused with its reason.
"""
from __future__ import annotations

import time

__all__ = ['Refusals', 'StampGuard', 'NEW', 'DUPLICATE', 'STALE', 'FUTURE', 'RESYNC', 'RESEND', 'admit_state',
           'quat_norm_error']

NEW, DUPLICATE, STALE, FUTURE, RESYNC = 'new', 'duplicate', 'stale', 'future', 'resync'
RESEND = 'resend'    # admit_state: a re-sent state already answered (the same answer again)


class Refusals:
    """A counted, throttled-logged kind of refused input. ``log`` is a callable
    taking one message string (e.g. a node logger's ``error``), or None."""

    def __init__(self, log, what: str, period: float = 1.0, clock=time.monotonic):
        self._log, self.what, self._period, self._clock = log, what, period, clock
        self.count = 0
        self.last_reason = ''
        self._since = 0
        self._last = -1e18

    def __call__(self, reason: str) -> None:
        self.count += 1
        self._since += 1
        self.last_reason = reason
        now = self._clock()
        if now - self._last >= self._period:
            extra = f' ({self._since} since last report)' if self._since > 1 else ''
            if self._log is not None:
                self._log(f'{self.what}: {reason}{extra}')
            self._last, self._since = now, 0


class StampGuard:
    """See the module docstring. Stamps in ns; ``max_lead_ns`` ≥ 0."""

    def __init__(self, max_lead_ns: int, resync_after: int):
        self.max_lead_ns = int(max_lead_ns)
        self.resync_after = int(resync_after)
        self.last = None            # the last accepted stamp
        self.duplicates = 0
        self.stale = 0
        self.future = 0
        self.resyncs = 0
        self._run = 0               # consecutive refused stamps of one coherent new time line
        self._run_last = None

    def configure(self, max_lead_ns: int, resync_after: int) -> None:
        self.max_lead_ns, self.resync_after = int(max_lead_ns), int(resync_after)

    def peek(self, stamp: int) -> str:
        """``DUPLICATE`` / ``STALE`` against the last accepted stamp, else ``NEW``
        (nothing counted, nothing changed)."""
        if self.last is None or stamp > self.last:
            return NEW
        return DUPLICATE if stamp == self.last else STALE

    def check(self, stamp: int, trusted_ns: int | None = None, *, own: bool = True) -> str:
        """Classify ``stamp`` and count it; a ``NEW`` or ``RESYNC`` stamp becomes
        the last accepted one. The lead is measured from the earlier of
        ``trusted_ns`` and (with ``own``) the stream's own last accepted stamp."""
        # (`peek` and the earlier reference inline: a call and a list less, ~0.5 µs a state)
        last = self.last
        if last is None or stamp > last:
            kind = NEW
        elif stamp == last:
            self.duplicates += 1
            return DUPLICATE
        else:
            kind = STALE
        ref = trusted_ns
        if own and last is not None and (ref is None or last < ref):
            ref = last
        if kind == NEW and (ref is None or stamp <= ref + self.max_lead_ns):
            self._run, self._run_last = 0, None
            self.last = stamp
            return NEW
        if kind == NEW:
            kind = FUTURE
            self.future += 1
        else:
            self.stale += 1
        if self._run_last is not None and stamp > self._run_last:
            self._run += 1
        else:
            self._run = 1
        self._run_last = stamp
        if self._run >= self.resync_after:
            self._run, self._run_last = 0, None
            self.last = stamp
            self.resyncs += 1
            return RESYNC
        return kind

    def forget(self) -> None:
        """No reference any more (a reset): the next stamp is taken."""
        self.last = None
        self._run, self._run_last = 0, None


def admit_state(guard: StampGuard, stamp: int, trusted_ns: int | None, answered: int, refused: Refusals,
                max_stamp_lead: float) -> str | None:
    """A joint state stamped ``stamp`` through the stream's ``guard`` (trusted time
    ``trusted_ns``: the node clock, or None): ``NEW`` or ``RESYNC`` (use it),
    ``RESEND`` (a duplicate of ``answered``, the last answered stamp: the same answer
    again) or None (dropped: older, a duplicate of a state not answered, or more than
    ``max_stamp_lead`` [s] ahead of the newest trusted time, refused through
    ``refused`` with that reason)."""
    kind = guard.check(stamp, trusted_ns)
    if kind == DUPLICATE:
        return RESEND if stamp == answered else None
    if kind == STALE:
        return None
    if kind == FUTURE:
        refused(f'stamp {stamp * 1e-9:.6f} s is more than max_stamp_lead {max_stamp_lead} s ahead of the newest '
                'trusted time')
        return None
    return kind


def quat_norm_error(quat) -> float:
    """| ‖q‖ − 1 | of a quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in quat)
    return abs((x * x + y * y + z * z + w * w) ** 0.5 - 1.0)
