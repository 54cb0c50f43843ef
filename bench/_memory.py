"""Peak memory of the current process, for benchmarks that run each case in a fresh process."""

from __future__ import annotations

import resource


def peak_rss_bytes() -> int:
    """The peak resident set size of this process's own image, bytes.

    Linux's `getrusage(RUSAGE_SELF).ru_maxrss` is no use in a child process: the kernel keeps
    the largest RSS of the process across `exec`, so a child forked from a 400 MB benchmark
    reports at least 400 MB whatever it does itself (multiprocessing's spawn and subprocess
    both fork, then exec). `VmHWM` in /proc/self/status belongs to the image running now.
    Elsewhere (no /proc), `ru_maxrss` it is (KiB on Linux, bytes on macOS).
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    import sys
    return peak if sys.platform == "darwin" else peak * 1024
