"""Download public trajectory datasets and verify them against packaged checksum manifests.

A manifest is a JSON file in ``bitrap/data/manifests/`` of the form::

    {
      "source": "<where the files come from>",
      "base_url": "<URL that every url_path is relative to, ending in '/'>",
      "files": [{"path": "eth/test/biwi_eth.txt", "url_path": "eth/test/biwi_eth.txt",
                 "sha256": "<hex digest>", "size": 123456}, ...]
    }

``path`` is where the file goes below the destination folder and ``url_path`` where it lives below
``base_url``; the two differ when the upstream layout differs from ours (ETH-UCY: upstream ``raw/raw/`` is
our ``raw/``). Only the standard library is used for the network part (``urllib``).

The ETH-UCY manifest is regenerated from a verified local copy with::

    import json
    from pathlib import Path
    from bitrap.data.download import build_manifest

    manifest = build_manifest(Path("/path/to/eth_ucy"))
    Path("bitrap/data/manifests/eth_ucy.json").write_text(json.dumps(manifest, indent=2) + "\\n")
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import urllib.error
import urllib.parse
import urllib.request
import uuid
from importlib import resources
from pathlib import Path, PurePosixPath

from tqdm import tqdm

__all__ = [
    "DATASETS",
    "DEFAULT_URL",
    "DownloadError",
    "build_manifest",
    "download_dataset",
    "load_manifest",
]

#: Commit of StanfordASL/Trajectron-plus-plus that the ETH-UCY files are pinned to.
TRAJECTRON_COMMIT = "1031c7bd1a444273af378c1ec1dcca907ba59830"

#: Default base URL of the ETH-UCY files (Trajectron++ ``experiments/pedestrians/raw/`` at a pinned commit).
DEFAULT_URL = (
    "https://raw.githubusercontent.com/StanfordASL/Trajectron-plus-plus/"
    f"{TRAJECTRON_COMMIT}/experiments/pedestrians/raw/"
)

ETH_UCY_SOURCE = (
    f"GitHub StanfordASL/Trajectron-plus-plus, commit {TRAJECTRON_COMMIT}, "
    "folder experiments/pedestrians/raw/ (upstream raw/raw/ is local raw/); the ETH-UCY split of Social-GAN"
)

#: Known dataset names and the manifest file (in ``bitrap/data/manifests/``) of each.
DATASETS: dict[str, str] = {"eth-ucy": "eth_ucy.json"}

_CHUNK = 1 << 16
_USER_AGENT = "bitrap-data-download/0.1 (+python-urllib)"


class DownloadError(RuntimeError):
    """A file could not be fetched, or what was fetched does not match the manifest."""


def _dataset_key(name: str) -> str:
    key = name.strip().lower().replace("_", "-")
    if key not in DATASETS:
        known = ", ".join(sorted(DATASETS))
        raise ValueError(f"unknown dataset {name!r}; known datasets: {known}")
    return key


def load_manifest(name: str = "eth-ucy") -> dict:
    """Return the packaged manifest of dataset ``name`` (e.g. ``"eth-ucy"``) as a dict.

    Raises ``ValueError`` for an unknown name.
    """
    filename = DATASETS[_dataset_key(name)]
    resource = resources.files("bitrap.data") / "manifests" / filename
    return json.loads(resource.read_text(encoding="utf-8"))


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def _eth_ucy_url_path(rel: str) -> str:
    """Map a local relative path to its path under the Trajectron++ ``experiments/pedestrians/raw/``."""
    return f"raw/{rel}" if rel.startswith("raw/") else rel


def build_manifest(root: Path, base_url: str = DEFAULT_URL) -> dict:
    """Build the ETH-UCY manifest from a local copy at ``root`` (the folder holding ``eth/``, ..., ``raw/``).

    Every ``*.txt`` file below ``root`` is listed, sorted by its relative path, with its size and SHA-256.
    The ``url_path`` of a local ``raw/...`` file is upstream's nested ``raw/raw/...``.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"not a directory: {root}")
    entries = []
    for p in root.rglob("*.txt"):
        if not p.is_file():
            continue
        rel = p.relative_to(root).as_posix()
        entries.append(
            {
                "path": rel,
                "url_path": _eth_ucy_url_path(rel),
                "sha256": _sha256_file(p),
                "size": p.stat().st_size,
            }
        )
    entries.sort(key=lambda e: e["path"])
    return {"source": ETH_UCY_SOURCE, "base_url": base_url, "files": entries}


