"""The one table of Zenoh key expressions every service uses (documented in docs/wire.md).

Robots live at `fastslam/<robot>/...`; the names `workers`, `services` and `sites` are
reserved for the compute pool, the services' liveliness tokens and the site maps.
"""

from __future__ import annotations

import re

ROOT = "fastslam"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # where services look for the router by default
RESERVED_NAMES = frozenset({"workers", "services", "sites"})
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_MAP_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def check_name(name: str, what: str = "robot id") -> str:
    """A robot or worker id usable as one key chunk: 1-64 of [A-Za-z0-9_-], not reserved."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):  # `$` would allow "x\n"
        raise ValueError(f"{what} must be 1-64 characters of [A-Za-z0-9_-], got {name!r}")
    if what == "robot id" and name in RESERVED_NAMES:
        raise ValueError(f"robot id {name!r} is reserved")
    return name


def check_map_name(name: str) -> str:
    """A prior map's name in the mapper's maps directory: a plain file name (1-128 of
    [A-Za-z0-9._-], not starting with a dot), so that it can name no other path."""
    if not isinstance(name, str) or not _MAP_NAME.fullmatch(name):
        raise ValueError(
            f"a prior map name must be a file name of 1-128 characters of [A-Za-z0-9._-], not "
            f"starting with '.', got {name!r}"
        )
    return name


def session(robot: str) -> str:
    """Queryable (tracker): a robot's hello with its description; the reply welcomes it."""
    return f"{ROOT}/{check_name(robot)}/session"


def frame(robot: str) -> str:
    """Publication (robot -> tracker): one sensor frame."""
    return f"{ROOT}/{check_name(robot)}/frame"


def pose(robot: str) -> str:
    """Publication of every pose (tracker -> robot, anyone) and queryable of the latest one."""
    return f"{ROOT}/{check_name(robot)}/pose"


def map_(robot: str) -> str:
    """Queryable (mapper): the assembled map, in pages (`?start=&count=&min_seq=`)."""
    return f"{ROOT}/{check_name(robot)}/map"


def mapper_start(robot: str) -> str:
    """Queryable (mapper): the tracker configures a robot's maps."""
    return f"{ROOT}/{check_name(robot)}/mapper/start"


def mapper_record(robot: str) -> str:
    """Queryable (mapper): the tracker delivers one step record; the reply acknowledges it."""
    return f"{ROOT}/{check_name(robot)}/mapper/record"


def mapper_slices(robot: str) -> str:
    """Queryable (mapper): the tracker asks for the map slices of one frame."""
    return f"{ROOT}/{check_name(robot)}/mapper/slices"


def mapper_rows(robot: str) -> str:
    """Queryable (mapper): a worker asks for particles' maps after a record (a pack)."""
    return f"{ROOT}/{check_name(robot)}/mapper/rows"


def site_merge(robot: str) -> str:
    """Queryable (mapper): a robot at the end of its run asks that its map be merged into the
    site its session started from; the reply says the site's new version."""
    return f"{ROOT}/{check_name(robot)}/site"


def site_map(site: str) -> str:
    """Queryable (mapper): a site's map, in pages (`?start=&count=&version=`); with `*` for
    the site, one reply per site (a listing)."""
    return f"{ROOT}/sites/{check_name(site, 'site name')}/map"


def site_delete(site: str) -> str:
    """Queryable (mapper): remove a site and its versions; the reply acknowledges it."""
    return f"{ROOT}/sites/{check_name(site, 'site name')}/delete"


def mapper_site_open(site: str) -> str:
    """Queryable (the mapper serving the site): another mapper asks for the version a session
    starts from."""
    return f"{ROOT}/sites/{check_name(site, 'site name')}/mapper/open"


def mapper_site_merge(site: str) -> str:
    """Queryable (the mapper serving the site): another mapper has it merge a robot's run."""
    return f"{ROOT}/sites/{check_name(site, 'site name')}/mapper/merge"


def worker_token(worker: str) -> str:
    """Liveliness token of a particle worker."""
    return f"{ROOT}/workers/{check_name(worker, 'worker id')}"


def worker_job(worker: str) -> str:
    """Queryable (worker): one tracking job for a shard of particles; the reply is the result."""
    return f"{ROOT}/workers/{check_name(worker, 'worker id')}/job"


def service_token(kind: str, ident: str) -> str:
    """Liveliness token of a tracker or mapper process."""
    return f"{ROOT}/services/{kind}/{check_name(ident, 'service id')}"


# Wildcards the services declare on.
ALL_SESSIONS = f"{ROOT}/*/session"
ALL_FRAMES = f"{ROOT}/*/frame"
ALL_POSES = f"{ROOT}/*/pose"
ALL_MAPS = f"{ROOT}/*/map"
ALL_MAPPER_STARTS = f"{ROOT}/*/mapper/start"
ALL_MAPPER_RECORDS = f"{ROOT}/*/mapper/record"
ALL_MAPPER_SLICES = f"{ROOT}/*/mapper/slices"
ALL_MAPPER_ROWS = f"{ROOT}/*/mapper/rows"
ALL_WORKERS = f"{ROOT}/workers/*"
ALL_SITE_MERGES = f"{ROOT}/*/site"
ALL_SITE_MAPS = f"{ROOT}/sites/*/map"
ALL_SITE_DELETES = f"{ROOT}/sites/*/delete"
ALL_MAPPER_SITE_OPENS = f"{ROOT}/sites/*/mapper/open"
ALL_MAPPER_SITE_MERGES = f"{ROOT}/sites/*/mapper/merge"


def robot_of(key: str) -> str:
    """The robot id in a robot key `fastslam/<robot>/...`; ValueError for any other key."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not a robot key: {key!r}")
    return check_name(parts[1])


def site_of(key: str) -> str:
    """The site name in `fastslam/sites/<site>/...`; ValueError for any other key (a
    wildcard included)."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[:2] != [ROOT, "sites"]:
        raise ValueError(f"not a site key: {key!r}")
    return check_name(parts[2], "site name")


def worker_of(key: str) -> str:
    """The worker id in `fastslam/workers/<id>[/...]`."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[:2] != [ROOT, "workers"]:
        raise ValueError(f"not a worker key: {key!r}")
    return check_name(parts[2], "worker id")
