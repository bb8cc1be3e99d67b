"""The mapper's early merges (`--site-merge-s`): each known-association site session's map
merged into its site while the run goes on (docs/ALGORITHM.md, "Merging a run while it goes
on"), on a thread of its own."""

from __future__ import annotations

import logging
import time

from cloud_mapper.map_queries import merge_early

log = logging.getLogger("cloud_mapper")


def merge_while_running(mapper) -> None:
    """Every `site_merge_s`, merge each known-association site session's map into its
    site while the run goes on (cloud_mapper.map_queries.merge_early); not on the map
    server's thread, whose merges at the end would wait behind these."""
    if not mapper.site_merge_s:
        return
    while not mapper.stop.wait(min(1.0, mapper.site_merge_s)):
        now = time.monotonic()
        with mapper.cond:
            due = [
                rm
                for rm in mapper.robots.values()
                if rm.site
                and rm.merged is None
                and rm.cfg.association == "known"
                and rm.seq > rm.early_seq
                and now - rm.early_t >= mapper.site_merge_s
            ]
        for rm in due:
            rm.early_t = now
            try:
                merge_early(mapper, rm)
            except ValueError as exc:  # SiteError, WireError: said, and tried again later
                log.warning("robot %s: no merge while it runs: %s", rm.robot, exc)
            except Exception:  # a bug: said with its traceback; the merge at the end stays
                log.exception("robot %s: a merge while it runs failed", rm.robot)
                mapper.counters.add("handler_errors")
