"""Content hashes of a clip's source files, and a cheap signature to avoid re-hashing.

`content_hash` reads every byte (sha256 over each file's name and content, in order); it is
what a clip's `source_hash` records. Re-reading a whole dataset on every rerun to prove that
nothing changed would cost as much as ingesting it again, so `stat_signature` (names, sizes,
modification times) is recorded too: when it is unchanged the stored hash is trusted, and only
when it differs is the content hashed again (a file touched but not changed is not "changed").
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Iterable

from prism.core.errors import InputError

_BLOCK = 4 << 20


def _common_root(files: list[Path]) -> Path:
    if len(files) == 1:
        return files[0].parent
    return Path(os.path.commonpath([str(f) for f in files]))


def content_hash(files: Iterable[str | Path]) -> str:
    """sha256 over (name relative to the files' common folder, size, content) of each file, in order.

    Raises:
        InputError: a file cannot be read.
    """
    files = [Path(f) for f in files]
    root = _common_root(files) if files else Path(".")
    digest = hashlib.sha256()
    for path in files:
        try:
            with open(path, "rb") as handle:
                digest.update(f"{path.relative_to(root).as_posix()}\0{os.fstat(handle.fileno()).st_size}\0".encode())
                while block := handle.read(_BLOCK):
                    digest.update(block)
        except OSError as exc:
            raise InputError(path, f"cannot read ({exc.strerror or exc})") from None
    return digest.hexdigest()


def stat_signature(files: Iterable[str | Path]) -> str:
    """sha256 over (path, size, modification time in ns) of each file: changes when any file does.

    Raises:
        InputError: a file is missing.
    """
    digest = hashlib.sha256()
    for f in files:
        try:
            st = os.stat(f)
        except OSError as exc:
            raise InputError(f, f"cannot read ({exc.strerror or exc})") from None
        digest.update(f"{Path(f).resolve()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()
