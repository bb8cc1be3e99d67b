"""Which robots may use which sites, read from the secured router's own config
(docs/ARCHITECTURE.md, "Transport security").

The router confines a robot to the keys its rules allow, and a rule on
`fastslam/sites/<site>/**` lets it read that site's map directly. A robot's session at a site
is another matter: its hello and its merge travel on the robot's own keys, and the tracker and
the mapper then read and write the site on its behalf, which no rule of the router can see. So
the mapper checks those itself, against the same file the router reads: one list of grants,
not two that could disagree.

A robot may read site S if every identity (certificate common name or user name) that may
send the robot's hello (a query on `fastslam/<robot>/session`) may query
`fastslam/sites/S/map`; it may run a session at S (which starts from the site and merges into
it) if those identities may also query `fastslam/sites/S/merge`, a key no service declares,
named in rules so that writing can be granted apart from reading (`fastslam/sites/S/**` grants
both). "Every identity": the mapper cannot tell which of them sent the hello. An allow rule
counts only if its key expression includes the key; a deny rule if its key expression
intersects it (the router's deny rules win over its allow rules), so the check never grants
more than the router would.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import zenoh

from fastslam.net import keys

QUERY = "query"
INGRESS = "ingress"


def site_write(site: str) -> str:
    """The key whose query permission grants running sessions at `site` (read and merge)."""
    return f"{keys.ROOT}/sites/{keys.check_name(site, 'site name')}/merge"


@dataclass(frozen=True)
class Rule:
    allow: bool
    key_exprs: tuple[zenoh.KeyExpr, ...]

    def covers(self, key: zenoh.KeyExpr) -> bool:
        """Allow rules: the rule's key expressions include the key; deny rules: intersect it."""
        if self.allow:
            return any(k.includes(key) for k in self.key_exprs)
        return any(k.intersects(key) for k in self.key_exprs)


@dataclass(frozen=True)
class SiteGrants:
    """The query rules of each identity of a router's access control (ingress only: what an
    identity may ask; the default is deny)."""

    rules: dict[str, tuple[Rule, ...]]

    @classmethod
    def from_file(cls, path: Path) -> SiteGrants:
        """The grants of a router config file (JSON5, as the router reads it); ValueError if it
        has no access control, or one this check cannot read."""
        try:
            acl = json.loads(zenoh.Config.from_file(str(path)).get_json("access_control"))
        except (zenoh.ZError, ValueError) as exc:
            raise ValueError(f"{path}: not a router config: {exc}") from None
        if not acl or not acl.get("enabled") or acl.get("default_permission") != "deny":
            # With anything allowed by default, no list of rules says who may not.
            raise ValueError(f"{path}: access control is not on with default deny")
        rules = {}
        for r in acl.get("rules") or []:
            if QUERY in r["messages"] and INGRESS in r["flows"]:
                exprs = tuple(zenoh.KeyExpr(k) for k in r["key_exprs"])
                rules[r["id"]] = Rule(r["permission"] == "allow", exprs)
        subjects = {}
        for s in acl.get("subjects") or []:
            names = [*(s.get("cert_common_names") or ()), *(s.get("usernames") or ())]
            if not names:
                raise ValueError(
                    f"{path}: subject {s['id']!r} names no certificate common name or user "
                    "name; the site check reads identities by those only"
                )
            subjects[s["id"]] = names
        per_identity: dict[str, list[Rule]] = {}
        for p in acl.get("policies") or []:
            held = [rules[r] for r in p["rules"] if r in rules]
            for s in p["subjects"]:
                for name in subjects[s]:
                    per_identity.setdefault(name, []).extend(held)
        return cls({k: tuple(v) for k, v in per_identity.items()})

    def may_query(self, identity: str, key: str) -> bool:
        ke = zenoh.KeyExpr(key)
        rules = self.rules.get(identity, ())
        if any(not r.allow and r.covers(ke) for r in rules):
            return False
        return any(r.allow and r.covers(ke) for r in rules)

    def speakers(self, robot: str) -> list[str]:
        """The identities that may send `robot`'s hello."""
        return sorted(i for i in self.rules if self.may_query(i, keys.session(robot)))

    def refusal(self, robot: str, site: str, write: bool = True) -> str | None:
        """Why `robot` may not use `site` (to run a session: `write`; else to read it), or
        None if it may."""
        who = self.speakers(robot)
        if not who:
            return f"robot {robot!r}: no identity may send its hello, so it is granted no site"
        asked = [keys.site_map(site)] + ([site_write(site)] if write else [])
        lacking = [i for i in who if not all(self.may_query(i, k) for k in asked)]
        if lacking:
            what = "run sessions at" if write else "read"
            return (
                f"robot {robot!r} is not granted site {site!r}: identity {lacking[0]!r} may "
                f"not {what} it (a rule allowing query on {asked[-1]} is needed)"
            )
        return None
