"""The mapper's prior maps: files in its maps directory (`--maps-dir`), named in a robot's
hello, read once (and again when the file changes) and shared by every robot that names them.

A robot names a map by its file name and the SHA-256 of the file it means; a map that is not
there, or differs from the robot's, refuses the session with the reason, so that a cloud run
starts from exactly the map that an onboard run would."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from fastslam.core.state import PriorMap
from fastslam.net.keys import check_map_name
from fastslam.sources.prior import PriorMapError, read_prior_map

log = logging.getLogger("cloud_mapper")


class PriorMapRefused(ValueError):
    """A prior map that cannot be used, and why."""


class PriorMaps:
    def __init__(self, directory: Path | None) -> None:
        self.directory = None if directory is None else Path(directory)
        self._lock = threading.Lock()
        self._cache: dict[str, tuple[tuple[int, int], str, PriorMap]] = {}

    def get(self, name: str, sha256: str) -> PriorMap:
        """The map `name`, if its file's digest is `sha256`; raises PriorMapRefused."""
        try:
            check_map_name(name)
        except ValueError as exc:
            raise PriorMapRefused(str(exc)) from None
        if self.directory is None:
            raise PriorMapRefused(f"prior map {name!r}: this mapper has no maps directory")
        path = self.directory / name
        try:
            stat = path.stat()
        except OSError:
            raise PriorMapRefused(
                f"prior map {name!r}: not in the mapper's maps directory"
            ) from None
        stamp = (stat.st_mtime_ns, stat.st_size)
        with self._lock:
            cached = self._cache.get(name)
            if cached is None or cached[0] != stamp:
                try:
                    prior, digest = read_prior_map(path)
                except PriorMapError as exc:
                    raise PriorMapRefused(f"prior map {name!r}: {exc}") from None
                cached = (stamp, digest, prior)
                self._cache[name] = cached
                log.info("prior map %s: %d landmarks, sha256 %s", name, len(prior.ids), digest)
        _, digest, prior = cached
        if sha256 != digest:
            raise PriorMapRefused(
                f"prior map {name!r} in the mapper's maps directory differs from the robot's "
                f"(sha256 {digest[:12]}... against {sha256[:12] or 'none'}...)"
            )
        return prior
