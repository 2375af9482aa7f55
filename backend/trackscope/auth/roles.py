"""The roles of the service, in increasing order of rights (the one definition)."""

from __future__ import annotations

from typing import Literal, get_args

#: A role name (the type the API's request models use).
Role = Literal["viewer", "engineer", "admin"]

#: viewer < engineer (upload, lines, references, vehicles, re-analysis, metadata edits) < admin (users, keys,
#: jobs, deleting runs).
ROLES: tuple[str, ...] = get_args(Role)
ROLE_RANK = {role: rank for rank, role in enumerate(ROLES)}


def check_role(role: str) -> str:
    """Return ``role`` if it is one of :data:`ROLES`; raise ValueError naming the valid ones otherwise."""
    if role not in ROLE_RANK:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
    return role


def has_role(role: str, required: str) -> bool:
    """True when ``role`` carries at least the rights of ``required``."""
    return ROLE_RANK[role] >= ROLE_RANK[required]
