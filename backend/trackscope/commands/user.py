"""``trackscope user``: manage engineer / viewer / admin accounts."""

from __future__ import annotations

import argparse
import getpass
import os
import secrets
import sys

from sqlalchemy import select

from trackscope.auth.accounts import create_user
from trackscope.auth.roles import ROLES
from trackscope.commands.service_options import add_location_options, open_service
from trackscope.db import models as m
from trackscope.db.session import session_scope


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("user", help="create or list user accounts", description=__doc__)
    sub = p.add_subparsers(dest="user_command", metavar="ACTION")
    c = sub.add_parser("create", help="create a user")
    c.add_argument("username")
    c.add_argument("--role", choices=ROLES, default="engineer")
    c.add_argument("--password", help="password (default: TRACKSCOPE_PASSWORD, else asked, else generated)")
    add_location_options(c)
    c.set_defaults(func=create)
    ls = sub.add_parser("list", help="list users")
    add_location_options(ls)
    ls.set_defaults(func=list_users)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def create(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    password = args.password or os.environ.get("TRACKSCOPE_PASSWORD")
    generated = False
    if not password:
        if sys.stdin.isatty():
            password = getpass.getpass(f"password for {args.username}: ")
        if not password:
            password, generated = secrets.token_urlsafe(12), True
    try:
        with session_scope() as db:
            create_user(db, args.username, password, args.role)
    except ValueError as exc:
        print(f"trackscope user create: {exc}", file=sys.stderr)
        return 1
    if generated:
        print(password)
    print(f"created user {args.username} ({args.role})", file=sys.stderr)
    return 0


def list_users(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    with session_scope() as db:
        for u in db.scalars(select(m.User).order_by(m.User.username)):
            print(f"{u.username}\t{u.role}\t{'active' if u.active else 'disabled'}")
    return 0
