"""``trackscope apikey``: API keys for data loggers (X-API-Key header)."""

from __future__ import annotations

import argparse
import sys

from sqlalchemy import select

from trackscope.auth.accounts import create_api_key
from trackscope.auth.roles import ROLES
from trackscope.commands.service_options import add_location_options, open_service
from trackscope.db import models as m
from trackscope.db.session import session_scope


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("apikey", help="create, list or revoke API keys", description=__doc__)
    sub = p.add_subparsers(dest="apikey_command", metavar="ACTION")
    c = sub.add_parser("create", help="create a key; prints the key alone on standard output")
    c.add_argument("--name", required=True)
    c.add_argument("--role", choices=ROLES, default="engineer")
    c.add_argument("--device", help="device code the key belongs to (runs uploaded with it get this device)")
    add_location_options(c)
    c.set_defaults(func=create)
    ls = sub.add_parser("list", help="list keys (never the keys themselves)")
    add_location_options(ls)
    ls.set_defaults(func=list_keys)
    r = sub.add_parser("revoke", help="revoke a key by id")
    r.add_argument("id", type=int)
    add_location_options(r)
    r.set_defaults(func=revoke)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def create(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    try:
        with session_scope() as db:
            _, key = create_api_key(db, args.name, args.role, args.device)
    except ValueError as exc:
        print(f"trackscope apikey create: {exc}", file=sys.stderr)
        return 1
    print(key)
    return 0


def list_keys(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    with session_scope() as db:
        for k in db.scalars(select(m.ApiKey).order_by(m.ApiKey.id)):
            state = "revoked" if k.revoked_at else "active"
            print(f"{k.id}\t{k.name}\t{k.role}\tts_{k.prefix}_...\t{state}")
    return 0


def revoke(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    with session_scope() as db:
        k = db.get(m.ApiKey, args.id)
        if k is None:
            print(f"no API key {args.id}", file=sys.stderr)
            return 1
        k.revoked_at = k.revoked_at or m.utcnow()
    return 0
