"""Real-time scheduling for the frame path's threads (``[rig] realtime``); no threads of its own.

When a rig asks for it, each device reader and output sender raises its own thread to a
real-time policy (SCHED_FIFO at ``PRIORITY``) when it starts, and the first to succeed locks
the process's memory (``mlockall``), so that a page fault never stalls the frame path, and holds
the CPUs' wake-up latency at zero (a PM QoS request on ``/dev/cpu_dma_latency``), so that an idle
core never sleeps deeper than it can wake from at once. The rig's other threads run SCHED_FIFO
at ``BASE_PRIORITY``, below every reader: they hold the GIL at times, and a thread preempted by
the machine's other work while holding it would stall the readers. Each needs a privilege: the
priority and the lock root, ``CAP_SYS_NICE``/``CAP_IPC_LOCK``, or the limits systemd's
``LimitRTPRIO=`` and ``LimitMEMLOCK=`` grant; the wake-up latency write access to the device
(root, or the udev rule ``capd devices --udev-rules`` prints). Where the kernel refuses, capd
says so once, naming what to grant, and runs as before without it. The other threads (control,
web page, discovery, take writer) never preempt a reader: they must never delay a frame.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import resource
import struct
import threading

log = logging.getLogger("capd.realtime")

# Above every normal thread, below the kernel's own interrupt threads (priority 50) so that the
# serial and network interrupts capd waits on are still served first.
PRIORITY = 40
# Every other thread of a real-time capd: the lowest real-time priority. They never preempt a
# reader, but a busy machine's ordinary processes cannot preempt them either while they hold
# the GIL, which would stall every reader waiting for it (priority inversion through the GIL).
BASE_PRIORITY = 1
# MCL_ONFAULT (Linux 4.4): pages are locked as they are first touched rather than all at once,
# or every thread's 8 MiB stack would be made resident (half a gigabyte for a large rig).
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
# The PM QoS device: while a process holds it open with a 32-bit value written, no CPU enters an
# idle state whose exit latency (µs) is above it. An idle virtual CPU otherwise halts, and waking a
# halted one costs its reader about 1.5 ms (bench/latency.py on an idle 2-core VM: median 2.03 ms
# without, 0.52 ms with).
WAKE_LATENCY_DEVICE = "/dev/cpu_dma_latency"
WAKE_LATENCY_US = 0
HOW_TO_GRANT = "run as root, or under systemd with LimitRTPRIO=40 and LimitMEMLOCK=infinity (see systemd/capd.service)"
HOW_TO_GRANT_WAKE_LATENCY = (
    "give the capd group write access to it (capd devices --udev-rules) and DeviceAllow it (see systemd/capd.service)"
)


class RealTime:
    """Raises the calling thread to real-time priority when enabled; refusals are said once."""

    def __init__(self, enabled: bool, priority: int = PRIORITY) -> None:
        self.enabled = enabled
        self.priority = priority
        self.refused: str | None = None  # why the kernel said no, once it did
        self._memory_locked = False
        self.wake_latency_held = False
        self._lock = threading.Lock()

    def promote_current_thread(self) -> bool:
        """Give the calling thread SCHED_FIFO at ``priority`` (and lock memory the first time);
        whether the thread now runs real-time."""
        if not self.enabled:
            return False
        with self._lock:
            if self.refused is not None or not self._set_fifo(self.priority):
                return False
            if not self._memory_locked:
                self._memory_locked = True
                problem = lock_memory()
                if problem is not None:
                    log.warning("realtime: memory not locked (%s); threads run real-time all the same", problem)
                self._hold_wake_latency()
            return True

    def promote_process(self) -> bool:
        """Put the calling thread at ``BASE_PRIORITY`` (SCHED_FIFO), so that the threads it starts
        from now on inherit it; whether it did. Called once, before the rig's threads start."""
        if not self.enabled:
            return False
        with self._lock:
            if self.refused is not None:
                return False
            return self._set_fifo(BASE_PRIORITY)

    def _set_fifo(self, priority: int) -> bool:
        """Put the calling thread at SCHED_FIFO ``priority``; refused (said once), False."""
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            self._refuse(f"real-time priority refused ({exc.strerror})")
            return False
        return True

    def _hold_wake_latency(self) -> None:
        """Keep every CPU ready to wake at once for as long as capd runs; refused, said once.

        The descriptor is never closed: the kernel drops the request when it is, at exit."""
        try:
            descriptor = os.open(WAKE_LATENCY_DEVICE, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            log.warning(
                "realtime: CPU wake-up latency not held (%s: %s); threads run real-time all the same, "
                "an idle core may take a millisecond to wake: %s",
                WAKE_LATENCY_DEVICE,
                exc.strerror,
                HOW_TO_GRANT_WAKE_LATENCY,
            )
            return
        os.write(descriptor, struct.pack("=i", WAKE_LATENCY_US))
        self.wake_latency_held = True

    def _refuse(self, reason: str) -> None:
        self.refused = reason
        log.warning("realtime: %s; running at normal priority: %s", reason, HOW_TO_GRANT)


def lock_memory() -> str | None:
    """Lock the process's pages, present and future, into RAM; None, or why not.

    Refused up front when the locked-memory limit is finite and capd is not root: with
    ``MCL_FUTURE`` a limit reached later would make allocations fail instead of the lock."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft != resource.RLIM_INFINITY and os.geteuid() != 0:
        return f"the locked-memory limit is {soft} bytes, not unlimited"
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
        return os.strerror(ctypes.get_errno())
    return None