def _safe_relpath(rel: str) -> PurePosixPath:
    """Reject manifest paths that are absolute or climb out of the destination folder."""
    p = PurePosixPath(rel)
    if not rel or p.is_absolute() or ".." in p.parts or "\\" in rel:
        raise ValueError(f"unsafe path in manifest: {rel!r}")
    return p


def _file_url(base_url: str, url_path: str) -> str:
    _safe_relpath(url_path)
    return base_url.rstrip("/") + "/" + urllib.parse.quote(url_path, safe="/")


def _is_verified(path: Path, size: int, sha256: str) -> bool:
    try:
        if not path.is_file() or path.stat().st_size != size:
            return False
        return _sha256_file(path) == sha256
    except OSError:
        return False


def _fetch_verified(url: str, final: Path, rel: str, size: int, sha256: str, timeout: float) -> None:
    """Download ``url`` to a temporary file next to ``final``, verify it, then move it into place."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.part"
    request = urllib.request.Request(url, headers={"User-Agent": _USER_AGENT})
    try:
        # O_EXCL: never write into something that already exists; mode 0o666 is filtered by the umask.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
        h = hashlib.sha256()
        n = 0
        with os.fdopen(fd, "wb") as out:
            try:
                with urllib.request.urlopen(request, timeout=timeout) as resp:
                    while True:
                        chunk = resp.read(_CHUNK)
                        if not chunk:
                            break
                        n += len(chunk)
                        if n > size:
                            raise DownloadError(
                                f"{rel}: size mismatch for {url}: expected {size} bytes, got more than that"
                            )
                        h.update(chunk)
                        out.write(chunk)
            except urllib.error.HTTPError as exc:
                raise DownloadError(f"{rel}: HTTP error {exc.code} ({exc.reason}) for {url}") from exc
            except (OSError, http.client.HTTPException) as exc:  # URLError, timeouts, resets, short reads
                raise DownloadError(f"{rel}: failed to download {url}: {exc}") from exc
            out.flush()
            os.fsync(out.fileno())
        if n != size:
            raise DownloadError(f"{rel}: size mismatch for {url}: expected {size} bytes, got {n}")
        got = h.hexdigest()
        if got != sha256:
            raise DownloadError(f"{rel}: sha256 mismatch for {url}: expected {sha256}, got {got}")
        os.replace(tmp, final)
    finally:
        # Reached with tmp still present only on failure (after a successful os.replace it is gone).
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass


def download_dataset(
    name: str,
    dest: Path,
    base_url: str | None = None,
    manifest: dict | None = None,
    progress: bool = True,
    timeout: float = 30.0,
) -> list[Path]:
    """Download every file of dataset ``name`` into ``dest`` and verify its size and SHA-256.

    ``manifest`` (default: the packaged one for ``name``) lists the files; ``base_url`` (default: the
    manifest's ``base_url``) is the URL the files' ``url_path`` values are relative to, so a mirror or a
    local server can stand in for upstream. A file already at its destination with the right checksum is
    skipped; any other file is fetched to a temporary file in the same folder, verified, and only then
    moved into place, so a failed or corrupted download never leaves a file at the final path.

    Raises ``ValueError`` for an unknown dataset name and ``DownloadError`` (naming the file and URL) for a
    network error or a size/checksum mismatch. Returns the final paths, in manifest order.
    """
    key = _dataset_key(name)
    if manifest is None:
        manifest = load_manifest(key)
    if base_url is None:
        base_url = manifest["base_url"]
    dest = Path(dest)
    files = manifest["files"]

    # Validate the whole manifest before touching the disk.
    plan = []
    for entry in files:
        rel = entry["path"]
        final = dest.joinpath(*_safe_relpath(rel).parts)
        url = _file_url(base_url, entry.get("url_path", rel))
        plan.append((rel, final, url, int(entry["size"]), str(entry["sha256"]).lower()))

    out: list[Path] = []
    skipped = fetched = 0
    with tqdm(total=len(plan), desc=f"download {key}", unit="file", disable=not progress) as bar:
        for rel, final, url, size, sha256 in plan:
            if _is_verified(final, size, sha256):
                skipped += 1
            else:
                _fetch_verified(url, final, rel, size, sha256, timeout)
                fetched += 1
            out.append(final)
            bar.set_postfix(fetched=fetched, skipped=skipped, refresh=False)
            bar.update(1)
    return out
