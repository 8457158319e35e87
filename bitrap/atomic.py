"""Atomic file writes: a killed run or a bad input never leaves half a file behind.

Every output of the package (checkpoints, reports, tables, samples, exported models) is written
to a hidden temporary name next to its target and renamed over it only once it is complete. On an
error the temporary file is removed and the target keeps its previous content.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path to write instead of ``path``; it replaces ``path`` when the block
    succeeds and is deleted when it raises. Parent folders are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        # Still present only on failure (after a successful os.replace it is gone).
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
