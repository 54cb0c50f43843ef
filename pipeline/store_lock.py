"""The ingest lock: one `prism-data ingest` writing a clip at a time.

Two ingest runs writing the same clips of one store would both delete and rewrite each other's
half-written groups (Zarr does not guard concurrent writers). Each run therefore holds a lock
file, `STORE/locks/ingest-<host>-<pid>-<token>.lock`, for as long as it writes; the file
records the run (pid, host, start time, command) and the ids of the clips it is about to
write. A run whose clips overlap a live run's is refused before it writes anything, with one
line naming the store and the other run's lock file. Runs whose clips do not overlap, as the
jobs of `--shard K/N` (each writes its own clips) or ingests of two datasets into one store,
hold their locks side by side.

Why a file per run and `fcntl.flock`: a lock is live exactly while its owner's open file
holds the kernel lock, so the lock of a run that was killed (kill -9, a lost machine whose
file system releases its locks) is recognised as stale and removed by the next run, with no
guess from process ids (which cannot be checked across machines or pid namespaces). The file
is written, locked, then renamed into place, so a lock that another run can see always has its
contents. Two overlapping runs that start at the same instant both see each other and both
refuse: neither writes, and a rerun of one succeeds. On a file system without file locking
the run goes on with a warning: concurrent runs are then not detected. Across machines the
lock is as good as the shared file system's locks (NFSv4 carries them; an NFS mount with
`local_lock=flock` does not, and jobs there must write disjoint clips, as --shard jobs do).
"""

from __future__ import annotations

import errno
import json
import logging
import os
import socket
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

from prism.core.errors import InputError

log = logging.getLogger(__name__)

LOCK_FOLDER = "locks"
#: Errors of flock on a file system that does not lock files (some network mounts).
_NO_LOCKING = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)


class StoreLockedError(InputError):
    """Another live run holds a lock on clips this run would write."""


def _try_flock(fd: int) -> bool:
    """Take the exclusive lock of `fd` without waiting: True when taken, False when held."""
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _holder(path: Path) -> dict:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def _live_conflict(path: Path, clips: set[str]) -> tuple[dict, list[str]] | None:
    """(the holder's record, clips shared with `clips`) when `path` is a live lock on some of
    `clips`; None when it is held on other clips only, or stale (then it is removed)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:  # released meanwhile
        return None
    try:
        if _try_flock(fd):  # nobody holds it: its run is gone
            path.unlink(missing_ok=True)
            log.info("removed the stale ingest lock %s", path)
            return None
        record = _holder(path)
        theirs = record.get("clips")
        # A record that cannot be read is taken to cover every clip: refusing is the safe side.
        shared = sorted(clips) if not isinstance(theirs, list) else sorted(clips & set(map(str, theirs)))
        return (record, shared) if shared else None
    finally:
        os.close(fd)


def _refusal(store: Path, lock: Path, record: dict, shared: list[str]) -> StoreLockedError:
    started = record.get("started")
    since = time.strftime(" since %Y-%m-%d %H:%M:%S", time.localtime(started)) if isinstance(started, (int, float)) else ""
    who = f"pid {record.get('pid', '?')} on {record.get('host', '?')}{since}"
    return StoreLockedError(store, f"another ingest ({who}) is writing {len(shared)} of the same clips "
                                   f"(first {shared[0]}) and holds the lock {lock}; wait for it to finish "
                                   "(the lock goes with it), or ingest other clips (--shard)")


@contextmanager
def ingest_lock(store_path: str | Path, clip_ids: Sequence[str]) -> Iterator[Path | None]:
    """Hold the store's ingest lock on `clip_ids` for the block; yields the lock file (None
    where the file system cannot lock).

    Raises:
        StoreLockedError: naming the store and the other run's lock file, when a live run
            holds a lock on any of `clip_ids`. Nothing is written to the store then.
    """
    store = Path(store_path)
    clips = set(map(str, clip_ids))
    folder = store / LOCK_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    name = f"ingest-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    own = folder / f"{name}.lock"
    partial = folder / f".{name}.partial"
    record = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
              "command": " ".join(sys.argv), "clips": sorted(clips)}
    # Written and closed first, then held through a read-only descriptor: a file open for
    # writing would stop the file system being remounted read-only (`mount -o remount,ro`) for
    # as long as the run lasts. Nobody else opens a .partial file, so the lock is taken at once.
    try:
        partial.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    except OSError:  # a full disk, say: reported by the caller's error policy, naming the file
        partial.unlink(missing_ok=True)
        raise
    fd = os.open(partial, os.O_RDONLY)
    try:
        _try_flock(fd)
    except OSError as exc:
        os.close(fd)
        partial.unlink(missing_ok=True)
        if exc.errno not in _NO_LOCKING:
            raise
        log.warning("%s: the file system cannot lock files; concurrent ingests into this store are not "
                    "detected", store)
        yield None
        return
    try:
        os.replace(partial, own)  # visible only now, complete and locked
        for other in sorted(folder.glob("ingest-*.lock")):
            if other != own:
                conflict = _live_conflict(other, clips)
                if conflict is not None:
                    raise _refusal(store, other, *conflict)
        yield own
    finally:
        # Removed while still locked, so no other run can take it for a stale one meanwhile.
        # A store that turned read-only keeps the file: unlocked once closed, the next run
        # removes it as stale, and the run's own error is the one to report.
        for path in (own, partial):
            try:
                path.unlink(missing_ok=True)
            except OSError as exc:
                log.warning("could not remove the ingest lock %s (%s); the next run removes it", path,
                            exc.strerror or exc)
        os.close(fd)
