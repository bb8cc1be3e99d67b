"""The mapper's site maps (docs/ARCHITECTURE.md, "Site maps"): one landmark map per site that
the robots working there build together, kept under the mapper's `--state-dir`.

A site is one file, `<site>.site`, holding every version a run may have started from (a run's
merge subtracts the version it started from: fastslam.core.site.merge), written whole and
atomically at each merge (a temporary file, fsync, os.replace, fsync of the directory), so a
mapper killed at any moment leaves the version before the merge or the one after it, never a
mix. The file is msgpack with a SHA-256 of its body: a file that does not read back whole
(truncated, edited, another format) is refused with the reason and left as it is; a session
that names the site is refused, no merge writes over it, and `fastslam site delete` removes
it. Without a state directory the sites live in the mapper's memory only.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from fastslam.core.site import SiteMap
from fastslam.evaluation.outputs import write_bytes
from fastslam.net.keys import check_name

log = logging.getLogger("cloud_mapper")

SUFFIX = ".site"
FORMAT = "fastslam-site"
FORMAT_VERSION = 1
ASSOCIATIONS = ("known", "unknown")
# The arrays of a version, with their dtypes and the trailing shapes (M landmarks).
_ARRAYS = {
    "ids": ("<i8", ()),
    "means": ("<f8", (2,)),
    "covs": ("<f8", (2, 2)),
    "existence": ("<f8", ()),
    "seen": ("<i8", ()),
}
# A RunMark's arrays, and those of the landmarks its merge added.
_RUN_ARRAYS = {
    "evidence_ids": ("<i8", ()),
    "evidence_j": ("<f8", (2, 2)),
    "evidence_h": ("<f8", (2,)),
    "counted": ("<i8", ()),
}
_ADDED = ("ids", "means", "covs")


class SiteError(ValueError):
    """A site that cannot be used (unknown, corrupt, of the other association), and why."""


@dataclass(frozen=True, eq=False)
class RunMark:
    """A run merged while it goes on (the mapper's `--site-merge-s`), by robot: the version
    it started from, the record after which its map was last merged, and what that merge put
    into the site, which the run's next merge takes out again before it adds the run's
    evidence so far (docs/ALGORITHM.md, "Merging a run while it goes on"): the evidence
    `evidence_j (K, 2, 2)`, `evidence_h (K, 2)` added to site landmarks `evidence_ids (K,)`,
    the landmarks it added (`added`, as added), and the site landmarks it counted as observed
    (`counted`)."""

    from_version: int
    last_seq: int
    evidence_ids: np.ndarray
    evidence_j: np.ndarray
    evidence_h: np.ndarray
    added: SiteMap
    counted: np.ndarray


@dataclass
class Site:
    """A site: its association mode, the versions kept, by number (the newest is the site's
    current map), and the runs merged while they go on, by robot (written with the version
    their merge made, in one file)."""

    name: str
    association: str
    versions: dict[int, SiteMap] = field(default_factory=dict)
    runs: dict[str, RunMark] = field(default_factory=dict)

    @property
    def current(self) -> SiteMap:
        return self.versions[max(self.versions)]


def _pack_array(arr: np.ndarray, dtype: str) -> dict[str, Any]:
    arr = np.ascontiguousarray(arr, dtype=dtype)
    return {"dtype": dtype, "shape": list(arr.shape), "data": arr.tobytes()}


def _unpack_array(raw: Any, what: str, dtype: str, tail: tuple[int, ...]) -> np.ndarray:
    if not isinstance(raw, dict) or set(raw) != {"dtype", "shape", "data"}:
        raise SiteError(f"{what}: not an array")
    shape = raw["shape"]
    if (
        raw["dtype"] != dtype
        or not isinstance(shape, list)
        or len(shape) != 1 + len(tail)
        or tuple(shape[1:]) != tail
        or not all(type(s) is int and s >= 0 for s in shape)
    ):
        raise SiteError(
            f"{what}: dtype {raw['dtype']!r} shape {shape!r}, expected {dtype} (M, *{tail})"
        )
    data = raw["data"]
    if not isinstance(data, bytes) or len(data) != int(np.prod(shape)) * np.dtype(dtype).itemsize:
        raise SiteError(f"{what}: its bytes do not fill shape {shape}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape).astype(np.dtype(dtype).newbyteorder("="))
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise SiteError(f"{what}: NaN or infinite values")
    return arr


def encode_site(site: Site) -> bytes:
    """The file's bytes of `site`: every version kept, and the digest of them."""
    versions = [
        {
            "version": v.version,
            "next_id": v.next_id,
            **{k: _pack_array(getattr(v, k), dt) for k, (dt, _) in _ARRAYS.items()},
        }
        for _, v in sorted(site.versions.items())
    ]
    runs = {
        robot: {
            "from_version": r.from_version,
            "last_seq": r.last_seq,
            **{k: _pack_array(getattr(r, k), dt) for k, (dt, _) in _RUN_ARRAYS.items()},
            **{f"added_{k}": _pack_array(getattr(r.added, k), _ARRAYS[k][0]) for k in _ADDED},
        }
        for robot, r in sorted(site.runs.items())
    }
    body = msgpack.packb(
        {"site": site.name, "association": site.association, "versions": versions, "runs": runs},
        use_bin_type=True,
    )
    return msgpack.packb(
        {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "sha256": hashlib.sha256(body).hexdigest(),
            "body": body,
        },
        use_bin_type=True,
    )


def decode_site(data: bytes, name: str) -> Site:
    """The site in a file's bytes; SiteError saying what is wrong."""
    try:
        outer = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise SiteError(f"not a site file ({type(exc).__name__}: {exc})") from None
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        raise SiteError("not a site file")
    if outer.get("format_version") != FORMAT_VERSION:
        raise SiteError(
            f"site file format {outer.get('format_version')!r}, this mapper reads {FORMAT_VERSION}"
        )
    body = outer.get("body")
    if not isinstance(body, bytes) or hashlib.sha256(body).hexdigest() != outer.get("sha256"):
        raise SiteError("its SHA-256 does not match its content (damaged or edited)")
    try:
        inner = msgpack.unpackb(body, raw=False)
    except Exception as exc:
        raise SiteError(f"its body does not decode ({type(exc).__name__}: {exc})") from None
    if not isinstance(inner, dict) or inner.get("site") != name:
        raise SiteError(f"it holds site {inner.get('site') if isinstance(inner, dict) else None!r}")
    association = inner.get("association")
    if association not in ASSOCIATIONS:
        raise SiteError(f"association {association!r}")
    raw_versions = inner.get("versions")
    if not isinstance(raw_versions, list) or not raw_versions:
        raise SiteError("no versions")
    site = Site(name, association)
    for k, raw in enumerate(raw_versions):
        what = f"versions[{k}]"
        if not isinstance(raw, dict):
            raise SiteError(f"{what}: not a map")
        version, next_id = raw.get("version"), raw.get("next_id")
        if type(version) is not int or type(next_id) is not int or version < 0 or next_id < 0:
            raise SiteError(f"{what}: version and next_id must be integers >= 0")
        if site.versions and version <= max(site.versions):
            raise SiteError(f"{what}: version {version} after {max(site.versions)}")
        arrays = {
            key: _unpack_array(raw.get(key), f"{what}.{key}", dt, tail)
            for key, (dt, tail) in _ARRAYS.items()
        }
        try:
            site.versions[version] = SiteMap(**arrays, version=version, next_id=next_id)
        except ValueError as exc:
            raise SiteError(f"{what}: {exc}") from None
        covs = arrays["covs"]
        if covs.shape[0] and (np.linalg.eigvalsh(covs)[:, 0] <= 0).any():
            raise SiteError(f"{what}: a covariance that is not positive definite")
    raw_runs = inner.get("runs", {})  # none in a file written before runs were merged early
    if not isinstance(raw_runs, dict):
        raise SiteError("runs: not a map")
    for robot, raw in raw_runs.items():
        what = f"runs[{robot!r}]"
        if not isinstance(robot, str) or not _valid(robot) or not isinstance(raw, dict):
            raise SiteError(f"{what}: not a robot's run")
        from_version, last_seq = raw.get("from_version"), raw.get("last_seq")
        if type(from_version) is not int or from_version not in site.versions:
            raise SiteError(f"{what}: from_version {from_version!r} is not a version kept")
        if type(last_seq) is not int or last_seq < -1:
            raise SiteError(f"{what}: last_seq must be an integer >= -1")
        arrays = {
            k: _unpack_array(raw.get(k), f"{what}.{k}", dt, tail)
            for k, (dt, tail) in _RUN_ARRAYS.items()
        }
        added = {
            k: _unpack_array(raw.get(f"added_{k}"), f"{what}.added_{k}", *_ARRAYS[k])
            for k in _ADDED
        }
        k_ev, m = arrays["evidence_ids"].shape[0], added["ids"].shape[0]
        if arrays["evidence_j"].shape[0] != k_ev or arrays["evidence_h"].shape[0] != k_ev:
            raise SiteError(f"{what}: evidence arrays of different lengths")
        try:
            added_map = SiteMap(
                **added, existence=np.zeros(m), seen=np.zeros(m, np.int64),
                next_id=int(added["ids"].max()) + 1 if m else 0,
            )  # fmt: skip
        except ValueError as exc:
            raise SiteError(f"{what}: {exc}") from None
        site.runs[robot] = RunMark(from_version, last_seq, **arrays, added=added_map)
    return site


class SiteStore:
    """The sites of one mapper: in `directory` (its `--state-dir`; None: in memory only). One
    lock over every site: a merge reads the current version and writes the next one under it,
    so two merges into one site never both start from the same current version."""

    def __init__(self, directory: Path | None) -> None:
        self.directory = None if directory is None else Path(directory)
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        self.lock = threading.RLock()
        self._sites: dict[str, Site] = {}
        # What each site's file was when it was read or written (inode, mtime, size): a
        # directory shared by several mappers may have been written by another since, when
        # the site was another mapper's (docs/ARCHITECTURE.md, "Site maps").
        self._stamps: dict[str, tuple[int, int, int]] = {}
        self._flocked: set[str] = set()  # the sites whose lock file this process holds

    def _path(self, name: str) -> Path:
        assert self.directory is not None
        return self.directory / f"{name}{SUFFIX}"

    def names(self) -> list[str]:
        """Every site, sorted (the files of the directory, corrupt ones too)."""
        with self.lock:
            if self.directory is None:
                names = set(self._sites)
            else:
                names = {p.name[: -len(SUFFIX)] for p in self.directory.glob(f"*{SUFFIX}")}
            return sorted(n for n in names if _valid(n))

    def get(self, name: str) -> Site | None:
        """The site `name` (None: there is none); SiteError if its file is corrupt, which
        changes nothing: it is read again at the next use."""
        check_name(name, "site name")
        with self.lock:
            site = self._sites.get(name)
            if self.directory is None:
                return site
            path = self._path(name)
            try:
                # The stamp before the bytes: a file replaced between the two is read again
                # at the next use, never taken for the one read.
                stamp = _stamp(path)
                if site is not None and self._stamps.get(name) == stamp:
                    return site
                data = path.read_bytes()
            except FileNotFoundError:  # deleted, here or by another mapper sharing the directory
                self._sites.pop(name, None)
                self._stamps.pop(name, None)
                return None
            except OSError as exc:
                raise SiteError(f"site {name!r}: {path} cannot be read: {exc}") from None
            try:
                site = decode_site(data, name)
            except SiteError as exc:
                raise SiteError(f"site {name!r}: {path} is corrupt: {exc}") from None
            self._sites[name], self._stamps[name] = site, stamp
            log.info(
                "site %s: read %s, versions %s, %d landmarks",
                name, path, sorted(site.versions), len(site.current),
            )  # fmt: skip
            return site

    def open(self, name: str, association: str) -> Site:
        """The site `name`, made empty (version 0) if there is none; SiteError if it is
        corrupt or maps with the other association."""
        if association not in ASSOCIATIONS:
            raise SiteError(f"association {association!r}")
        with self.lock:
            site = self.get(name)
            if site is None:
                site = Site(name, association, {0: SiteMap.empty()})
                self._save(site)
                log.info("site %s: made (%s association)", name, association)
            if site.association != association:
                raise SiteError(
                    f"site {name!r} maps with {site.association} association, the session "
                    f"with {association}"
                )
            return site

    def start(self, name: str, association: str, version: int = -1) -> SiteMap:
        """What a session at site `name` starts from: version `version` (-1: the current one,
        the site made empty if there is none); SiteError if that cannot be."""
        with self.lock:
            if version < 0:
                return self.open(name, association).current
            start = self.version(name, version)
            if self._sites[name].association != association:
                raise SiteError(f"site {name!r} maps with the other association")
            return start

    def version(self, name: str, version: int) -> SiteMap:
        """Version `version` of site `name`; SiteError if it is not kept."""
        with self.lock:
            site = self.get(name)
            if site is None:
                raise SiteError(f"site {name!r}: no such site")
            if version not in site.versions:
                raise SiteError(
                    f"site {name!r}: version {version} not kept (kept: {sorted(site.versions)})"
                )
            return site.versions[version]

    def commit(self, name: str, new: SiteMap, robot: str = "", run: RunMark | None = None) -> None:
        """Add version `new` (one after the current) to site `name`, with `robot`'s run mark
        set to `run` (None: removed; no robot: the marks as they are), and write the file;
        on a failed write the site is as it was."""
        with self.lock:
            site = self.get(name)
            if site is None:
                raise SiteError(f"site {name!r}: no such site (deleted?)")
            if new.version != site.current.version + 1:
                raise SiteError(
                    f"site {name!r}: version {new.version} after {site.current.version}"
                )
            runs = dict(site.runs)
            if robot:
                runs.pop(robot, None)
                if run is not None:
                    runs[robot] = run
            updated = Site(name, site.association, {**site.versions, new.version: new}, runs)
            self._save(updated)

    def end_run(self, name: str, robot: str) -> None:
        """Forget `robot`'s run mark at site `name`, if any: a new session of the robot has
        started, so the run it marks is over (merged at its end or never)."""
        with self.lock:
            site = self.get(name)
            if site is not None and robot in site.runs:
                runs = {r: m for r, m in site.runs.items() if r != robot}
                self._save(Site(name, site.association, site.versions, runs))
                log.info("site %s: robot %s's earlier run is over", name, robot)

    def delete(self, name: str) -> bool:
        """Remove site `name` (its file too, corrupt or not); whether there was one."""
        check_name(name, "site name")
        with self.lock:
            had = self._sites.pop(name, None) is not None
            self._stamps.pop(name, None)
            if self.directory is not None:
                path = self._path(name)
                if path.exists():
                    path.unlink()
                    had = True
            if had:
                log.info("site %s: deleted", name)
            return had

    def _save(self, site: Site) -> None:
        if self.directory is not None:
            path = self._path(site.name)
            write_bytes(path, encode_site(site), durable=True)
            self._stamps[site.name] = _stamp(path)
        self._sites[site.name] = site

    @contextmanager
    def writing(self, name: str) -> Iterator[None]:
        """This process's lock, and with a directory an exclusive lock on the site's lock
        file there, which mappers sharing the directory take too: a merge reads the current
        version and writes the next one under it, even while two mappers both take the site
        for theirs (the moment their views of the live mappers differ)."""
        with self.lock:
            # Taken again by the thread that holds it: already held (a second flock on
            # another descriptor of the file would wait for the first for ever).
            if self.directory is None or name in self._flocked:
                yield
                return
            fd = os.open(self.directory / f".{name}.lock", os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                self._flocked.add(name)
                yield
            finally:
                self._flocked.discard(name)
                os.close(fd)  # releases the lock


def _stamp(path: Path) -> tuple[int, int, int]:
    st = path.stat()
    return st.st_ino, st.st_mtime_ns, st.st_size


def _valid(name: str) -> bool:
    try:
        check_name(name, "site name")
    except ValueError:
        return False
    return True
