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

import hashlib
import logging
import threading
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


class SiteError(ValueError):
    """A site that cannot be used (unknown, corrupt, of the other association), and why."""


@dataclass
class Site:
    """A site: its association mode and the versions kept, by number (the newest is the
    site's current map)."""

    name: str
    association: str
    versions: dict[int, SiteMap] = field(default_factory=dict)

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
    body = msgpack.packb(
        {"site": site.name, "association": site.association, "versions": versions},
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

    def _path(self, name: str) -> Path:
        assert self.directory is not None
        return self.directory / f"{name}{SUFFIX}"

    def names(self) -> list[str]:
        """Every site, sorted (the files of the directory, corrupt ones too)."""
        with self.lock:
            names = set(self._sites)
            if self.directory is not None:
                names |= {p.name[: -len(SUFFIX)] for p in self.directory.glob(f"*{SUFFIX}")}
            return sorted(n for n in names if _valid(n))

    def get(self, name: str) -> Site | None:
        """The site `name` (None: there is none); SiteError if its file is corrupt, which
        changes nothing: it is read again at the next use."""
        check_name(name, "site name")
        with self.lock:
            site = self._sites.get(name)
            if site is not None or self.directory is None:
                return site
            path = self._path(name)
            try:
                data = path.read_bytes()
            except FileNotFoundError:
                return None
            except OSError as exc:
                raise SiteError(f"site {name!r}: {path} cannot be read: {exc}") from None
            try:
                site = decode_site(data, name)
            except SiteError as exc:
                raise SiteError(f"site {name!r}: {path} is corrupt: {exc}") from None
            self._sites[name] = site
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

    def commit(self, name: str, new: SiteMap) -> None:
        """Add version `new` (one after the current) to site `name` and write the file; on
        a failed write the site is as it was."""
        with self.lock:
            site = self.get(name)
            if site is None:
                raise SiteError(f"site {name!r}: no such site (deleted?)")
            if new.version != site.current.version + 1:
                raise SiteError(
                    f"site {name!r}: version {new.version} after {site.current.version}"
                )
            updated = Site(name, site.association, {**site.versions, new.version: new})
            self._save(updated)

    def delete(self, name: str) -> bool:
        """Remove site `name` (its file too, corrupt or not); whether there was one."""
        check_name(name, "site name")
        with self.lock:
            had = self._sites.pop(name, None) is not None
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
            write_bytes(self._path(site.name), encode_site(site), durable=True)
        self._sites[site.name] = site


def _valid(name: str) -> bool:
    try:
        check_name(name, "site name")
    except ValueError:
        return False
    return True
