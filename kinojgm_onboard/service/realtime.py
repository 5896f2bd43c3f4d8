"""Real-time scheduling of the control path: SCHED_FIFO for the threads between odometry
in and setpoint out.

A nice value only weighs the share of a core; a FIFO thread preempts every normal thread
the moment it wakes, so a CPU-bound neighbour (a search, a logger, another program) cannot
put a tick behind it. SCHED_RESET_ON_FORK keeps whatever such a thread starts (zenoh's
runtime, worker pools) a normal thread."""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


SERVICE_REMEDY = ("a busy core may delay the control ticks. Set LimitRTPRIO={priority} in "
                  "the unit, or realtime.fifo_priority: 0 to silence this")


def make_realtime(priority: int, what: str, remedy: str = SERVICE_REMEDY) -> bool:
    """Run the calling thread at SCHED_FIFO ``priority`` (1-98); 0 leaves it as it is.

    Returns whether it took. Without RLIMIT_RTPRIO >= priority or CAP_SYS_NICE (or under a
    seccomp filter that denies it) the thread stays a normal one and says so once, with
    ``remedy`` (what it costs and how to mend it; {priority} is filled in)."""
    if priority <= 0:
        return False
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        limit = _rtprio_limit()
        log.warning("%s stays a normal thread (SCHED_FIFO %d refused: %s; RLIMIT_RTPRIO %s): "
                    "%s", what, priority, exc, limit, remedy.format(priority=priority))
        return False
    log.info("%s runs at SCHED_FIFO %d", what, priority)
    return True


def is_realtime() -> bool:
    """Whether the calling thread runs under SCHED_FIFO."""
    flag = getattr(os, "SCHED_RESET_ON_FORK", 0)
    return (os.sched_getscheduler(0) & ~flag) == os.SCHED_FIFO


def _rtprio_limit() -> str:
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    except (ImportError, AttributeError, OSError):
        return "unknown"
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)
